"""``mwmr montecarlo``: the paper's repeated trials (eq. 36), Table 2 and Fig. 7, on Dask.

Trial i = 1..N starts at x = x0 + 0.01 i m with the scenario's disturbance scaled by i/10
(eq. 36). Each (controller, trial) is one job of ``mwmr.parallel.run_many``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats

from controller.names import PAPER_CONTROLLERS
from mwmr import plots
from mwmr.master import RowWriter
from mwmr.parallel import Job, run_many
from mwmr.runfolder import OutputError, run_folder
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


def summarize(rows: pd.DataFrame, names: list[str]) -> dict:
    """The summary.json of docs/design.md §5a from the trial rows.

    Parameters
    ----------
    rows : pandas.DataFrame
        Rows of :func:`trial_row`, failed ones included (with an ``error``).
    names : list of str
        The study's controllers, in order.

    Returns
    -------
    dict
        Controller -> ``trials_ok``, ``trials_failed`` and ``triggers``, ``iae`` and ``ise``
        per axis, each from :func:`mean_ci95` over the successful trials (None when every
        trial of the controller failed).
    """
    failed = rows["error"].notna() if "error" in rows else pd.Series(False, index=rows.index)
    summary = {}
    for name in names:
        mine = rows["controller"] == name
        group = rows[mine & ~failed]
        entry: dict = {"trials_ok": int(len(group)), "trials_failed": int((mine & failed).sum())}
        if len(group):
            entry.update(
                triggers=mean_ci95(group["triggers"]),
                iae={a: mean_ci95(group[f"iae_{a}"]) for a in ("x", "y", "phi")},
                ise={a: mean_ci95(group[f"ise_{a}"]) for a in ("x", "y", "phi")},
            )
        else:
            entry.update(triggers=None, iae=None, ise=None)
        summary[name] = entry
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
        if s["triggers"] is None:
            lines.append(f"{name:<12}every one of its {s['trials_failed']} trials failed")
            continue
        for j, axis in enumerate(("x", "y")):
            tt = cell(s["triggers"], ".1f") if j == 0 else ""
            lines.append(f"{name if j == 0 else '':<12}{axis:<5}{tt:<28}"
                         f"{cell(s['iae'][axis], '.3f'):<28}{cell(s['ise'][axis], '.4f')}")
    return "\n".join(lines)


TRIAL_COLUMNS = ["controller", "trial", "triggers", "qp_failures", "wall_s",
                 *(f"{k}_{a}" for k in ("iae", "ise") for a in ("x", "y", "phi")), "error"]
"""Columns of ``trials.csv``, one row per (controller, trial)."""
STUDY_FILE = "study.json"
"""What a study folder holds a study of (scenario, trials, controllers), for ``--resume``."""
MC_OUTPUTS = ("summary.json", "fig7_montecarlo.png")


def _finished(out_dir: Path, study: dict) -> pd.DataFrame:
    """The successful trials an earlier run of the same study left in ``out_dir``."""
    try:
        earlier = json.loads((out_dir / STUDY_FILE).read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise OutputError(f"{out_dir}: --resume: no readable {STUDY_FILE} of an earlier "
                          f"study ({exc})") from None
    if earlier != study:
        changed = [k for k in study if earlier.get(k) != study[k]]
        raise OutputError(f"{out_dir}: --resume: the folder holds a study with another "
                          f"{', '.join(changed)}; use another --out or the same arguments")
    try:
        rows = pd.read_csv(out_dir / "trials.csv")
    except (OSError, pd.errors.ParserError, pd.errors.EmptyDataError):
        return pd.DataFrame(columns=TRIAL_COLUMNS)
    return rows[rows["error"].isna()].drop_duplicates(["controller", "trial"], keep="last")


def montecarlo(
    scenario,
    out_dir: Path,
    trials: int = 30,
    controllers: list[str] | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: bool = True,
    resume: bool = False,
) -> dict:
    """Run the repeated trials; write ``trials.csv``, ``summary.json``, ``fig7_montecarlo.png``.

    The study folder is one unit (:func:`mwmr.runfolder.run_folder`): locked while the study
    runs. ``trials.csv`` grows by one flushed row as each trial arrives, so an interrupted or
    failed study keeps what finished, and ``resume`` runs only the trials it lacks. At the end
    it is rewritten whole, sorted; then ``summary.json`` and the figure. Trials that fail (an
    FMU error, a worker that died more often than Dask retries) are listed with their message
    and left out of the statistics.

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
    resume : bool
        Keep the successful trials of an earlier, unfinished run of the same study in
        ``out_dir`` and run the others.

    Returns
    -------
    dict
        The summary (:func:`summarize`).

    Raises
    ------
    mwmr.runfolder.OutputError
        ``out_dir`` is busy or unusable, or ``resume`` finds another study there.
    """
    out_dir = Path(out_dir)
    names = controllers or list(PAPER_CONTROLLERS)
    study = {"scenario": scenario.to_dict(), "trials": trials, "controllers": names}
    clear = MC_OUTPUTS if resume else (*MC_OUTPUTS, "trials.csv", STUDY_FILE)
    with run_folder(out_dir, clear):
        done = _finished(out_dir, study) if resume else pd.DataFrame(columns=TRIAL_COLUMNS)
        if not resume:
            write_json_atomic(out_dir / STUDY_FILE, study)
        have = set(zip(done["controller"], done["trial"].astype(int), strict=True))
        tasks = [(name, i) for name in names for i in range(1, trials + 1)
                 if (name, i) not in have]
        jobs = [Job(trial_scenario(scenario, i), name) for name, i in tasks]
        with open(out_dir / "trials.csv", "wb", buffering=0) as fh:
            writer = RowWriter(fh)
            writer.write(TRIAL_COLUMNS)
            for row in done.to_dict("records"):
                writer.write([_cell(row.get(c)) for c in TRIAL_COLUMNS])

            def arrived(k: int, result: dict) -> None:
                row = trial_row(*tasks[k], result)
                writer.write([_cell(row.get(c)) for c in TRIAL_COLUMNS])

            run_many(jobs, workers=workers, scheduler=scheduler, progress=progress,
                     desc="trials", on_result=arrived)
        rows = pd.read_csv(out_dir / "trials.csv")
        order = {n: j for j, n in enumerate(names)}
        rows = rows.sort_values(["controller", "trial"], key=lambda c: c.map(order)
                                if c.name == "controller" else c, kind="stable")
        summary = summarize(rows, names)
        good = rows[rows["error"].isna()]
        write_atomic(out_dir / "trials.csv", lambda tmp: rows.to_csv(tmp, index=False))
        write_json_atomic(out_dir / "summary.json", summary)
        fig = plots.save(plots.montecarlo(good, names), out_dir / "fig7_montecarlo.png")
    print(format_table2(summary))
    if len(good) < len(rows):
        print(f"{len(rows) - len(good)} trial(s) failed; see {out_dir / 'trials.csv'} "
              "(--resume runs them again)")
    if resume:
        print(f"kept {len(done)} finished trial(s) of the earlier run")
    print(f"wrote {out_dir / 'summary.json'}, {out_dir / 'trials.csv'}, {fig.name}")
    return summary


def _cell(value) -> str:
    """A trials.csv cell: empty for a missing value, full precision for a number, an error
    message quoted as CSV quotes it."""
    if value is None or (isinstance(value, float) and np.isnan(value)):
        return ""
    text = repr(float(value)) if isinstance(value, float) else str(value)
    if any(c in text for c in ',"\r\n'):
        text = '"' + text.replace('"', '""') + '"'
    return text
