"""``mwmr estimators``: the paper's SMO against an ESO and a Kalman baseline (filterpy EKF).

For every case of a sweep over pose noise and disturbance shape:

* **open loop**: one closed-loop run (HETMPC without observer) is logged; every estimator
  is fed the same logged measurements (pose, encoder increments), so they see identical
  data. Reported per disturbance component: RMSE after ``SETTLE_S``, settling time (the
  longest stretch outside the band ``BAND``), chattering (total variation of the estimate
  per second) and CPU time per update;
* **closed loop**: each estimator inside HETMPC: IAE, ISE and triggers.

The EKF's measurement noise comes from the case's ``[sensors] pose_noise`` (floored by
``observer.ekf_r_floor``), never tuned per case. The SMO runs with the paper's gains
(``smo``) and with gains tuned once for noise (``smo-tuned``, TUNED_SMO).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pandas as pd

from controller.observers import build_observer
from mwmr import plots
from mwmr.parallel import Job, run_many
from plant_fmu.files import write_atomic, write_json_atomic

#: pose noise std [m, m, rad]: 1 mm goes with 0.002 rad (a motion-capture or lidar pose)
NOISE = {"0mm": (0.0, 0.0, 0.0), "1mm": (0.001, 0.001, 0.002), "5mm": (0.005, 0.005, 0.01)}
#: disturbance shapes; "paper" keeps the scenario's own [disturbance] (eq. 35)
SHAPES = {
    "paper": None,
    "step": {"fx": "0.2*step(t-20)", "fy": "-0.15*step(t-40)", "fw": "0.05*step(t-60)"},
    "fast": {"fx": "0.1*sin(1.0*t)", "fy": "0.1*cos(0.7*t)", "fw": "0.03*sin(1.3*t)"},
}
#: SMO gains tuned once for noise (bench/tune_smo.py): per component, the linearized rate
#: K1 K2 with the smallest estimate RMSE at 1 mm / 0.002 rad pose noise on the paper's
#: lemniscate, over K1 K2 in {0.5, 1, 2, 5, 10, 25} /s: 5 /s for fx, fy and 0.5 /s for fw
#: (paper: 25 /s). The switching term K3 is switched off (1e-9: it was tuned when K3 had to
#: be > 0; kept so the study's numbers stay those of the tuning).
TUNED_SMO = {"observer.smo.k1": 5.0, "observer.smo.k2": [1.0, 1.0, 0.1],
             "observer.smo.k3": 1e-9}
#: estimator row -> (observer kind, scenario overrides)
ESTIMATORS = {
    "smo": ("smo", {}),
    "smo-tuned": ("smo", TUNED_SMO),
    "eso": ("eso", {}),
    "ekf": ("ekf", {}),
}
SETTLE_S = 5.0
BAND = np.array([0.02, 0.02, 0.01])  # settling band per component [m/s, m/s, rad/s]
COMPONENTS = ("fx", "fy", "fw")


def case_scenario(scenario, noise: str, shape: str):
    """The scenario of one sweep case.

    Parameters
    ----------
    scenario : Scenario
        The base scenario.
    noise : str
        Key of NOISE: the pose noise.
    shape : str
        Key of SHAPES: the disturbance ("paper" keeps the scenario's).

    Returns
    -------
    Scenario
        A copy with ``sensors.pose_noise`` and the disturbance overridden.
    """
    overrides = {"sensors.pose_noise": list(NOISE[noise])}
    if SHAPES[shape] is not None:
        overrides.update({f"disturbance.{k}": v for k, v in SHAPES[shape].items()})
    return scenario.with_overrides(**overrides)


def replay(observer, log: pd.DataFrame, step: float) -> tuple[np.ndarray, float]:
    """Feed an observer the logged measurements; returns estimates (N, 3) and CPU s/update.

    Parameters
    ----------
    observer : object
        An observer of :mod:`controller.observers` (``reset``, ``update``).
    log : pandas.DataFrame
        A run's log with ``x y phi theta1..theta4``.
    step : float
        The log's step [s]; the encoder increments divided by it are the wheel speeds.

    Returns
    -------
    est : ndarray, shape (N, 3)
        Estimates of ``fx, fy, fw`` (row 0 is zero: the observer is reset there).
    cpu : float
        CPU time per update [s].
    """
    pose = log[["x", "y", "phi"]].to_numpy()
    theta = log[["theta1", "theta2", "theta3", "theta4"]].to_numpy()
    est = np.zeros((len(log), 3))
    observer.reset(pose[0])
    c0 = time.process_time()
    for k in range(1, len(log)):
        est[k] = observer.update(pose[k], (theta[k] - theta[k - 1]) / step, step)
    cpu = (time.process_time() - c0) / max(len(log) - 1, 1)
    return est, cpu


def estimate_stats(times: np.ndarray, est: np.ndarray, truth: np.ndarray) -> dict:
    """Per component: RMSE after SETTLE_S, settling time and chattering.

    The settling time is the longest stretch of time the error spends outside BAND (the
    initial convergence, or the recovery after a step); chattering is the total variation
    of the estimate per second.

    Parameters
    ----------
    times : ndarray, shape (N,)
        Sample instants [s], uniform.
    est : ndarray, shape (N, 3)
        Estimates of ``fx, fy, fw`` [m/s, m/s, rad/s].
    truth : ndarray, shape (N, 3)
        The true disturbance.

    Returns
    -------
    dict
        COMPONENTS -> ``{"rmse", "settling_s", "chattering_per_s"}``.
    """
    out = {}
    after = times >= SETTLE_S
    step = float(times[1] - times[0])
    duration = times[-1] - times[0]
    for j, comp in enumerate(COMPONENTS):
        err = est[:, j] - truth[:, j]
        outside = np.concatenate([[0], (np.abs(err) > BAND[j]).astype(int), [0]])
        edges = np.diff(outside)
        stretches = np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)
        out[comp] = {
            "rmse": float(np.sqrt(np.mean(err[after] ** 2))),
            "settling_s": float(stretches.max() * step) if stretches.size else 0.0,
            "chattering_per_s": float(np.sum(np.abs(np.diff(est[:, j]))) / duration),
        }
    return out


def estimator_study(scenario, out_dir: Path, progress: bool = True, quick: bool = False,
                    workers: int | None = None) -> dict:
    """Run the sweep; write ``summary.json``, ``open_loop.csv``, ``closed_loop.csv``, plots.

    Parameters
    ----------
    scenario : Scenario
        The base scenario.
    out_dir : Path
        Where the files are written.
    progress : bool
        Show a progress bar.
    quick : bool
        Runs of at most 40 s and only the noise-free and 5 mm cases of the paper's
        disturbance.
    workers : int, optional
        Processes, as for :func:`mwmr.parallel.run_many`.

    Returns
    -------
    dict
        The summary: scenario, ``settle_s``, ``band`` and the open- and closed-loop rows.

    Raises
    ------
    RunError
        If any run failed.
    """
    out_dir = Path(out_dir)
    if quick and scenario.simulation.duration > 40.0:
        scenario = scenario.with_overrides(**{"simulation.duration": 40.0})
    if quick:
        cases = [("0mm", "paper"), ("5mm", "paper")]
    else:
        cases = [(n, s) for s in SHAPES for n in NOISE]
    scenarios = {c: case_scenario(scenario, *c) for c in cases}
    jobs = [Job(scenarios[c], "hetmpc") for c in cases]
    rows_cl = [(c, name) for c in cases for name in ESTIMATORS]
    jobs += [Job(scenarios[c].with_overrides(**ESTIMATORS[name][1]),
                 f"{ESTIMATORS[name][0]}-hetmpc") for c, name in rows_cl]
    results = run_many(jobs, workers=workers, progress=progress, keep_logs=True,
                       desc="estimator runs")
    failed = [r["error"] for r in results if r["error"]]
    if failed:
        from mwmr.master import RunError

        raise RunError("; ".join(failed))
    shared, closed = results[:len(cases)], results[len(cases):]
    params = scenario.controller_model()
    open_rows, closed_rows = [], []
    for c, res in zip(cases, shared, strict=True):
        log = res["log"]
        times = log["time"].to_numpy()
        truth = log[list(COMPONENTS)].to_numpy()
        estimates = {}
        for name, (kind, overrides) in ESTIMATORS.items():
            sc = scenarios[c].with_overrides(**overrides)
            observer = build_observer(kind, params, sc.observer, sc.sensors.pose_noise)
            est, cpu = replay(observer, log, sc.simulation.step)
            estimates[name] = est
            for comp, st in estimate_stats(times, est, truth).items():
                open_rows.append({"noise": c[0], "shape": c[1], "estimator": name,
                                  "component": comp, **st, "cpu_us_per_update": cpu * 1e6})
        plots.save(plots.disturbance_estimates(times, truth, estimates,
                                               title=f"pose noise {c[0]}, disturbance {c[1]}"),
                   out_dir / f"estimates_{c[0]}_{c[1]}.png")
    for (c, name), res in zip(rows_cl, closed, strict=True):
        m = res["metrics"]
        closed_rows.append({"noise": c[0], "shape": c[1], "estimator": name,
                            "triggers": m["triggers"],
                            **{f"iae_{a}": m["iae"][a] for a in ("x", "y", "phi")},
                            **{f"ise_{a}": m["ise"][a] for a in ("x", "y", "phi")},
                            "observer_failures": m["observer_failures"]})
    open_df, closed_df = pd.DataFrame(open_rows), pd.DataFrame(closed_rows)
    summary = {"scenario": str(scenario.source), "settle_s": SETTLE_S, "band": BAND.tolist(),
               "open_loop": open_rows, "closed_loop": closed_rows}
    write_atomic(out_dir / "open_loop.csv", lambda tmp: open_df.to_csv(tmp, index=False))
    write_atomic(out_dir / "closed_loop.csv", lambda tmp: closed_df.to_csv(tmp, index=False))
    write_json_atomic(out_dir / "summary.json", summary)
    pivot = open_df.pivot_table(index=["noise", "shape", "estimator"], columns="component",
                                values="rmse", sort=False)
    print(f"Disturbance-estimate RMSE after {SETTLE_S:.0f} s (open loop, shared data):")
    print(pivot.to_string(float_format=lambda v: f"{v:.4f}"))
    print("\nClosed loop (estimator inside HETMPC):")
    print(closed_df.set_index(["noise", "shape", "estimator"])[
        ["triggers", "iae_x", "iae_y", "iae_phi"]].to_string(float_format=lambda v: f"{v:.3f}"))
    print(f"\nwrote {out_dir / 'summary.json'}, open_loop.csv, closed_loop.csv and plots")
    return summary
