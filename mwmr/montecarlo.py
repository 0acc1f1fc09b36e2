"""``mwmr montecarlo``: the paper's repeated trials (eq. 36), Table 2 and Fig. 7, on Dask.

Trial i = 1..N starts at x = x0 + 0.01 i m with the scenario's disturbance scaled by i/10
(eq. 36). Each (controller, trial) is one job of ``mwmr.parallel.run_many``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats

from controller.names import PAPER_CONTROLLERS
from mwmr import plots
from mwmr.parallel import Job, run_many
from plant_fmu.files import write_atomic, write_json_atomic


def trial_scenario(scenario, i: int):
    """The scenario of trial i (eq. 36): start x0 + 0.01 i, disturbance scaled by i / 10.

    Parameters
    ----------
    scenario : Scenario
        The base scenario.
    i : int
        Trial number, from 1.

    Returns
    -------
    Scenario
        A copy with ``plant.x0`` [m] and ``disturbance.scale`` overridden.
    """
    return scenario.with_overrides(**{
        "plant.x0": scenario.plant.x0 + 0.01 * i,
        "disturbance.scale": scenario.disturbance.scale * i / 10.0,
    })


def trial_row(controller: str, i: int, result: dict) -> dict:
    """A flat row of one trial's metrics (or its error).

    Parameters
    ----------
    controller : str
        Controller name.
    i : int
        Trial number.
    result : dict
        What :func:`mwmr.parallel.run_job` returned (``metrics``, ``error``).

    Returns
    -------
    dict
        ``controller``, ``trial`` and either ``triggers``, ``qp_failures``, ``wall_s``,
        ``iae_x`` .. ``ise_phi`` or ``error``.
    """
    row = {"controller": controller, "trial": i}
    m = result["metrics"]
    if m is None:
        return {**row, "error": result["error"]}
    row.update(triggers=m["triggers"], qp_failures=m["qp_failures"], wall_s=m["wall_s"])
    for kind in ("iae", "ise"):
        row.update({f"{kind}_{axis}": m[kind][axis] for axis in ("x", "y", "phi")})
    return row


def mean_ci95(values: np.ndarray) -> dict:
    """Mean and 95 % confidence interval of the mean (Student t), as in Table 2.

    Parameters
    ----------
    values : ndarray, shape (n,)
        The samples.

    Returns
    -------
    dict
        ``{"mean": float, "ci95": [low, high]}``; ``[None, None]`` for fewer than 2 values.
    """
    values = np.asarray(values, dtype=float)
    mean = float(values.mean())
    if values.size < 2:
        return {"mean": mean, "ci95": [None, None]}
    half = float(stats.t.ppf(0.975, values.size - 1) * values.std(ddof=1) / np.sqrt(values.size))
    return {"mean": mean, "ci95": [mean - half, mean + half]}


def summarize(rows: pd.DataFrame) -> dict:
    """The summary.json of docs/design.md §5a from the trial rows.

    Parameters
    ----------
    rows : pandas.DataFrame
        Rows of :func:`trial_row` without errors.

    Returns
    -------
    dict
        Controller -> ``triggers``, ``iae`` and ``ise`` per axis, each from
        :func:`mean_ci95`.
    """
    summary = {}
    for name, group in rows.groupby("controller", sort=False):
        summary[name] = {
            "triggers": mean_ci95(group["triggers"]),
            "iae": {a: mean_ci95(group[f"iae_{a}"]) for a in ("x", "y", "phi")},
            "ise": {a: mean_ci95(group[f"ise_{a}"]) for a in ("x", "y", "phi")},
        }
    return summary


def format_table2(summary: dict) -> str:
    """Table 2 as text: mean [95 % CI] of TT, IAE and ISE per axis.

    Parameters
    ----------
    summary : dict
        As returned by :func:`summarize`.

    Returns
    -------
    str
        Two lines per controller, axes x and y.
    """

    def cell(s: dict, fmt: str) -> str:
        lo, hi = s["ci95"]
        ci = "" if lo is None else f" [{lo:{fmt}}, {hi:{fmt}}]"
        return f"{s['mean']:{fmt}}{ci}"

    lines = [f"{'method':<12}{'axis':<5}{'M-TT [CI]':<28}{'M-IAE [CI]':<28}{'M-ISE [CI]'}"]
    for name, s in summary.items():
        for j, axis in enumerate(("x", "y")):
            tt = cell(s["triggers"], ".1f") if j == 0 else ""
            lines.append(f"{name if j == 0 else '':<12}{axis:<5}{tt:<28}"
                         f"{cell(s['iae'][axis], '.3f'):<28}{cell(s['ise'][axis], '.4f')}")
    return "\n".join(lines)


def montecarlo(
    scenario,
    out_dir: Path,
    trials: int = 30,
    controllers: list[str] | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: bool = True,
) -> dict:
    """Run the repeated trials; write ``summary.json``, ``trials.csv``, ``fig7_montecarlo.png``.

    Trials that end in an FMU error are listed in ``trials.csv`` with their message and left
    out of the statistics (the count is printed).

    Parameters
    ----------
    scenario : Scenario
        The base scenario.
    out_dir : Path
        Where the files are written.
    trials : int
        Trials N per controller.
    controllers : list of str, optional
        Controller names (default: the paper's controllers).
    workers : int, optional
        Processes of a local Dask cluster, as for :func:`mwmr.parallel.run_many`.
    scheduler : str, optional
        Address of an existing Dask scheduler.
    progress : bool
        Show a progress bar.

    Returns
    -------
    dict
        The summary (:func:`summarize`).
    """
    out_dir = Path(out_dir)
    names = controllers or list(PAPER_CONTROLLERS)
    tasks = [(name, i) for name in names for i in range(1, trials + 1)]
    jobs = [Job(trial_scenario(scenario, i), name) for name, i in tasks]
    results = run_many(jobs, workers=workers, scheduler=scheduler, progress=progress,
                       desc="trials")
    rows = pd.DataFrame([trial_row(name, i, r) for (name, i), r in zip(tasks, results,
                                                                       strict=True)])
    good = rows[rows["error"].isna()] if "error" in rows else rows
    summary = summarize(good)
    write_atomic(out_dir / "trials.csv", lambda tmp: rows.to_csv(tmp, index=False))
    write_json_atomic(out_dir / "summary.json", summary)
    fig = plots.save(plots.montecarlo(good), out_dir / "fig7_montecarlo.png")
    print(format_table2(summary))
    if len(good) < len(rows):
        print(f"{len(rows) - len(good)} trial(s) failed; see {out_dir / 'trials.csv'}")
    print(f"wrote {out_dir / 'summary.json'}, {out_dir / 'trials.csv'}, {fig.name}")
    return summary
