"""Controllers as compositions of an MPC, a trigger policy and a disturbance observer.

This is the paper's Algorithm 1: after a solve at t_k the controller keeps applying the
stored sequence ``u*(s | t_k)``; the trigger decides when to re-solve (eq. 19-22); the
observer's estimate enters the prediction as a known disturbance and makes tracking
offset-free (DESIGN.md section 4). Coulomb friction is compensated by feed-forward:
``tau = u + Fc_hat(w)`` with the controller's own friction model (eq. 12: ``u = tau - Fc``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from controller.mpc import MPC, MPCSettings
from controller.names import OPEN_LOOP, parse_controller
from controller.observers import DisturbanceObserver, ObserverDiverged, make_observer
from controller.observers.base import ObserverSettings
from controller.triggers import TriggerPolicy, make_trigger
from plant_fmu.reference import RobotParams, body_jacobian, coulomb, rotation


@dataclass(frozen=True)
class Measurement:
    """What the sensors report at one sample.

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


def world_velocity(phi: float, w: np.ndarray, p: RobotParams) -> np.ndarray:
    """Wheel-driven world velocity ``v = R(phi) J_r w`` (eq. 1 and 3)."""
    return rotation(phi) @ body_jacobian(p.r, p.a) @ w


class TrackingController:
    """MPC + trigger + optional observer, stepped once per communication step.

    reference: function of t returning the reference state [x, y, phi, vx, vy, vphi]
    ((6,) for a float t, (N, 6) for an array); params: the controller's model of the robot
    (true or identified).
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
    ) -> None:
        self.name = name
        self.params = params
        self.mpc = mpc
        self.trigger = trigger
        self.observer = observer
        self.reference = reference
        self.step_size = step
        self.torque_limit = torque_limit
        self.horizon = mpc.settings.horizon
        self.qp_failures = 0
        self.observer_failures = 0
        self._sequence: np.ndarray | None = None
        self._predicted: np.ndarray | None = None
        self._sequence_start = 0
        self._u_prev = np.zeros(4)
        self._f_hat = np.zeros(3)

    def reset(self, measurement: Measurement) -> None:
        """Start a run from the first measurement."""
        self.trigger.reset()
        if self.observer is not None:
            self.observer.reset(measurement.pose)
        self._sequence = self._predicted = None
        self._u_prev = np.zeros(4)
        self._f_hat = np.zeros(3)
        self.qp_failures = self.observer_failures = 0

    def _update_observer(self, k: int, measurement: Measurement) -> None:
        if self.observer is None or k == 0:
            return
        try:
            self._f_hat = self.observer.update(
                measurement.pose, measurement.wheel_speed_avg, self.step_size
            )
        except ObserverDiverged:
            # Reported through observer_failures; the estimate restarts from zero.
            self.observer_failures += 1
            self.observer.reset(measurement.pose)
            self._f_hat = np.zeros(3)

    def step(self, k: int, measurement: Measurement) -> StepResult:
        """One step of Algorithm 1 at sample k (time k T)."""
        self._update_observer(k, measurement)
        t = k * self.step_size
        phi = float(measurement.pose[2])
        x = np.concatenate([measurement.pose,
                            world_velocity(phi, measurement.wheel_speed, self.params)])
        error = x - self.reference(t)
        index = k - self._sequence_start
        prediction_error = None
        if self._predicted is not None and index < len(self._predicted):
            prediction_error = x - self._predicted[index]
        result = StepResult(tau=np.zeros(4), f_hat=self._f_hat.copy())
        if self.trigger.decide(k, error, prediction_error):
            result.triggered = True
            future = self.reference(t + self.step_size * np.arange(1, self.horizon + 1))
            solution = self.mpc.solve(x, future, self._u_prev, self._f_hat)
            result.solve_ms = solution.solve_ms
            if solution.ok:
                self._sequence, self._predicted = solution.u, solution.x_pred
                self._sequence_start = k
            else:
                result.qp_failed = True
                self.qp_failures += 1
        index = k - self._sequence_start
        if self._sequence is not None and index < len(self._sequence):
            u = self._sequence[index]
        else:
            u = self._u_prev  # nothing stored is left: hold
        self._u_prev = u
        tau = u + coulomb(measurement.wheel_speed, self.params)
        result.tau = np.clip(tau, -self.torque_limit, self.torque_limit)
        return result


class OpenLoopController:
    """Plays a torque program tau(t) (identification experiments); no feedback."""

    def __init__(self, torques: Callable[[float], np.ndarray], step: float,
                 torque_limit: float) -> None:
        self.name = OPEN_LOOP
        self.torques = torques
        self.step_size = step
        self.torque_limit = torque_limit
        self.qp_failures = 0
        self.observer_failures = 0

    def reset(self, measurement: Measurement) -> None:
        """Nothing to reset."""

    def step(self, k: int, measurement: Measurement) -> StepResult:
        """The programmed torques at time k T, clipped to the torque limit."""
        tau = np.asarray(self.torques(k * self.step_size), dtype=float)
        return StepResult(tau=np.clip(tau, -self.torque_limit, self.torque_limit))


def mpc_settings(scenario, params: RobotParams) -> MPCSettings:
    """MPC settings from the scenario's [controller] section.

    The input bound leaves room for the friction feed-forward: ``|u_i| <= limit - fc_i``.
    """
    c = scenario.controller
    u_max = tuple(max(c.torque_limit - fc, 1e-6) for fc in params.fc)
    return MPCSettings(
        horizon=c.horizon, step=scenario.simulation.step, Q=tuple(c.Q), P=tuple(c.P),
        R=tuple(c.R), u_max=u_max, du_max=c.du_max, v_max=c.v_max, vphi_max=c.vphi_max,
        slack_weight=c.slack_weight, discretization=c.discretization, solver=c.solver,
    )


def observer_settings(scenario) -> ObserverSettings:
    """Observer settings from [observer]; the EKF's pose noise from [sensors]."""
    o = scenario.observer
    pose_std = tuple(max(s, o.ekf_r_floor) for s in scenario.sensors.pose_noise)
    return ObserverSettings(
        smo_k1=o.smo_k1, smo_k2=o.smo_k2, smo_k3=o.smo_k3, substeps=o.substeps,
        eso_bandwidth=o.eso_bandwidth, ekf_q_f=o.ekf_q_f, ekf_pose_std=pose_std,
    )


def build_controller(name: str, scenario, params: RobotParams):
    """The controller called ``name`` (one of CONTROLLERS or 'open-loop') for a scenario."""
    limit = scenario.controller.torque_limit
    step = scenario.simulation.step
    if name == OPEN_LOOP:
        exc = scenario.excitation
        exprs = (exc.tau1, exc.tau2, exc.tau3, exc.tau4)
        return OpenLoopController(lambda t: np.array([float(e(t)) for e in exprs]), step, limit)
    trigger_kind, observer_kind = parse_controller(name)
    tr = scenario.trigger
    c = scenario.controller
    trigger = make_trigger(trigger_kind, c.horizon, tr.epsilon, tr.sigma, tr.etmpc_epsilon,
                           tr.norm, tr.states)
    observer = make_observer(observer_kind, params, observer_settings(scenario))
    return TrackingController(name, params, MPC(params, mpc_settings(scenario, params)),
                              trigger, observer, scenario.reference.state, step, limit)
