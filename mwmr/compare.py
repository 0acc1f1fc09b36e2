"""``mwmr compare``: every controller on one scenario, the paper's Table 1 and Figs. 2-6."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from controller.names import PAPER_CONTROLLERS
from mwmr.master import RunError
from mwmr.parallel import Job, run_many
from mwmr.plots import RUN_FIGURES, all_figures
from mwmr.runfolder import run_folder
from plant_fmu.files import write_atomic, write_json_atomic
from plant_fmu.reference import RobotParams

#: observer-based controller -> the same controller without its observer (Table 1, note 2)
WITHOUT_OBSERVER = {"eso-etmpc": "etmpc", "smo-hetmpc": "hetmpc", "ekf-hetmpc": "hetmpc"}


def table1(metrics: dict[str, dict]) -> pd.DataFrame:
    """Table 1 (triggers and improvement) with IAE and ISE per axis, one row per controller.

    Parameters
    ----------
    metrics : dict of str to dict
        Controller name -> its metrics (``triggers``, ``iae``, ``ise``, ``qp_failures``,
        ``mpc_solve_ms``).

    Returns
    -------
    pandas.DataFrame
        Indexed by controller, with ``triggers``; ``improvement_pct``: fewer MPC solves than
        plain MPC, in % (None without an ``mpc`` run); ``improvement_vs_base_pct``: the same
        against the controller without the observer (the paper's note 2; None when that
        one was not run); ``iae_x`` .. ``ise_phi``, ``qp_failures`` and
        ``solve_ms_median``.
    """
    rows = []
    base = metrics.get("mpc", {}).get("triggers")
    for name, m in metrics.items():
        row = {"controller": name, "triggers": m["triggers"]}
        row["improvement_pct"] = (100.0 * (1 - m["triggers"] / base)) if base else None
        other = WITHOUT_OBSERVER.get(name)
        row["improvement_vs_base_pct"] = (
            100.0 * (1 - m["triggers"] / metrics[other]["triggers"])
            if other in metrics else None)
        for kind in ("iae", "ise"):
            for axis in ("x", "y", "phi"):
                row[f"{kind}_{axis}"] = m[kind][axis]
        row["qp_failures"] = m["qp_failures"]
        row["solve_ms_median"] = m["mpc_solve_ms"]["median"]
        rows.append(row)
    return pd.DataFrame(rows).set_index("controller")


def format_table1(table: pd.DataFrame) -> str:
    """Table 1 as text.

    Parameters
    ----------
    table : pandas.DataFrame
        As returned by :func:`table1`.

    Returns
    -------
    str
        One line per controller: triggers, improvement (vs base), IAE x, y, phi, ISE x, y.
    """
    lines = [f"{'method':<12}{'triggers':>9}{'improv.':>9}{'(vs base)':>10}"
             f"{'IAE x':>8}{'IAE y':>8}{'IAE phi':>8}{'ISE x':>8}{'ISE y':>8}"]
    for name, r in table.iterrows():
        imp = "-" if name == "mpc" or pd.isna(r.improvement_pct) else f"{r.improvement_pct:.1f}%"
        vs = "" if pd.isna(r.improvement_vs_base_pct) else f"({r.improvement_vs_base_pct:.1f}%)"
        lines.append(f"{name:<12}{int(r.triggers):>9d}{imp:>9}{vs:>10}{r.iae_x:>8.3f}{r.iae_y:>8.3f}"
                     f"{r.iae_phi:>8.3f}{r.ise_x:>8.4f}{r.ise_y:>8.4f}")
    return "\n".join(lines)


COMPARE_OUTPUTS = ("summary.json", "table1.csv", *RUN_FIGURES)
"""What ``compare`` writes at the top of its folder (an earlier study's are removed first)."""


def compare(
    scenario,
    out_dir: Path,
    controllers: list[str] | None = None,
    params: RobotParams | None = None,
    progress: bool = True,
    workers: int | None = None,
) -> dict[str, dict]:
    """Run each controller on ``scenario``; write ``summary.json``, ``table1.csv``, figures.

    Each controller's log and metrics go to ``out_dir/NAME/``; Table 1 is printed.

    Parameters
    ----------
    scenario : Scenario
        The scenario to run.
    out_dir : Path
        Where everything is written.
    controllers : list of str, optional
        Controller names (default: the paper's controllers).
    params : RobotParams, optional
        The controllers' model (default: the plant's parameters).
    progress : bool
        Show a progress bar.
    workers : int, optional
        Processes, as for :func:`mwmr.parallel.run_many`.

    Returns
    -------
    dict of str to dict
        Controller name -> metrics.

    Raises
    ------
    RunError
        If any controller's run failed (all the failures in one message).
    mwmr.runfolder.OutputError
        ``out_dir`` is busy (another study or run holds it) or unusable.
    """
    out_dir = Path(out_dir)
    names = list(controllers or PAPER_CONTROLLERS)
    with run_folder(out_dir, COMPARE_OUTPUTS):
        results = run_many([Job(scenario, n, out_dir / n, params) for n in names],
                           workers=workers, progress=progress, keep_logs=True,
                           desc="controllers")
        failed = {n: r["error"] for n, r in zip(names, results, strict=True) if r["error"]}
        if failed:
            raise RunError("; ".join(f"{n}: {e}" for n, e in failed.items()))
        logs = {n: r["log"] for n, r in zip(names, results, strict=True)}
        metrics = {n: r["metrics"] for n, r in zip(names, results, strict=True)}
        table = table1(metrics)
        write_json_atomic(out_dir / "summary.json", {"scenario": str(scenario.source),
                                                     "controllers": metrics})
        write_atomic(out_dir / "table1.csv", lambda tmp: table.to_csv(tmp))
        figures = all_figures(logs, out_dir)
    print(format_table1(table))
    print(f"wrote {out_dir / 'summary.json'}, {out_dir / 'table1.csv'}, "
          + ", ".join(p.name for p in figures))
    return metrics
