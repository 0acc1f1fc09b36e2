"""The files of ``mwmr identify``: the JSON report, the parameter TOML and the validation plot."""

from __future__ import annotations

from pathlib import Path

from identification.identify import IdentResult, parameter_toml, result_json
from mwmr import plots
from plant_fmu.files import write_json_atomic, write_text_atomic


def write_results(result: IdentResult, out_json: str | Path) -> None:
    """Write ``out_json`` (DESIGN.md 5a), the parameter TOML beside it (same stem,
    ``.toml``) and the validation plot (``<stem>_validation.png``), each atomically."""
    out_json = Path(out_json)
    plot = None
    if result.validation is not None:
        plot = out_json.with_name(f"{out_json.stem}_validation.png")
        plots.save(plots.validation(result.validation), plot, dpi=100)
    write_text_atomic(out_json.with_suffix(".toml"), parameter_toml(result))
    write_json_atomic(out_json, result_json(result, plot.name if plot else None))
