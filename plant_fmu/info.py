"""The FMU's variables as a table, for ``mwmr info`` (DESIGN.md sections 3 and 5a)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from fmpy import read_model_description

COLUMNS = ("name", "causality", "variability", "unit", "start", "description")


def variables_table(fmu: Path) -> list[dict[str, Any]]:
    """One row per model variable of the FMU, in modelDescription order.

    Each row has the keys name, causality, variability, unit, start, description (strings;
    empty when the attribute is absent), plus type and value_reference.
    """
    md = read_model_description(str(fmu))
    rows: list[dict[str, Any]] = []
    for v in md.modelVariables:
        unit = v.unit
        if unit is None and v.declaredType is not None:
            unit = v.declaredType.unit
        rows.append({
            "name": v.name,
            "causality": v.causality or "",
            "variability": v.variability or "",
            "unit": unit or "",
            "start": "" if v.start is None else str(v.start),
            "description": v.description or "",
            "type": v.type,
            "value_reference": v.valueReference,
        })
    return rows


def format_table(rows: list[dict[str, Any]], columns: tuple[str, ...] = COLUMNS) -> str:
    """Plain-text table of the rows (as returned by ``variables_table``), columns aligned."""
    cells = [[str(row.get(c, "")) for c in columns] for row in rows]
    widths = [max([len(c)] + [len(r[i]) for r in cells]) for i, c in enumerate(columns)]

    def line(values: list[str]) -> str:
        return "  ".join(v.ljust(w) for v, w in zip(values, widths, strict=True)).rstrip()

    out = [line(list(columns)), line(["-" * w for w in widths])]
    out += [line(r) for r in cells]
    return "\n".join(out)
