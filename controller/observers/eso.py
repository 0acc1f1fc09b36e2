"""Linear extended state observer (the ESO of the paper's ESO-ETMPC, its ref. 28).

Extended state ``[z_hat, d_hat]`` (6,): estimated pose and estimated world-frame disturbance
``d = D(phi) f = R(phi) f`` of eq. (25).  With the measured pose ``z``:

    z_hat_dot = B_bar(phi) w + d_hat + 2 w0 (z - z_hat)
    d_hat_dot = w0^2 (z - z_hat)

(bandwidth parametrisation: the error ``[z - z_hat, d - d_hat]`` has the characteristic
polynomial ``(lambda + w0)^2`` per axis, both poles at ``-w0``), and ``f_hat = R(phi)^T d_hat``
with the measured heading at the end of the interval.

The disturbance is modelled constant in the world frame; a body-frame disturbance seen by a
turning robot rotates in that frame, and the ESO follows a ramp ``d_dot`` with the lag
``2 d_dot / w0`` (the EKF, which models ``f`` in the body frame, does not have this lag).
Integrated with ``substeps`` explicit Euler sub-steps (see ``base``); the sub-step error
multiplier is ``1 - w0 h`` (double), stable for ``w0 h < 2`` and monotone for ``w0 h < 1``.
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import Field

from controller.settings import Positive, PositiveInt
from plant_fmu.reference import RobotParams

from .base import DisturbanceObserver, substep_fractions

__all__ = ["ExtendedStateObserver"]


class ExtendedStateObserver(DisturbanceObserver):
    """Linear ESO with bandwidth ``w0`` [1/s] (both error poles at ``-w0``).

    params: robot geometry (``B_bar`` of eq. 26); bandwidth: ``w0``; substeps: sub-steps per
    update.
    """

    name = "eso"

    class Settings(DisturbanceObserver.Settings):
        """``[observer.eso]``."""

        bandwidth: Positive = Field(5.0, description="w0, both error poles at -w0 [1/s]")
        substeps: PositiveInt = Field(10, description="Euler sub-steps per update")

    def __init__(self, params: RobotParams, bandwidth: float = 5.0, substeps: int = 10,
                 divergence_limit: float = 1e3) -> None:
        super().__init__(params, divergence_limit)
        s = self.Settings(bandwidth=bandwidth, substeps=substeps)
        self.bandwidth = s.bandwidth
        self.substeps = s.substeps
        self._fractions = substep_fractions(self.substeps)
        self._reset(np.zeros(3))

    def _reset(self, z: np.ndarray) -> None:
        self.z_hat = z.copy()  # estimated pose
        #: ``[z - z_hat, d_hat]`` at the last sample, checked for divergence; ``error`` and
        #: ``d_hat`` (the estimated world-frame disturbance D f) are its halves
        self._internal = np.zeros(6)
        self.error, self.d_hat = self._internal[:3], self._internal[3:]

    def _update(self, z_prev: np.ndarray, z_new: np.ndarray, w: np.ndarray,
                dt: float) -> np.ndarray:
        h = dt / self.substeps
        w0 = self.bandwidth
        gain_z, gain_d = 2.0 * w0, w0 * w0
        ux, uy, uw = self._body_velocity(w).tolist()  # J_r w, body frame
        x0, y0, phi0 = z_prev.tolist()
        x1, y1, phi1 = z_new.tolist()
        dx, dy, dphi = x1 - x0, y1 - y0, phi1 - phi0
        zx, zy, zphi = self.z_hat.tolist()
        ddx, ddy, ddphi = self.d_hat.tolist()
        cos, sin = math.cos, math.sin
        # per sub-step j: the error to the measured pose on the straight line at j / n, the
        # feed-forward R(phi) J_r w at the sub-step's midpoint heading, then both equations
        # of the module docstring per axis, in floats (as the SMO's, see there)
        for a, a_mid in self._fractions:
            mid = phi0 + a_mid * dphi
            c, s = cos(mid), sin(mid)
            ex, ey, ephi = x0 + a * dx - zx, y0 + a * dy - zy, phi0 + a * dphi - zphi
            zx += h * (c * ux - s * uy + ddx + gain_z * ex)
            zy += h * (s * ux + c * uy + ddy + gain_z * ey)
            zphi += h * (uw + ddphi + gain_z * ephi)
            ddx += h * (gain_d * ex)
            ddy += h * (gain_d * ey)
            ddphi += h * (gain_d * ephi)
        self.z_hat = np.array([zx, zy, zphi])
        self._internal = np.array([x1 - zx, y1 - zy, phi1 - zphi, ddx, ddy, ddphi])
        self.error, self.d_hat = self._internal[:3], self._internal[3:]
        c, s = cos(phi1), sin(phi1)  # f_hat = R(phi)^T d_hat
        return np.array([c * ddx + s * ddy, c * ddy - s * ddx, ddphi])

    def _internal_state(self) -> np.ndarray:
        return self._internal
