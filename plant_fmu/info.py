"""The FMU's variables as a table, for ``mwmr info`` (docs/design.md §3 and §5a)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from fmpy import read_model_description

COLUMNS = ("name", "causality", "variability", "unit", "start", "description")


def variables_table(fmu: Path) -> list[dict[str, Any]]:
    """One row per model variable of the FMU, in modelDescription order.

    Parameters
    ----------
    fmu : Path
        The FMU file.

    Returns
    -------
    list of dict
        Each row has the keys name, causality, variability, unit, start, description
        (strings; empty when the attribute is absent; the unit falls back to that of the
        declared type), plus type and value_reference.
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
    """Plain-text table of the rows (as returned by ``variables_table``), columns aligned.

    Parameters
    ----------
    rows : list of dict
        The rows; a missing key gives an empty cell.
    columns : tuple of str
        The keys to show, in order (default: COLUMNS).

    Returns
    -------
    str
        A header line, a dashed rule and one line per row.
    """
    cells = [[str(row.get(c, "")) for c in columns] for row in rows]
    widths = [max([len(c)] + [len(r[i]) for r in cells]) for i, c in enumerate(columns)]

    def line(values: list[str]) -> str:
        return "  ".join(v.ljust(w) for v, w in zip(values, widths, strict=True)).rstrip()

    out = [line(list(columns)), line(["-" * w for w in widths])]
    out += [line(r) for r in cells]
    return "\n".join(out)
