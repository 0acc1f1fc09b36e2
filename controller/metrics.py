"""Run metrics (docs/design.md §5): IAE, ISE per axis, triggers, solve times."""

from __future__ import annotations

import numpy as np
import pandas as pd

AXES = ("x", "y", "phi")


def compute_metrics(log: pd.DataFrame, step: float) -> dict:
    """Metrics of one run from its log (docs/design.md §5.3).

    ``IAE = sum |e| T`` and ``ISE = sum e^2 T`` per axis, with e the plant's true pose minus
    the reference; ``triggers`` (TT) is the number of steps at which the MPC was solved.

    Parameters
    ----------
    log : pandas.DataFrame
        The run's ``log.csv`` (columns ``*_true``, ``*_ref``, ``triggered``, ``solve_ms``).
    step : float
        Communication step T [s].

    Returns
    -------
    dict
        ``steps``, ``triggers``, ``iae`` and ``ise`` (``{x, y, phi}``), ``mpc_solve_ms``
        (``median``, ``p95``, ``max``; None without solves) and the shortest and mean
        interval between solves [steps] (None with fewer than two solves).
    """
    iae, ise = {}, {}
    with np.errstate(over="ignore"):  # an overflow is inf, reported as non-finite with the run
        for axis in AXES:
            e = (log[f"{axis}_true"] - log[f"{axis}_ref"]).to_numpy()
            iae[axis] = float(np.sum(np.abs(e)) * step)
            ise[axis] = float(np.sum(e**2) * step)
    solve = log["solve_ms"].dropna().to_numpy()
    fired = np.flatnonzero(log["triggered"].to_numpy() == 1)
    intervals = np.diff(fired)
    stats = ({"median": float(np.median(solve)), "p95": float(np.percentile(solve, 95)),
              "max": float(solve.max())} if solve.size else
             {"median": None, "p95": None, "max": None})
    return {
        "steps": int(len(log)),
        "triggers": int(log["triggered"].sum()),
        "iae": iae,
        "ise": ise,
        "mpc_solve_ms": stats,
        "min_interval_steps": int(intervals.min()) if intervals.size else None,
        "mean_interval_steps": float(intervals.mean()) if intervals.size else None,
    }
