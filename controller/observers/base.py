"""The disturbance-observer interface and what the observers share.

Model (eq. 23-26): the pose ``z = p = [x, y, phi]`` obeys

    z_dot = B_bar(phi) w + D(phi) f                                           (25)
    B_bar(phi) = R(phi) J_r  (3x4, eq. 26),    D(phi) = R(phi)  (3x3)

with ``w`` the four wheel speeds [rad/s], ``J_r`` the body Jacobian of eq. (2) and ``f`` the
body-frame velocity disturbance ``[fx, fy, fw]`` [m/s, m/s, rad/s] (eq. 23-24).  An observer
is fed, once per communication step, the measured pose at the new sample ``t`` and the average
wheel speeds over ``[t - dt, t]`` (encoder angle increment / dt) and returns ``f_hat(t)``.

Sampled-data convention of the continuous-time observers (SMO, ESO): inside one update the
observer integrates its ODE over ``[t - dt, t]`` in ``substeps`` equal sub-steps of
``h = dt / substeps``.  Between samples the measured pose is taken as the straight line from the
previous to the current measurement (the heading too), and the wheel speeds are held at their
interval average.  The correction term (the part with the observer gain) is explicit Euler at
the start of each sub-step; the known feed-forward ``B_bar(phi) w`` uses the interpolated
heading at the sub-step's midpoint.

Headings are unwrapped internally: a measured ``phi`` that jumps by about ``2 pi`` (a sensor
that wraps to ``(-pi, pi]``) continues the previous heading, so nothing in an observer sees the
branch cut (this assumes ``|phi_dot| dt < pi``).

Divergence: when an internal state or the estimate becomes non-finite or larger than
``divergence_limit`` the observer raises :class:`ObserverDiverged`, sets ``healthy = False``
and ``estimate`` to zero (no compensation is the safe fallback); it stays in that state, every
further ``update`` raising again, until :meth:`DisturbanceObserver.reset`.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from typing import Annotated, ClassVar

import numpy as np

from controller.settings import NonNegative, Positive, Settings, Vector, broadcast
from plant_fmu.reference import RobotParams, body_jacobian

__all__ = [
    "DisturbanceObserver",
    "Gain",
    "GainOrZero",
    "ObserverDiverged",
    "substep_fractions",
    "wrap_angle",
]


_TWO_PI = 2.0 * math.pi


def wrap_angle(angle: np.ndarray | float) -> np.ndarray | float:
    """Angle(s) mapped to ``[-pi, pi)``.

    A float (``numpy.float64`` too) is wrapped by float arithmetic, an array by numpy's: the
    same IEEE operations (Python's ``%`` and numpy's ``remainder`` both take C's ``fmod``
    and shift a result of the divisor's opposite sign by the divisor), so the same numbers,
    without numpy's per-call cost on one angle (called per update).
    """
    if isinstance(angle, float):
        return (angle + math.pi) % _TWO_PI - math.pi
    return (np.asarray(angle) + np.pi) % _TWO_PI - np.pi


def substep_fractions(substeps: int) -> list[tuple[float, float]]:
    """``(j / n, j / n + 1 / (2 n))`` for the sub-steps ``j = 0..n-1`` of one update: the
    fractions of the interval at a sub-step's start (where the measured pose is taken on the
    straight line) and at its midpoint (the feed-forward's heading), see the module
    docstring; computed once per observer, not per update."""
    return [(j / substeps, j / substeps + 0.5 / substeps) for j in range(substeps)]


class ObserverDiverged(RuntimeError):
    """An observer's state or estimate became non-finite or absurdly large.

    ``observer``: its name; ``value``: the offending vector; ``time_index``: number of
    updates since the last reset when it happened.
    """

    def __init__(self, observer: str, message: str, value: np.ndarray, time_index: int) -> None:
        super().__init__(f"{observer} observer diverged after {time_index} updates: {message}")
        self.observer = observer
        self.value = np.array(value, dtype=float)
        self.time_index = time_index


Gain = Annotated[Vector(Positive, 3), broadcast(3)]
"""A diagonal observer gain: a number > 0 (all three entries) or 3 numbers > 0."""
GainOrZero = Annotated[Vector(NonNegative, 3), broadcast(3)]
"""A diagonal gain that may be zero (a switched-off term)."""


class DisturbanceObserver(ABC):
    """Estimates the body-frame disturbance ``f`` of eq. (23-24) from pose and wheel speeds.

    Use: ``reset(first_pose)`` once, then ``update(pose, wheel_speed_avg, dt)`` each step.
    ``estimate`` holds the last ``f_hat`` (zero after reset); ``healthy`` is False after a
    divergence (see the module docstring).
    """

    name: ClassVar[str] = "abstract"

    class Settings(Settings):
        """The observer's settings, the scenario's ``[observer.NAME]`` subsection."""

    @classmethod
    def from_settings(cls, params: RobotParams, settings: Settings,
                      pose_noise: Sequence[float]) -> DisturbanceObserver:
        """The observer for its ``[observer.NAME]`` settings. ``pose_noise``: the pose
        noise standard deviations the scenario declares ``[m, m, rad]`` (for observers with
        a noise model)."""
        return cls(params, **settings.model_dump())

    def __init__(self, params: RobotParams, divergence_limit: float = 1e3) -> None:
        if not (np.isfinite(divergence_limit) and divergence_limit > 0.0):
            raise ValueError(f"divergence_limit must be finite and > 0, got {divergence_limit!r}")
        self.params = params
        #: J_r of eq. (2), 3x4: body velocity from wheel speeds.
        self.J_r = body_jacobian(params.r, params.a)
        self.divergence_limit = float(divergence_limit)
        self.estimate = np.zeros(3)
        self.healthy = True
        self.updates = 0
        self._z: np.ndarray | None = None  # last measured pose, heading unwrapped

    # -- public interface --------------------------------------------------------------------
    def reset(self, pose: np.ndarray) -> None:
        """Start from the first measured pose ``[x, y, phi]``; the estimate ``f_hat`` is 0."""
        z = self._check_vector("pose", pose, 3)
        self._z = z.copy()
        self.estimate = np.zeros(3)
        self.healthy = True
        self.updates = 0
        self._reset(z)

    def update(self, pose: np.ndarray, wheel_speed: np.ndarray, dt: float) -> np.ndarray:
        """Advance to the new sample ``t`` and return the estimate there.

        Parameters
        ----------
        pose : numpy.ndarray
            Measured ``[x, y, phi]`` at ``t``.
        wheel_speed : numpy.ndarray
            (4,) average wheel speeds over ``[t - dt, t]`` [rad/s].
        dt : float
            The interval [s], > 0.

        Returns
        -------
        numpy.ndarray
            ``f_hat(t)`` (3,), body frame [m/s, m/s, rad/s].

        Raises
        ------
        ObserverDiverged
            A state or the estimate became non-finite or too large (also on every later call
            until :meth:`reset`).
        """
        if self._z is None:
            raise RuntimeError(f"{self.name} observer: call reset(pose) before update()")
        if not self.healthy:
            raise ObserverDiverged(self.name, "observer is diverged; reset() it first",
                                   self.estimate, self.updates)
        z_new = self._check_vector("pose", pose, 3)
        w = self._check_vector("wheel_speed", wheel_speed, 4)
        dt = float(dt)
        if not (math.isfinite(dt) and dt > 0.0):
            raise ValueError(f"dt must be finite and > 0, got {dt!r}")
        z_prev = self._z
        z_new[2] = z_prev[2] + wrap_angle(z_new[2] - z_prev[2])  # unwrap the heading
        self.updates += 1
        f_hat = np.asarray(self._update(z_prev, z_new, w, dt), dtype=float)
        self._z = z_new
        self._check_health(f_hat)
        self.estimate = f_hat
        return f_hat.copy()

    # -- for subclasses ----------------------------------------------------------------------
    @abstractmethod
    def _reset(self, z: np.ndarray) -> None:
        """Initialise the internal state from the first pose ``z`` (heading as measured)."""

    @abstractmethod
    def _update(self, z_prev: np.ndarray, z_new: np.ndarray, w: np.ndarray,
                dt: float) -> np.ndarray:
        """Integrate over one interval from measurement ``z_prev`` to ``z_new`` (headings
        continuous) with held wheel speeds ``w``; return ``f_hat`` at the end."""

    def _internal_state(self) -> np.ndarray:
        """Internal quantities checked for divergence besides the estimate."""
        return np.zeros(0)

    def _body_velocity(self, w: np.ndarray) -> np.ndarray:
        """``J_r w`` (eq. 2): the wheel-driven body velocity [m/s, m/s, rad/s]."""
        return self.J_r @ w

    def _check_health(self, f_hat: np.ndarray) -> None:
        internal = self._internal_state()
        if f_hat.dot(f_hat) + internal.dot(internal) <= self.divergence_limit**2:
            return  # every entry finite and within the limit (NaN fails the comparison)
        values = np.concatenate([np.ravel(f_hat), np.ravel(internal)])
        if not np.all(np.isfinite(values)):
            self._fail("non-finite state or estimate", values)
        if np.max(np.abs(values), initial=0.0) > self.divergence_limit:
            self._fail(f"|state or estimate| > {self.divergence_limit:g}", values)

    def _fail(self, message: str, values: np.ndarray) -> None:
        self.healthy = False
        self.estimate = np.zeros(3)
        raise ObserverDiverged(self.name, message, values, self.updates)

    def _check_vector(self, name: str, value: np.ndarray, size: int) -> np.ndarray:
        """``value`` as a new float vector of ``size`` entries, all finite, else ValueError.
        (Called twice per update: the common case, a flat finite vector, costs two numpy
        calls; a sum that overflows only takes the exact test.)"""
        v = np.array(value, dtype=float)
        if v.shape != (size,):
            v = v.reshape(-1)
            if v.size != size:
                raise ValueError(f"{self.name} observer: {name} must have {size} entries, "
                                 f"got shape {np.shape(value)}")
        if not math.isfinite(sum(v.tolist())) and not np.isfinite(v).all():
            raise ValueError(f"{self.name} observer: non-finite {name} {v}")
        return v
