"""Controllers as compositions of an MPC, a trigger policy and a disturbance observer.

This is the paper's Algorithm 1 (docs/design.md §4.5): after a solve at t_k the controller
keeps applying the stored sequence ``u*(s | t_k)``; the trigger decides when to re-solve
(eq. 19-22); the observer's estimate enters the prediction as a known disturbance and makes
tracking offset-free. Friction is compensated by feed-forward: ``tau = u + Fc_hat(w)`` with
the controller's own friction model (eq. 12: ``u = tau - Fc``).
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from controller.continuation import CONTINUATIONS, Continuation, Hold
from controller.mpc import MPC
from controller.names import OPEN_LOOP, parse_controller
from controller.observers import DisturbanceObserver, ObserverDiverged, build_observer
from controller.settings import FAST_SOLVER, MPCSettings
from controller.triggers import TriggerPolicy, build_trigger
from plant_fmu.reference import RobotParams, body_jacobian


class Measurement(NamedTuple):
    """What the sensors report at one sample (immutable; a named tuple, built every step).

    pose: measured [x, y, phi] (with noise when the scenario asks); theta: measured wheel
    angles (quantized by the encoders); wheel_speed: wheel speeds for state feedback [rad/s];
    wheel_speed_avg: average wheel speed over the last step, encoder increment / T.
    """

    pose: np.ndarray
    theta: np.ndarray
    wheel_speed: np.ndarray
    wheel_speed_avg: np.ndarray


@dataclass
class StepResult:
    """What the controller did at one step."""

    tau: np.ndarray
    triggered: bool = False
    qp_failed: bool = False
    solve_ms: float | None = None
    f_hat: np.ndarray = field(default_factory=lambda: np.zeros(3))


def measure_wheel_speeds(theta: np.ndarray, theta_prev: np.ndarray | None, w: np.ndarray,
                         step: float, from_angles: bool) -> tuple[np.ndarray, np.ndarray]:
    """Wheel speeds as a controller sees them (:class:`Measurement`).

    Parameters
    ----------
    theta : numpy.ndarray
        (4,) wheel angles now [rad].
    theta_prev : numpy.ndarray or None
        (4,) wheel angles one step earlier; None at the first sample.
    w : numpy.ndarray
        (4,) wheel speeds as a tachometer reports them [rad/s].
    step : float
        Sampling time T [s].
    from_angles : bool
        Quantized encoders report speed only as an increment: use it for feedback too.

    Returns
    -------
    wheel_speed, wheel_speed_avg : numpy.ndarray
        The speed for state feedback and the average speed over the last step,
        ``(theta - theta_prev) / T`` (``w`` at the first sample).
    """
    average = w if theta_prev is None else (theta - theta_prev) / step
    return (average if from_angles else w), average


class StepGrid:
    """A signal of time on the step grid, ``f(k T)``, evaluated in vectorized blocks and kept
    (docs/design.md §4.5): a step reads rows of a table instead of evaluating the scenario's
    expressions. The controller keeps its reference so; the disturbance FMU its ``f(t)``.

    Parameters
    ----------
    signal : callable
        ``t -> f(t)``, shape (N, m) for an array t of shape (N,).
    step : float
        Communication step T [s].
    block : int
        Steps evaluated at once.
    """

    def __init__(self, signal: Callable[[np.ndarray], np.ndarray], step: float,
                 block: int = 1024) -> None:
        self.signal = signal
        self.step = step
        self.block = block
        self._first = 0
        self._rows = np.zeros((0, 0))

    def rows(self, k: int, count: int) -> np.ndarray:
        """``f((k + i) T)``, i = 0..count-1, shape (count, m) (a view: do not modify)."""
        start = k - self._first
        if start < 0 or start + count > len(self._rows):
            self._first = k
            self._rows = self.signal(self.step * np.arange(k, k + max(count, self.block)))
            start = 0
        return self._rows[start:start + count]


class TrackingController:
    """MPC + trigger + optional observer, stepped once per communication step.

    Parameters
    ----------
    name : str
        The controller's name (``smo-hetmpc``), for logs and messages.
    params : RobotParams
        The controller's model of the robot (true or identified); its friction law gives the
        feed-forward.
    mpc : MPC
        The QP of eq. (17)-(18).
    trigger : TriggerPolicy
        When to re-solve (eq. 19-22).
    observer : DisturbanceObserver or None
        The disturbance estimate (eq. 27-31), or none.
    reference : callable
        ``t -> [x, y, phi, vx, vy, vphi]``: (6,) for a float t, (N, 6) for an array.
    step : float
        Communication step T [s].
    torque_limit : float
        ``|tau_i|`` bound [N m]; the torques are clipped to it.
    continuation : Continuation, optional
        The law after the stored sequence until ``trigger.max_interval`` (default: hold).
    """

    def __init__(
        self,
        name: str,
        params: RobotParams,
        mpc: MPC,
        trigger: TriggerPolicy,
        observer: DisturbanceObserver | None,
        reference: Callable[[float], np.ndarray],
        step: float,
        torque_limit: float,
        continuation: Continuation | None = None,
    ) -> None:
        self.name = name
        self.params = params
        self._friction = params.friction
        self.mpc = mpc
        self.trigger = trigger
        self.observer = observer
        self.reference = reference
        self._grid = StepGrid(reference, step)
        self._j_r = body_jacobian(params.r, params.a)
        self.step_size = step
        self.torque_limit = torque_limit
        self.horizon = mpc.settings.horizon
        #: reference rows a step reads: now, the horizon and a longer interval's
        self._ahead = max(self.horizon, trigger.max_interval) + 1
        self.continuation = continuation if continuation is not None else Hold(mpc)
        self.qp_failures = 0
        self.qp_attempts = 0
        self.last_qp_status: str | None = None
        self.observer_failures = 0
        #: CPU time [s] spent in MPC solves and in observer updates since :meth:`reset`
        self.solve_cpu_s = self.observer_cpu_s = 0.0
        self._sequence: np.ndarray | None = None
        self._sequence_start = 0
        self._u_prev = np.zeros(4)
        self._f_hat = np.zeros(3)

    def reset(self, measurement: Measurement) -> None:
        """Start a run from the first measurement."""
        self.trigger.reset()
        if self.observer is not None:
            self.observer.reset(measurement.pose)
        self._sequence = None
        self._u_prev = np.zeros(4)
        self._f_hat = np.zeros(3)
        self.qp_failures = self.qp_attempts = self.observer_failures = 0
        self.last_qp_status = None
        self.solve_cpu_s = self.observer_cpu_s = 0.0

    def _update_observer(self, k: int, measurement: Measurement) -> None:
        if self.observer is None or k == 0:
            return
        c0 = time.process_time()
        try:
            self._f_hat = self.observer.update(
                measurement.pose, measurement.wheel_speed_avg, self.step_size
            )
        except ObserverDiverged:
            # Reported through observer_failures; the estimate restarts from zero.
            self.observer_failures += 1
            self.observer.reset(measurement.pose)
            self._f_hat = np.zeros(3)
        finally:
            self.observer_cpu_s += time.process_time() - c0

    def step(self, k: int, measurement: Measurement) -> StepResult:
        """One step of Algorithm 1 at sample k (time k T), docs/design.md §4.5.

        Parameters
        ----------
        k : int
            Sample index, increasing by one per call (k = 0 after :meth:`reset`).
        measurement : Measurement
            What the sensors report at time k T.

        Returns
        -------
        StepResult
            The torques to apply, whether the MPC was solved (and failed), its solve time
            and the disturbance estimate used.
        """
        self._update_observer(k, measurement)
        # x = [pose, v], v = R(phi) J_r w the wheel-driven world velocity (eq. 1 and 3), the
        # rotation in floats
        ux, uy, vphi = (self._j_r @ measurement.wheel_speed).tolist()
        px, py, phi = measurement.pose.tolist()
        c, s = math.cos(phi), math.sin(phi)
        x = np.array([px, py, phi, c * ux - s * uy, s * ux + c * uy, vphi])
        error = x - self._grid.rows(k, self._ahead)[0]
        index = k - self._sequence_start
        prediction_error = None
        if self.trigger.reads_prediction and self._sequence is not None:
            predicted = self.continuation.predicted(index)
            if predicted is not None:
                prediction_error = x - predicted
        triggered = qp_failed = False
        solve_ms = None
        if self.trigger.decide(k, error, prediction_error):
            triggered = True
            future = self._grid.rows(k + 1, self.horizon)
            c0 = time.process_time()
            solution = self.mpc.solve(x, future, self._u_prev, self._f_hat)
            self.solve_cpu_s += time.process_time() - c0
            self.qp_attempts += 1
            self.last_qp_status = solution.status
            solve_ms = solution.solve_ms
            if solution.ok:
                self._sequence = solution.u
                self._sequence_start = k
                longer = (self._grid.rows(k + 1, self.trigger.max_interval)
                          if self.trigger.max_interval > self.horizon else None)
                self.continuation.begin(solution, longer)
            else:
                qp_failed = True
                self.qp_failures += 1
            index = k - self._sequence_start
        if self._sequence is not None and index < len(self._sequence):
            u = self._sequence[index]
        elif self._sequence is not None and index < self.trigger.max_interval:
            u = self.continuation.input(index, x, self._u_prev)
        else:
            u = self._u_prev  # nothing stored is left: hold
        self._u_prev = u
        tau = u + self._friction.feedforward(measurement.wheel_speed)
        tau = np.minimum(np.maximum(tau, -self.torque_limit), self.torque_limit)
        return StepResult(tau, triggered, qp_failed, solve_ms, self._f_hat.copy())


class OpenLoopController:
    """Plays a torque program tau(t) (identification experiments); no feedback."""

    def __init__(self, torques: Callable[[float], np.ndarray], step: float,
                 torque_limit: float) -> None:
        self.name = OPEN_LOOP
        self.torques = torques
        self.step_size = step
        self.torque_limit = torque_limit
        self.qp_failures = self.qp_attempts = 0
        self.last_qp_status = None
        self.observer_failures = 0
        self.solve_cpu_s = self.observer_cpu_s = 0.0

    def reset(self, measurement: Measurement) -> None:
        """Nothing to reset."""

    def step(self, k: int, measurement: Measurement) -> StepResult:
        """The programmed torques at time k T, clipped to the torque limit."""
        tau = np.asarray(self.torques(k * self.step_size), dtype=float)
        return StepResult(tau=np.clip(tau, -self.torque_limit, self.torque_limit))


def shared_mpc(params: RobotParams, settings: MPCSettings, step: float) -> MPC:
    """The MPC for these settings, built once per process when its solves keep no state.

    Building the QP in CVXPY and compiling it takes about 0.2 s, as long as a whole 160 s
    run of some controllers, so a process that runs many (a Dask worker of a study, a
    notebook) shares one MPC per model, settings and step (docs/design.md §5.5), where
    that changes no result: every solve sets all of the QP's parameters, and DAQP (the fast
    path) or a CVXPY solver with ``warm_start = false`` starts from nothing of the previous
    solve. Through CVXPY with ``warm_start`` (the default) the next run would solve first
    on the kept solver instance, which moves Clarabel's results by rounding (~1e-16): such
    an MPC is built per run.
    Controllers built with the same settings hold the same object: treat it as read-only.

    Parameters
    ----------
    params : RobotParams
        The controller's model of the robot.
    settings : MPCSettings
        The ``[controller]`` section.
    step : float
        Communication step T [s].

    Returns
    -------
    MPC
    """
    if settings.solver == FAST_SOLVER or not settings.warm_start:
        return _cached_mpc(params, settings, float(step))
    return MPC(params, settings, step)


@functools.lru_cache(maxsize=16)
def _cached_mpc(params: RobotParams, settings: MPCSettings, step: float) -> MPC:
    return MPC(params, settings, step)


def build_controller(name: str, scenario, params: RobotParams):
    """The controller called ``name`` (see :func:`parse_controller`, or ``open-loop``).

    Parameters
    ----------
    name : str
        Controller name, e.g. ``"smo-hetmpc"``.
    scenario : scenarios.Scenario
        The validated scenario: its ``controller``, ``trigger``, ``observer``, ``sensors``,
        ``reference``, ``excitation`` and ``simulation.step`` are used.
    params : RobotParams
        The controller's model of the robot (true or identified).

    Returns
    -------
    TrackingController or OpenLoopController
    """
    c = scenario.controller
    step = scenario.simulation.step
    if name == OPEN_LOOP:
        exc = scenario.excitation
        exprs = (exc.tau1, exc.tau2, exc.tau3, exc.tau4)
        return OpenLoopController(lambda t: np.array([float(e(t)) for e in exprs]), step,
                                  c.torque_limit)
    trigger_name, observer_name = parse_controller(name)
    trigger = build_trigger(trigger_name, c.horizon, scenario.trigger)
    observer = None if observer_name is None else build_observer(
        observer_name, params, scenario.observer, scenario.sensors.pose_noise)
    mpc = shared_mpc(params, c, step)
    continuation = CONTINUATIONS[scenario.trigger.continuation](mpc)
    return TrackingController(name, params, mpc, trigger, observer, scenario.reference.state,
                              step, c.torque_limit, continuation)
