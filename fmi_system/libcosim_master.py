"""Run an SSP archive of the loop in libcosim, an FMI master this project did not write.

libcosim (docs/design.md §8.3) loads the archive with its own SSP parser and FMI importer and
steps it with its fixed-step algorithm. Its step order, for every step from ``t_k``:

1. every FMU does ``doStep(t_k, T)`` with the inputs it holds (in parallel);
2. then the outputs are passed to the connected inputs.

So the plant integrates over ``[t_k, t_k+1]`` with the torques the controller computed in the
step before, from the measurement at ``t_k-1``: one step of computation delay, as ``mwmr run``
with ``controller.delay_steps = 1``. The disturbance FMU outputs ``f(t_k+1)`` after the step
from ``t_k``, so the plant sees ``f(t_k)`` during that step, as in ``mwmr run``.

The run goes on in a thread (``simulate_until``, which is where libcosim's real-time pacing
lives); this thread reads libcosim's time-series observer as steps complete and hands over
one row per step in the layout of ``mwmr run``'s log.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from fmi_system.errors import CosimError
from fmi_system.export import CONTROLLER, DISTURBANCE, PLANT
from fmi_system.runtime import CONTROLLER_OUTPUTS, DISTURBANCES, FLAGS
from fmi_system.ssp import System

PLANT_OUTPUTS = ("x", "y", "phi", "vx", "vy", "vphi", "w1", "w2", "w3", "w4",
                 "theta1", "theta2", "theta3", "theta4")
NS = 1_000_000_000


@dataclass
class CosimResult:
    """How a libcosim run went: steps done, wall time, real-time factors, and any failure."""

    steps: int
    wall_s: float
    real_time: bool
    real_time_factor: float
    """Simulated time over wall time for the whole run."""
    libcosim_rolling_rtf: float
    """libcosim's own rolling-average real-time factor at the end."""
    failure: str | None


class _Samples:
    """Values of observed variables at a step number, from a time-series observer."""

    def __init__(self, observer, execution) -> None:
        from libcosimpy.CosimEnums import CosimVariableType

        self.observer = observer
        self.index = {i.name.decode(): i.index for i in execution.slave_infos()}
        self.refs = {}
        for name, idx in self.index.items():
            self.refs[name] = {v.name.decode(): (v.reference, CosimVariableType(v.type))
                               for v in execution.slave_variables(idx)}
        self._kinds = {CosimVariableType.REAL: observer.time_series_real_samples,
                       CosimVariableType.INTEGER: observer.time_series_integer_samples}

    def watch(self, component: str, names) -> None:
        for name in names:
            ref, kind = self.refs[component][name]
            self.observer.start_time_series(self.index[component], ref, kind)

    def at(self, component: str, name: str, step: int) -> float:
        ref, kind = self.refs[component][name]
        # Ask for two samples and keep the first: libcosimpy trims its result by counting
        # step numbers equal to 0, which drops step 0 from a one-sample request.
        _times, steps, values = self._kinds[kind](self.index[component], ref, step, 2)
        if not steps or steps[0] != step:
            raise CosimError(f"libcosim has no sample of {component}.{name} at step {step}")
        return values[0]


