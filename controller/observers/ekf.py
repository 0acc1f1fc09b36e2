"""Extended Kalman filter baseline: the pose augmented with the disturbance as a random walk.

State ``x = [x, y, phi, fx, fy, fw]`` (6,): world-frame pose and body-frame disturbance ``f``
of eq. (23-24).  Built on ``filterpy.kalman.ExtendedKalmanFilter`` through its extension points: the
filter's ``predict_x`` is overridden with the nonlinear propagation below (filterpy's own
``predict`` then propagates the covariance with the Jacobian ``F``), and ``update`` is
filterpy's with an angle-wrapping residual.

Process model over one interval ``dt`` with the average wheel speeds ``w`` (eq. 24, midpoint
rotation):

    v       = J_r w + f                       body velocity incl. disturbance
    phi_m   = phi + dt v_phi / 2              heading at the interval's midpoint
    p'      = p + dt R(phi_m) v
    f'      = f                               (random walk)

Jacobian ``F_j = d x' / d x`` (6x6): identity plus ``dt R'(phi_m) v`` in the heading column of the
pose rows, ``dt R(phi_m)`` in the ``f`` columns of the pose rows and ``dt^2/2 R'(phi_m) v`` added in
the ``fw`` column (``phi_m`` depends on ``fw``); ``R' = dR/dphi``.

Noise: ``Q = blockdiag(Q_pose, q_f dt I)`` where ``q_f`` is the spectral density of the random
walk [(m/s)^2/s] (the cross terms of the exact discretisation, O(dt^2 q_f), are neglected);
``Q_pose = diag(q_pose)`` per-step pose variances (e.g. :func:`encoder_pose_noise`), by default
a floor of ``(1e-4)^2``.  Measurement ``z = [x, y, phi]``, ``H = [I 0]``,
``R = diag(pose_std^2)``.  Initial covariance: pose ``diag(pose_std^2)``, disturbance
``(0.3 m/s)^2 I`` (0.3 is above the largest disturbance of eq. 35, 0.235 m/s: a prior that
does not stiffen the start).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter
from pydantic import Field, TypeAdapter

from controller.settings import NonNegative, Positive, Vector
from plant_fmu.reference import RobotParams

from .base import DisturbanceObserver, wrap_angle

__all__ = ["EKFObserver", "encoder_pose_noise", "pose_residual"]

#: Prior standard deviation of each disturbance component at reset [m/s, m/s, rad/s].
F_PRIOR_STD = 0.3
#: Default per-step pose process-noise standard deviation when none is given [m, m, rad].
POSE_NOISE_FLOOR = 1e-4

_H = np.hstack([np.eye(3), np.zeros((3, 3))])
_EYE6 = np.eye(6)
_POSE_STD = TypeAdapter(Vector(Positive, 3))


def pose_residual(z: np.ndarray, hx: np.ndarray) -> np.ndarray:
    """Measurement residual ``z - h(x)`` with the heading difference wrapped to [-pi, pi)."""
    y = np.asarray(z, dtype=float) - np.asarray(hx, dtype=float)
    y[2] = wrap_angle(y[2])
    return y


def encoder_pose_noise(params: RobotParams, quantum: float) -> np.ndarray:
    """Per-step pose variances ``[m^2, m^2, rad^2]`` caused by encoder quantisation.

    Each wheel angle is rounded to ``quantum`` [rad] (uniform error, variance q^2/12), so an
    angle increment has variance ``q^2/6``; the pose increment ``R J_r dtheta`` then has the
    covariance ``(q^2/6) R J_r J_r^T R^T = (q^2/6)(r^2/4) diag(1, 1, 1/a^2)`` (rotation
    invariant).  Correlation between consecutive increments is neglected.
    """
    q2 = float(quantum) ** 2 / 6.0
    return q2 * params.r**2 / 4.0 * np.array([1.0, 1.0, 1.0 / params.a**2])


class PoseDisturbanceEKF(ExtendedKalmanFilter):
    """filterpy's EKF with the nonlinear prediction of this module (``predict_x``).

    transition: ``(x, w, dt) -> (x', F)``, the propagation and its Jacobian at ``x``;
    :meth:`predict` takes ``u = (w, dt)``. The posterior covariance is kept symmetric.
    """

    def __init__(self, transition: Callable[[np.ndarray, np.ndarray, float],
                                            tuple[np.ndarray, np.ndarray]]) -> None:
        super().__init__(dim_x=6, dim_z=3)
        self.transition = transition

    def predict_x(self, u: tuple[np.ndarray, float] = (np.zeros(4), 0.0)) -> None:
        """``x = g(x, w)`` and the Jacobian ``F`` at the prior ``x`` (filterpy's hook)."""
        w, dt = u
        self.x, self.F = self.transition(np.asarray(self.x, dtype=float).reshape(-1), w, dt)

    def update(self, z: np.ndarray, **kwargs) -> None:
        """filterpy's update, then ``P`` made exactly symmetric."""
        super().update(z, **kwargs)
        self.P = 0.5 * (self.P + self.P.T)


class EKFObserver(DisturbanceObserver):
    """EKF with state ``[x, y, phi, fx, fy, fw]`` (see the module docstring).

    params: robot geometry (``J_r``); q_f: random-walk spectral density of ``f``; pose_std:
    measurement noise standard deviations ``[m, m, rad]``; q_pose: per-step pose process
    variances (scalar or 3 entries) or ``None`` for the floor ``(1e-4)^2``.
    """

    name = "ekf"

    class Settings(DisturbanceObserver.Settings):
        """``[observer.ekf]``; the measurement noise is the scenario's ``sensors.pose_noise``,
        never below ``r_floor``."""

        q_f: Positive = Field(1e-4, description="random-walk density of f [(m/s)^2/s]")
        r_floor: Positive = Field(1e-4, description="smallest measurement std [m, m, rad]")
        q_pose: Vector(NonNegative, 3) | None = Field(
            None, description="per-step pose process variances [m^2, m^2, rad^2]; "
            "none: (1e-4)^2")

    @classmethod
    def from_settings(cls, params: RobotParams, settings: Settings,
                      pose_noise: Sequence[float]) -> EKFObserver:
        """The EKF with ``R`` from the declared pose noise, floored at ``r_floor``."""
        std = tuple(max(s, settings.r_floor) for s in pose_noise)
        return cls(params, q_f=settings.q_f, pose_std=std, q_pose=settings.q_pose)

    def __init__(self, params: RobotParams, q_f: float = 1e-4,
                 pose_std: Sequence[float] = (1e-4, 1e-4, 1e-4),
                 q_pose: Sequence[float] | None = None,
                 divergence_limit: float = 1e3) -> None:
        super().__init__(params, divergence_limit)
        s = self.Settings(q_f=q_f, q_pose=q_pose)
        std = np.array(_POSE_STD.validate_python(tuple(pose_std)))
        self.q_f = s.q_f
        self.pose_std = std
        self.q_pose = (np.full(3, POSE_NOISE_FLOOR**2) if s.q_pose is None
                       else np.array(s.q_pose))
        #: measurement noise covariance R = diag(pose_std^2)
        self.R_meas = np.diag(std**2)
        self.ekf = PoseDisturbanceEKF(self.transition)
        self._noise: tuple[float, np.ndarray] | None = None  # (dt, Q) of the last update
        self._reset(np.zeros(3))

    def _reset(self, z: np.ndarray) -> None:
        self.ekf.x = np.concatenate([z, np.zeros(3)])
        self.ekf.P = np.diag(np.concatenate([self.pose_std**2, np.full(3, F_PRIOR_STD**2)]))
        self.ekf.R = self.R_meas.copy()
        self.ekf.y = np.zeros(3)

    def transition(self, x: np.ndarray, w: np.ndarray, dt: float
                   ) -> tuple[np.ndarray, np.ndarray]:
        """The midpoint propagation ``x' = g(x, w)`` and its Jacobian ``F_j`` (6x6)."""
        v = self._body_velocity(w) + x[3:6]  # body velocity incl. disturbance
        phi_m = x[2] + 0.5 * dt * v[2]
        c, s = math.cos(phi_m), math.sin(phi_m)
        # dt R(phi_m) and dt dR/dphi, entry by entry the products dt * R of the matrix form
        rot_dt, drot_dt = np.array([dt * c, dt * -s, 0.0, dt * s, dt * c, 0.0, 0.0, 0.0, dt,
                                    dt * -s, dt * -c, 0.0, dt * c, dt * -s, 0.0, 0.0, 0.0, 0.0]
                                   ).reshape(2, 3, 3)
        x_new = x.copy()
        x_new[:3] = x[:3] + rot_dt @ v
        # F = I + [[dt R' v e_phi' + dt R + dt^2/2 R' v e_fw'], [0]]: its pose rows are
        # I's plus dv = dt R' v in the heading column, dt R in the f columns and dt/2 dv in
        # the fw column, sums in floats as the matrix form adds them entry by entry
        dv0, dv1, dv2 = (drot_dt @ v).tolist()
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = rot_dt.tolist()
        half = 0.5 * dt
        F = _EYE6.copy()
        F[:3] = [[1.0, 0.0, 0.0 + dv0, r00, r01, r02 + half * dv0],
                 [0.0, 1.0, 0.0 + dv1, r10, r11, r12 + half * dv1],
                 [0.0, 0.0, 1.0 + dv2, r20, r21, r22 + half * dv2]]
        return x_new, F

    def process_noise(self, dt: float) -> np.ndarray:
        """``Q = blockdiag(diag(q_pose), q_f dt I)`` (6x6)."""
        return np.diag(np.concatenate([self.q_pose, np.full(3, self.q_f * dt)]))

    def _update(self, z_prev: np.ndarray, z_new: np.ndarray, w: np.ndarray,
                dt: float) -> np.ndarray:
        ekf = self.ekf
        # one dt per run: Q built once (q_f and q_pose are the constructor's)
        if self._noise is None or self._noise[0] != dt:
            self._noise = (dt, self.process_noise(dt))
        ekf.Q = self._noise[1]
        ekf.predict(u=(w, dt))
        ekf.update(z_new, HJacobian=lambda _x: _H, Hx=lambda x: x[:3], R=self.R_meas,
                   residual=pose_residual)
        return ekf.x[3:6].copy()

    @property
    def covariance(self) -> np.ndarray:
        """Posterior covariance of ``f_hat`` (3x3)."""
        return np.array(self.ekf.P[3:6, 3:6])

    def _internal_state(self) -> np.ndarray:
        return np.concatenate((np.ravel(self.ekf.y), np.sqrt(np.abs(self.ekf.P.diagonal()))))
