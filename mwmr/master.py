"""The co-simulation master: drives the plant FMU through FMPy's ``FMU2Slave``.

Each communication step (docs/design.md §5): read the FMU's outputs, pass them through
the sensor model, step the controller, log one row (flushed at once, so an interrupted run
leaves a readable log), set ``tau1..tau4`` and the disturbance ``fx fy fw``, ``doStep``.
"""

from __future__ import annotations

import errno
import math
import shutil
import tempfile
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import msgspec
import numpy as np
import pandas as pd
from threadpoolctl import threadpool_limits
from tqdm import tqdm

from controller.compose import Measurement, build_controller, measure_wheel_speeds
from controller.metrics import compute_metrics
from controller.names import OPEN_LOOP
from mwmr.plots import RUN_FIGURES, all_figures
from mwmr.runfolder import run_folder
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

    BLOCK = 1024
    """Samples of pose noise drawn at once (the same numbers as one draw per sample)."""

    def __init__(self, pose_noise, encoder_counts: int, step: float, seed: int) -> None:
        self.pose_noise = np.asarray(pose_noise, dtype=float)
        self.resolution = 2 * np.pi / encoder_counts if encoder_counts else 0.0
        self.step = step
        self.rng = np.random.default_rng(seed)
        self._theta_prev: np.ndarray | None = None
        self._noise = np.zeros((0, 3))
        self._next = 0

    def measure(self, outputs: np.ndarray) -> Measurement:
        """Turn the FMU's outputs (in OUTPUTS order) into a measurement."""
        if self._next == len(self._noise):
            self._noise = self.pose_noise * self.rng.standard_normal((self.BLOCK, 3))
            self._next = 0
        pose = outputs[0:3] + self._noise[self._next]
        self._next += 1
        w = outputs[6:10]
        theta = outputs[10:14]
        if self.resolution:
            theta = np.round(theta / self.resolution) * self.resolution
        speed, avg = measure_wheel_speeds(theta, self._theta_prev, w, self.step,
                                          from_angles=bool(self.resolution))
        self._theta_prev = theta
        return Measurement(pose=pose, theta=theta, wheel_speed=speed, wheel_speed_avg=avg)


RUN_OUTPUTS = ("log.csv", "metrics.json", *RUN_FIGURES)
"""What a run writes into its folder (an earlier run's files of these names are removed)."""


def run_scenario(
    scenario,
    controller: str,
    out_dir: Path | None = None,
    params: RobotParams | None = None,
    progress: bool = True,
    fmu: Path | None = None,
    figures: bool = False,
    max_qp_failures: int | None = None,
) -> RunResult:
    """Co-simulate ``scenario`` with the named controller (docs/design.md §5.1).

    With ``out_dir`` the folder is one unit (:mod:`mwmr.runfolder`): locked for the run,
    cleared of an earlier run's results, the log written one flushed row per step, then the
    figures, then ``metrics.json`` last, with ``complete`` and, if not, the ``reason``.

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
    figures : bool
        Also write Figs. 2-6 into ``out_dir`` (after a complete closed-loop run).
    max_qp_failures : int, optional
        More failed MPC solves make the run fail (``RunError``, metrics ``complete`` false);
        default: only a run in which every solve failed.

    Returns
    -------
    RunResult
        The log as a DataFrame and the metrics.

    Raises
    ------
    RunError
        After an FMU error, a failed log write, or too many failed MPC solves, with the
        log's whole rows on disk.
    mwmr.runfolder.OutputError
        ``out_dir`` cannot be used, or another run holds it.
    """
    if out_dir is None:
        tmp = Path(tempfile.mkdtemp(prefix="mwmr-run-"))
        try:
            return _run(scenario, controller, tmp, False, params, progress, fmu, False,
                        max_qp_failures)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    with run_folder(Path(out_dir), RUN_OUTPUTS) as out:
        return _run(scenario, controller, out, True, params, progress, fmu, figures,
                    max_qp_failures)


