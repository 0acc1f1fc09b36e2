"""The files of ``mwmr identify``: the JSON report, the parameter TOML, the validation and
the residual plots."""

from __future__ import annotations

from pathlib import Path

from identification.identify import IdentResult, parameter_toml, result_json
from mwmr import plots
from plant_fmu.files import write_json_atomic, write_text_atomic


def write_results(result: IdentResult, out_json: str | Path) -> None:
    """Write ``out_json``, the parameter TOML and the plots, each atomically.

    The JSON is that of docs/design.md §5a; the TOML goes beside it (same stem, ``.toml``)
    and so do the plots: ``<stem>_validation.png`` (only with validation data) and
    ``resid.png``, the residual analysis (only with the output-error stage).

    Parameters
    ----------
    result : IdentResult
        What :func:`identification.identify.identify` returned.
    out_json : str or Path
        The JSON report.
    """
    out_json = Path(out_json)
    plot = None
    if result.validation is not None:
        plot = out_json.with_name(f"{out_json.stem}_validation.png")
        plots.save(plots.validation(result.validation), plot, dpi=100)
    resid = None
    if result.diagnostics is not None:
        resid = out_json.with_name("resid.png")
        plots.save(plots.residuals(result.diagnostics), resid, dpi=90)
    write_text_atomic(out_json.with_suffix(".toml"), parameter_toml(result))
    write_json_atomic(out_json, result_json(result, plot.name if plot else None,
                                            resid.name if resid else None))
