"""The paper's sliding-mode observer with the exponential reaching law (eq. 27-31).

Sliding variable (eq. 27) ``s = z - z_hat`` (3,): measured pose minus estimated pose.
Observer (eq. 28):

    z_hat_dot = B_bar(phi) w + K1 (exp(K2 s) - 1) + K3 sgn(s)

with ``K1, K2, K3`` diagonal (eq. 28; scalars or 3-vectors here), element-wise ``exp`` and
``sgn``.  The error obeys (eq. 29) ``s_dot = D f - K1 (exp(K2 s) - 1) - K3 sgn(s)``; on the
sliding surface ``s = s_dot = 0`` (eq. 30) the injected term equals ``D f``, hence (eq. 31)

    f_hat = D(phi)^-1 [K1 (exp(K2 s) - 1) + K3 sgn(s)],        D = R(phi),

evaluated at the end of each interval with the measured heading.  In a steady state with a
constant world-frame disturbance ``d = D f`` the sliding variable settles at the boundary-layer
offset ``s* = ln(1 + (d - K3 sgn d) / K1) / K2`` (not zero) while the estimate is exact.

Discretisation pitfall (docs/design.md §4): linearised about ``s = 0`` the error decays at the
rate ``K1 K2`` (25 /s at the paper's gains).  Explicit Euler with step ``h`` multiplies the error
by ``1 - K1 K2 h`` per step: at ``h = T = 0.1 s`` that is ``-1.5``, a growing oscillation that ends
in a limit cycle of about +-0.2 m (bounded only by the asymmetry of ``exp``: the negative side
saturates at ``-K1``).  Hence the sub-steps (see ``base``): ``h = T / substeps`` must keep
``K1 K2 h`` well below 1 (10 sub-steps: 0.25).  A ``RuntimeWarning`` is issued the first time
an update runs with ``K1 K2 exp(K2 s) h >= 1`` (oscillatory; >= 2 unstable).  ``substeps=1`` is
the naive single-step update, kept to document the pitfall.

Guards: the exponent ``K2 s`` is clipped to ``<= exponent_limit`` (50) so ``exp`` cannot
overflow; ``|s|`` or ``|f_hat|`` above ``divergence_limit`` (1e3) or non-finite raise
:class:`~controller.observers.base.ObserverDiverged`.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
from pydantic import Field

from controller.settings import PositiveInt
from plant_fmu.reference import RobotParams

from .base import DisturbanceObserver, Gain, GainOrZero, substep_fractions

__all__ = ["SlidingModeObserver"]


class SlidingModeObserver(DisturbanceObserver):
    """SMO of eq. (27-31), integrated with ``substeps`` Euler sub-steps per update.

    params: robot geometry (``r``, ``a = L + l`` enter ``B_bar`` of eq. 26); k1, k2, k3: the
    diagonals of ``K1, K2, K3`` (eq. 28; paper: 5, 5, 0.001); substeps: sub-steps per update.
    """

    name = "smo"

    class Settings(DisturbanceObserver.Settings):
        """``[observer.smo]``: the gains of eq. (28) (paper: K1 = K2 = 5, K3 = 0.001)."""

        k1: Gain = Field((5.0,) * 3, description="K1, diagonal")
        k2: Gain = Field((5.0,) * 3, description="K2, diagonal [1/m, 1/m, 1/rad]")
        k3: GainOrZero = Field((0.001,) * 3, description="K3 of the switching term, diagonal")
        substeps: PositiveInt = Field(10, description="Euler sub-steps per update")

    def __init__(self, params: RobotParams, k1: float | np.ndarray = 5.0,
                 k2: float | np.ndarray = 5.0, k3: float | np.ndarray = 0.001,
                 substeps: int = 10, exponent_limit: float = 50.0,
                 divergence_limit: float = 1e3) -> None:
        super().__init__(params, divergence_limit)
        s = self.Settings(k1=k1, k2=k2, k3=k3, substeps=substeps)
        self.k1, self.k2, self.k3 = np.array(s.k1), np.array(s.k2), np.array(s.k3)
        self.substeps = s.substeps
        self._gains = list(zip(s.k1, s.k2, s.k3, strict=True))  # per component, floats
        self._rates = [(k1 * k2, k2) for k1, k2, _ in self._gains]  # K1 K2, K2 (step_gain)
        self.exponent_limit = float(exponent_limit)
        self._fractions = substep_fractions(self.substeps)
        self.z_hat = np.zeros(3)  # estimated pose (eq. 28), heading continuous
        self.s = np.zeros(3)  # sliding variable at the last sample (eq. 27)
        self._warned = False

    def injection(self, s: np.ndarray) -> np.ndarray:
        """The reaching-law term ``K1 (exp(K2 s) - 1) + K3 sgn(s)`` of eq. (28) (world frame),
        with ``K2 s`` clipped to ``<= exponent_limit``."""
        limit = self.exponent_limit
        return np.array([_reaching(*gains, e, limit)
                         for gains, e in zip(self._gains, np.asarray(s, dtype=float).tolist(),
                                             strict=True)])

    def step_gain(self, dt: float, s: np.ndarray | None = None) -> float:
        """Largest linearised error multiplier rate times sub-step, ``K1 K2 exp(K2 s) h``.

        Explicit Euler on the error is monotone below 1, oscillatory between 1 and 2 and
        unstable above 2.  ``s`` defaults to 0 (the small-error linearisation)."""
        s = [0.0] * 3 if s is None else np.asarray(s, dtype=float).tolist()
        limit = self.exponent_limit
        rate = max([k12 * math.exp(min(k2 * si, limit))
                    for (k12, k2), si in zip(self._rates, s, strict=True)])
        return rate * dt / self.substeps

    def _reset(self, z: np.ndarray) -> None:
        self.z_hat = z.copy()
        self.s = np.zeros(3)

    def _update(self, z_prev: np.ndarray, z_new: np.ndarray, w: np.ndarray,
                dt: float) -> np.ndarray:
        if not self._warned and self.step_gain(dt, self.s) >= 1.0:
            self._warned = True
            warnings.warn(
                f"SMO sub-step h = {dt / self.substeps:g} s gives K1 K2 h = "
                f"{self.step_gain(dt, self.s):.2f} >= 1: the discrete observer oscillates "
                "(>= 2: unstable); use more substeps", RuntimeWarning, stacklevel=3)
        h = dt / self.substeps
        ux, uy, uw = self._body_velocity(w).tolist()  # J_r w, body frame
        x0, y0, phi0 = z_prev.tolist()
        x1, y1, phi1 = z_new.tolist()
        dx, dy, dphi = x1 - x0, y1 - y0, phi1 - phi0
        zx, zy, zphi = self.z_hat.tolist()
        (k1x, k2x, k3x), (k1y, k2y, k3y), (k1p, k2p, k3p) = self._gains
        limit = self.exponent_limit
        cos, sin, reaching = math.cos, math.sin, _reaching
        # per sub-step j: the measured pose on the straight line at j / n (eq. 27), the
        # feed-forward R(phi) J_r w (eq. 26) at the heading of the sub-step's midpoint,
        # then eq. (28) per component; in floats (numpy per 3-vector costs more than the
        # arithmetic)
        for a, a_mid in self._fractions:
            mid = phi0 + a_mid * dphi
            c, s = cos(mid), sin(mid)
            zx += h * (c * ux - s * uy + reaching(k1x, k2x, k3x, x0 + a * dx - zx, limit))
            zy += h * (s * ux + c * uy + reaching(k1y, k2y, k3y, y0 + a * dy - zy, limit))
            zphi += h * (uw + reaching(k1p, k2p, k3p, phi0 + a * dphi - zphi, limit))
        sx, sy, sphi = x1 - zx, y1 - zy, phi1 - zphi  # eq. (27) at t
        self.z_hat = np.array([zx, zy, zphi])
        self.s = np.array([sx, sy, sphi])
        # eq. (31): D^-1 = R(phi)^T with the measured heading at t; the injection of eq. (28)
        ix = reaching(k1x, k2x, k3x, sx, limit)
        iy = reaching(k1y, k2y, k3y, sy, limit)
        ip = reaching(k1p, k2p, k3p, sphi, limit)
        c, s = cos(phi1), sin(phi1)
        return np.array([c * ix + s * iy, c * iy - s * ix, ip])

    def _internal_state(self) -> np.ndarray:
        return self.s


def _reaching(k1: float, k2: float, k3: float, e: float, limit: float) -> float:
    """One component of the reaching law of eq. (28), ``k1 (exp(k2 e) - 1) + k3 sgn(e)``,
    with ``k2 e`` clipped to ``<= limit`` (floats: called per sub-step)."""
    return k1 * math.expm1(min(k2 * e, limit)) + k3 * ((e > 0.0) - (e < 0.0))