def _run(scenario, controller: str, out: Path, keep: bool, params: RobotParams | None,
         progress: bool, fmu: Path | None, figures: bool,
         max_qp_failures: int | None) -> RunResult:
    sim = scenario.simulation
    steps = int(round(sim.duration / sim.step))
    plant_values = scenario.plant.fmu_start_values()
    params = params or scenario.controller_model()
    ctrl = build_controller(controller, scenario, params)
    sensors = Sensors(scenario.sensors.pose_noise, scenario.sensors.encoder_counts, sim.step,
                      sim.seed)
    try:
        plant = PlantInstance(fmu or fmu_path(), plant_values, name=controller)
    except PlantError as exc:
        raise RunError(f"FMU initialization failed: {exc}") from None
    times = np.arange(steps) * sim.step
    disturbance = scenario.disturbance.evaluate(times)
    pose_ref = scenario.reference.evaluate(times)
    cpu = 0.0
    delay = scenario.controller.delay_steps
    pending = deque([np.zeros(4)] * delay)  # torques computed, not yet applied (the delay)
    wall0 = time.perf_counter()
    failure = None
    log_file = out / "log.csv"
    # The controller's matrices are 6 x 6: BLAS threads only add synchronization
    # (bench/bench_e2e.py measures the difference).
    try:
        with (threadpool_limits(limits=1, user_api="blas"),
              open(log_file, "wb", buffering=0) as fh):
            rows = RowWriter(fh)
            try:
                rows.write(LOG_COLUMNS)
                for k in tqdm(range(steps), desc=f"{controller}", unit="step", delay=2.0,
                              disable=not progress, leave=False):
                    try:
                        outputs = plant.outputs()
                    except PlantError as exc:
                        failure = f"FMU error at t = {times[k]:g} s: {exc}"
                        break
                    meas = sensors.measure(outputs)
                    c0 = time.process_time()
                    if k == 0:
                        ctrl.reset(meas)
                    res = ctrl.step(k, meas)
                    cpu += time.process_time() - c0
                    pending.append(res.tau)
                    tau = pending.popleft().tolist()
                    sensed = outputs.tolist()
                    f_k = disturbance[k].tolist()
                    rows.write([
                        f"{times[k]:.10g}",
                        float_fields(meas.pose.tolist() + sensed[3:6] + pose_ref[k].tolist() + tau
                                     + meas.wheel_speed.tolist() + meas.theta.tolist() + f_k
                                     + res.f_hat.tolist()),
                        "1" if res.triggered else "0", "1" if res.qp_failed else "0",
                        "" if res.solve_ms is None else f"{res.solve_ms:.4f}",
                        float_fields(sensed[0:3]),
                    ])
                    try:
                        plant.step(tau + f_k, times[k], sim.step)
                    except PlantError as exc:
                        failure = f"FMU error at t = {times[k]:g} s: {exc}"
                        break
            except OSError as exc:
                failure = f"cannot write {log_file}: {exc.strerror or exc}"
                rows.cut()
            except KeyboardInterrupt:
                if keep:
                    _finish(out, _metrics(pd.read_csv(log_file), sim, controller, scenario,
                                          ctrl, cpu, wall0, "interrupted"))
                raise
    finally:
        plant.close()
    if failure is None and ctrl.qp_failures > _allowed(max_qp_failures, ctrl.qp_attempts):
        failure = (f"{ctrl.qp_failures} of {ctrl.qp_attempts} MPC solves failed (last: "
                   f"{ctrl.last_qp_status}); the controller never had a usable plan"
                   if ctrl.qp_failures == ctrl.qp_attempts else
                   f"{ctrl.qp_failures} of {ctrl.qp_attempts} MPC solves failed, more than "
                   f"--max-qp-failures {max_qp_failures} (last: {ctrl.last_qp_status})")
    log = pd.read_csv(log_file)
    metrics = _metrics(log, sim, controller, scenario, ctrl, cpu, wall0, failure)
    if keep:
        if figures and failure is None and controller != OPEN_LOOP:
            all_figures({controller: log}, out)
        _finish(out, metrics)
    if failure is not None:
        raise RunError(f"{failure}; log up to that step in {log_file}")
    return RunResult(log=log, metrics=metrics)


_JSON = msgspec.json.Encoder()


def float_fields(values: list[float]) -> str:
    """``values`` as comma-separated CSV fields, each float in its shortest round-trip form.

    That is what ``repr`` writes (and :mod:`csv` with it), but by msgspec's JSON encoder,
    about 10x faster on a log row (docs/design.md §5.1); its exponents read ``1e-7`` where
    ``repr`` reads ``1e-07``, the same number. JSON has no NaN or infinity, so a row that
    holds one is written with ``repr`` (``nan``, ``inf``, as pandas reads them).

    Parameters
    ----------
    values : list of float
        The numbers of the fields.

    Returns
    -------
    str
        The fields joined by commas.
    """
    if math.isfinite(sum(values)):  # an overflowing sum only takes the repr path
        return _JSON.encode(values)[1:-1].decode()
    return ",".join(map(repr, values))


class RowWriter:
    """CSV rows onto an unbuffered file, one write per row: a row reaches the file system at
    once (an interrupted run leaves a readable log), and a refused or short write is cut back
    to the last whole row (:meth:`cut`).

    A row is a list of fields already formatted (numbers by :func:`float_fields`); no field
    may need quoting."""

    def __init__(self, fh) -> None:
        self.fh = fh
        self.whole = 0  # bytes of the file that hold whole rows

    def write(self, row: list[str]) -> None:
        data = (",".join(row) + "\r\n").encode()
        written = self.fh.write(data)
        if written != len(data):
            raise OSError(errno.ENOSPC, "short write (file system full?)")
        self.whole += written

    def cut(self) -> None:
        """Drop a partly written row (best effort: the file system may refuse that too)."""
        try:
            self.fh.truncate(self.whole)
        except OSError:
            pass


def _metrics(log: pd.DataFrame, sim, controller: str, scenario, ctrl, cpu: float,
             wall0: float, failure: str | None) -> dict:
    metrics = compute_metrics(log, sim.step)
    metrics.update(
        controller=controller,
        scenario=str(scenario.source),
        complete=failure is None,
        reason=failure,
        qp_failures=ctrl.qp_failures,
        observer_failures=ctrl.observer_failures,
        controller_cpu_s=cpu,
        solve_cpu_s=ctrl.solve_cpu_s,
        observer_cpu_s=ctrl.observer_cpu_s,
        wall_s=time.perf_counter() - wall0,
    )
    return metrics


def _allowed(max_qp_failures: int | None, attempts: int) -> int:
    """QP failures a run may have: ``max_qp_failures``, or by default all but one."""
    return max(attempts - 1, 0) if max_qp_failures is None else max_qp_failures


def _finish(out: Path, metrics: dict) -> None:
    """Write ``metrics.json``, the run's last file (best effort when the disk is full)."""
    try:
        write_json_atomic(out / "metrics.json", metrics)
    except OSError:
        if metrics["complete"]:
            raise
