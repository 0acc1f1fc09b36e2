"""The co-simulation master: drives the plant FMU through FMPy's ``FMU2Slave``.

Each communication step (docs/design.md §5): read the FMU's outputs, pass them through
the sensor model, step the controller, log one row (flushed at once, so an interrupted run
leaves a readable log), set ``tau1..tau4`` and the disturbance ``fx fy fw``, ``doStep``.
"""

from __future__ import annotations

import csv
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from threadpoolctl import threadpool_limits
from tqdm import tqdm

from controller.compose import Measurement, build_controller
from controller.metrics import compute_metrics
from plant_fmu.build import fmu_path
from plant_fmu.files import write_json_atomic
from plant_fmu.instance import PlantError, PlantInstance
from plant_fmu.reference import RobotParams

LOG_COLUMNS = [
    "time", "x", "y", "phi", "vx", "vy", "vphi", "x_ref", "y_ref", "phi_ref",
    "tau1", "tau2", "tau3", "tau4", "w1", "w2", "w3", "w4",
    "theta1", "theta2", "theta3", "theta4", "fx", "fy", "fw",
    "fx_hat", "fy_hat", "fw_hat", "triggered", "qp_failed", "solve_ms",
    "x_true", "y_true", "phi_true",
]
"""Log columns. ``x y phi theta* w*`` are what the sensors report (noise, quantization);
``x_true y_true phi_true`` the plant's pose; ``vx vy vphi`` the plant's wheel-driven velocity."""


class RunError(RuntimeError):
    """A failure during a run (FMU error); the log up to the failure is on disk."""


@dataclass
class RunResult:
    """A finished run: its log as a DataFrame and its metrics (docs/design.md §5)."""

    log: pd.DataFrame
    metrics: dict


class Sensors:
    """Pose noise and encoder quantization from the scenario's [sensors] section.

    Parameters
    ----------
    pose_noise : sequence of float
        Standard deviations of the pose noise ``[m, m, rad]``.
    encoder_counts : int
        Counts per wheel revolution; 0 for ideal encoders.
    step : float
        Communication step T [s] (wheel speed = encoder increment / T).
    seed : int
        Seed of the noise.
    """

    def __init__(self, pose_noise, encoder_counts: int, step: float, seed: int) -> None:
        self.pose_noise = np.asarray(pose_noise, dtype=float)
        self.resolution = 2 * np.pi / encoder_counts if encoder_counts else 0.0
        self.step = step
        self.rng = np.random.default_rng(seed)
        self._theta_prev: np.ndarray | None = None

    def measure(self, outputs: np.ndarray) -> Measurement:
        """Turn the FMU's outputs (in OUTPUTS order) into a measurement."""
        pose = outputs[0:3] + self.pose_noise * self.rng.standard_normal(3)
        w = outputs[6:10]
        theta = outputs[10:14]
        if self.resolution:
            theta = np.round(theta / self.resolution) * self.resolution
        avg = w if self._theta_prev is None else (theta - self._theta_prev) / self.step
        self._theta_prev = theta
        # Quantized encoders give speed only as an increment; ideal ones report w directly.
        speed = avg if self.resolution else w
        return Measurement(pose=pose, theta=theta, wheel_speed=speed, wheel_speed_avg=avg)


def run_scenario(
    scenario,
    controller: str,
    out_dir: Path | None = None,
    params: RobotParams | None = None,
    progress: bool = True,
    fmu: Path | None = None,
) -> RunResult:
    """Co-simulate ``scenario`` with the named controller (docs/design.md §5.1).

    Parameters
    ----------
    scenario : scenarios.Scenario
        The validated scenario.
    controller : str
        Controller name (``smo-hetmpc``, ``open-loop``, ...; see :mod:`controller.names`).
    out_dir : Path, optional
        Where ``log.csv`` and ``metrics.json`` go; None: a temporary folder, removed.
    params : RobotParams, optional
        The controller's model of the robot; default the scenario's (the plant's
        parameters with those of its ``[model]`` section).
    progress : bool
        Show a progress bar on long runs.
    fmu : Path, optional
        The plant FMU; default the cached build.

    Returns
    -------
    RunResult
        The log as a DataFrame and the metrics.

    Raises
    ------
    RunError
        After an FMU error, with the log flushed up to the failing step.
    """
    sim = scenario.simulation
    steps = int(round(sim.duration / sim.step))
    plant_values = scenario.plant.fmu_start_values()
    params = params or scenario.controller_model()
    ctrl = build_controller(controller, scenario, params)
    sensors = Sensors(scenario.sensors.pose_noise, scenario.sensors.encoder_counts, sim.step,
                      sim.seed)
    keep = out_dir is not None
    out = Path(out_dir) if keep else Path(tempfile.mkdtemp(prefix="mwmr-run-"))
    out.mkdir(parents=True, exist_ok=True)
    try:
        plant = PlantInstance(fmu or fmu_path(), plant_values, name=controller)
    except PlantError as exc:
        raise RunError(f"FMU initialization failed: {exc}") from None
    times = np.arange(steps) * sim.step
    disturbance = scenario.disturbance.evaluate(times)
    pose_ref = scenario.reference.evaluate(times)
    cpu = 0.0
    delay = scenario.controller.delay_steps
    pending = [np.zeros(4)] * delay  # torques computed, not yet applied (computation delay)
    wall0 = time.perf_counter()
    failure = None
    # The controller's matrices are 6 x 6: BLAS threads only add synchronization
    # (bench/bench_e2e.py measures the difference).
    try:
        with (threadpool_limits(limits=1, user_api="blas"),
              open(out / "log.csv", "w", newline="") as fh):
            writer = csv.writer(fh)
            writer.writerow(LOG_COLUMNS)
            for k in tqdm(range(steps), desc=f"{controller}", unit="step", delay=2.0,
                          disable=not progress, leave=False):
                outputs = np.array(plant.outputs())
                meas = sensors.measure(outputs)
                c0 = time.process_time()
                if k == 0:
                    ctrl.reset(meas)
                res = ctrl.step(k, meas)
                cpu += time.process_time() - c0
                pending.append(res.tau)
                tau = pending.pop(0)
                writer.writerow([
                    f"{times[k]:.10g}", *meas.pose, *outputs[3:6], *pose_ref[k], *tau,
                    *meas.wheel_speed, *meas.theta, *disturbance[k], *res.f_hat,
                    int(res.triggered), int(res.qp_failed),
                    "" if res.solve_ms is None else f"{res.solve_ms:.4f}", *outputs[0:3],
                ])
                fh.flush()  # one row per step on disk: an interrupted run stays readable
                try:
                    plant.step([*tau, *disturbance[k]], times[k], sim.step)
                except PlantError as exc:
                    failure = f"FMU error at t = {times[k]:g} s: {exc}"
                    break
    finally:
        plant.close()
    log = pd.read_csv(out / "log.csv")
    if failure is not None:
        raise RunError(f"{failure}; log up to that step in {out / 'log.csv'}")
    metrics = compute_metrics(log, sim.step)
    metrics.update(
        controller=controller,
        scenario=str(scenario.source),
        qp_failures=ctrl.qp_failures,
        observer_failures=ctrl.observer_failures,
        controller_cpu_s=cpu,
        solve_cpu_s=ctrl.solve_cpu_s,
        observer_cpu_s=ctrl.observer_cpu_s,
        wall_s=time.perf_counter() - wall0,
    )
    if keep:
        write_json_atomic(out / "metrics.json", metrics)
    else:
        shutil.rmtree(out, ignore_errors=True)
    return RunResult(log=log, metrics=metrics)