def run_system(system: System, duration: float, real_time: bool = False,
               on_row: Callable[[dict], None] | None = None,
               on_step: Callable[[int], None] | None = None) -> CosimResult:
    """Run ``system`` for ``duration`` seconds in libcosim.

    Parameters
    ----------
    system : System
        A checked archive (:func:`fmi_system.ssp.read_system`) with components ``plant``,
        ``controller`` and ``disturbance``.
    duration : float
        Simulated time [s]; ``round(duration / T)`` steps.
    real_time : bool
        Pace the run to the wall clock (libcosim's real-time mode, target factor 1).
    on_row : callable, optional
        Called with one dict per step k, in order, as soon as step k is done: ``time``, the
        plant's outputs at ``t_k`` (``x`` ... ``theta4``), the torques applied from ``t_k``,
        the disturbance ``fx fy fw`` applied from ``t_k``, and the controller's outputs of
        its step at ``t_k`` (``triggered qp_failed fx_hat fy_hat fw_hat x_ref y_ref phi_ref
        solve_ms``).
    on_step : callable, optional
        Called with the number of rows handed over so far (for a progress bar).

    Returns
    -------
    CosimResult
        Steps done and timing; ``failure`` says why a run stopped early.

    Raises
    ------
    CosimError
        libcosim cannot load the archive.
    """
    from libcosimpy._internal import get_last_error_message
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    step_ns = int(round(system.step * NS))
    steps = int(round(duration / system.step))
    log_output_level(CosimLogLevel.ERROR)
    try:
        execution = CosimExecution.from_ssp_file(str(system.path), step_size=step_ns)
    except AssertionError:
        raise CosimError(f"{system.path}: libcosim cannot load it: "
                         f"{get_last_error_message()}") from None
    observer = CosimObserver.create_time_series(buffer_size=steps + 2)
    execution.add_observer(observer)
    samples = _Samples(observer, execution)
    missing = {PLANT, CONTROLLER, DISTURBANCE} - set(samples.index)
    if missing:
        raise CosimError(f"{system.path}: libcosim loaded no component {sorted(missing)[0]!r}")
    samples.watch(PLANT, PLANT_OUTPUTS)
    samples.watch(CONTROLLER, (*CONTROLLER_OUTPUTS, *FLAGS))
    samples.watch(DISTURBANCE, DISTURBANCES)
    if real_time:
        execution.real_time_simulation_enabled(True)
        execution.real_time_factor_target(1.0)

    outcome: dict[str, object] = {}

    def simulate() -> None:
        ok = execution.simulate_until(steps * step_ns)
        outcome["ok"] = ok
        if not ok:
            outcome["error"] = " ".join(get_last_error_message().split())

    wall0 = time.perf_counter()
    worker = threading.Thread(target=simulate, name="libcosim", daemon=True)
    worker.start()
    done = 0
    try:
        while done < steps:
            finished = not worker.is_alive()
            # Steps libcosim has done; while it runs, the newest one may not be observed yet.
            completed = execution.status().current_time // step_ns - (0 if finished else 1)
            while done + 1 <= completed and done < steps:
                if on_row is not None:
                    on_row(_row(samples, done, system.step))
                done += 1
                if on_step is not None:
                    on_step(done)
            if finished:
                break
            time.sleep(0.005)
    except BaseException:
        execution.stop()
        worker.join()
        raise
    worker.join()
    wall = time.perf_counter() - wall0
    failure = None
    if not outcome.get("ok", False) or done < steps:
        failure = (f"libcosim stopped after {done} of {steps} steps: "
                   f"{outcome.get('error') or 'a component refused a step'}")
    status = execution.status()
    return CosimResult(steps=done, wall_s=wall, real_time=real_time,
                       real_time_factor=done * system.step / wall if wall > 0 else 0.0,
                       libcosim_rolling_rtf=float(status.rolling_average_real_time_factor),
                       failure=failure)


def _row(samples: _Samples, k: int, step: float) -> dict:
    """Row k: the plant and the inputs it used from ``t_k``, and the controller's step at
    ``t_k`` (recorded after that step, at step number k + 1)."""
    row = {"time": k * step}
    row.update({n: samples.at(PLANT, n, k) for n in PLANT_OUTPUTS})
    row.update({n: samples.at(CONTROLLER, n, k) for n in ("tau1", "tau2", "tau3", "tau4")})
    row.update({n: samples.at(DISTURBANCE, n, k) for n in DISTURBANCES})
    row.update({n: samples.at(CONTROLLER, n, k + 1)
                for n in (*CONTROLLER_OUTPUTS[4:], *FLAGS)})
    return row
