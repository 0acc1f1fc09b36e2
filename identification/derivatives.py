"""Smoothed derivatives of the logged encoder angles and pose (docs/design.md §6).

Savitzky-Golay filters (``scipy.signal.savgol_filter``) fit a cubic to a sliding window and
differentiate the fit, so derivatives are estimated without the noise gain of finite
differences. The window is chosen from the sample rate: about ``SG_SPAN = 0.15 s`` of
samples, odd, at least ``SG_POLYORDER + 2`` (15 samples at 100 Hz, 5 at 10 Hz). That is long
enough to average 4096-count encoder quantization down to ~0.01 rad/s in the speed and
~0.2 rad/s^2 in the acceleration, and short compared with the ~1 s time constants of the
robot, so the cubic follows the motion. The first and last half window are estimated from an
interpolating polynomial (``mode="interp"``) and are less accurate; the regression drops them.

Velocities come from the encoders, not from the pose: ``u = J_r w`` (eq. 2) is the body-frame
wheel-driven velocity and ``v = R(phi) u`` the world-frame one. The pose includes the
disturbance drift of eq. (23-24); the wheel angles measure the wheel-driven motion directly.
The heading measured against the encoders' gives the yaw-rate disturbance (:func:`yaw_drift`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import savgol_coeffs, savgol_filter

from plant_fmu.reference import RobotParams, body_jacobian

SG_SPAN = 0.15
"""Target window length of the Savitzky-Golay filters [s]."""
SG_POLYORDER = 3
"""Polynomial order of the Savitzky-Golay filters."""


def sg_window(dt: float, span: float = SG_SPAN, polyorder: int = SG_POLYORDER) -> int:
    """Odd window length (samples) of about ``span`` seconds, at least ``polyorder + 2``.

    Parameters
    ----------
    dt : float
        Sampling step [s].
    span : float
        Target window length [s].
    polyorder : int
        Polynomial order of the filter.

    Returns
    -------
    int
        ``round(span / dt)``, raised to ``polyorder + 2`` and then to the next odd number.
    """
    n = int(round(span / dt))
    n = max(n, polyorder + 2)
    return n if n % 2 == 1 else n + 1


def sg(y: np.ndarray, dt: float, window: int, deriv: int = 0,
       polyorder: int = SG_POLYORDER) -> np.ndarray:
    """Savitzky-Golay smoothing (deriv=0) or derivative of order ``deriv`` along axis 0.

    Parameters
    ----------
    y : ndarray, shape (N, ...)
        Samples on a uniform grid.
    dt : float
        Sampling step [s].
    window : int
        Window length (samples, odd).
    deriv : int
        Order of the derivative (0: smoothing).
    polyorder : int
        Polynomial order of the filter.

    Returns
    -------
    ndarray, shape of ``y``
        The smoothed signal or its derivative (units of ``y`` per s^deriv); the first and
        last half window come from the end polynomials (``mode="interp"``).
    """
    return savgol_filter(np.asarray(y, dtype=float), window, polyorder, deriv=deriv, delta=dt,
                         axis=0, mode="interp")


def acceleration_kernel(window: int, dt: float, polyorder: int = SG_POLYORDER) -> np.ndarray:
    """Knot values ``g(j dt)``, j = -M..M, of the kernel equivalent to the SG 2nd derivative.

    With ``c_j`` the SG second-derivative weights (they annihilate constants and ramps),
    Taylor's formula with integral remainder gives, exactly for any piecewise smooth signal,

        sum_j c_j theta(t + j dt) = integral g(s) thetadd(t + s) ds,
        g(s) = sum_{j dt >= s > 0} c_j (j dt - s)   (s > 0, mirrored for s < 0):

    a piecewise linear, positive bump of unit area over the window. The SG "acceleration" is
    the true acceleration smoothed by g; filtering every other term of an equation of motion
    with the same g keeps the equation exact (used by identification.regression).

    Parameters
    ----------
    window : int
        SG window length ``2M + 1`` (samples).
    dt : float
        Sampling step [s].
    polyorder : int
        Polynomial order of the filter.

    Returns
    -------
    ndarray, shape (window,)
        ``g(j dt)`` for ``j = -M..M`` [1/s].
    """
    c = savgol_coeffs(window, polyorder, deriv=2, delta=dt, use="dot")
    half = window // 2
    j = np.arange(-half, half + 1)
    g = np.zeros(window)
    for i, m in enumerate(j):
        if m >= 0:
            sel = j > m
            g[i] = dt * np.sum(c[sel] * (j[sel] - m))
        else:
            sel = j < m
            g[i] = dt * np.sum(c[sel] * (m - j[sel]))
    return g


def noise_std(y: np.ndarray, window: int, polyorder: int = SG_POLYORDER) -> np.ndarray:
    """Per-column standard deviation of white measurement noise on ``y`` (N, k).

    The residual of a least-squares smoother ``y - H y`` has variance ``sigma^2 (1 - h0)``
    at the window centre (``h0`` the centre weight of H), so ``sigma^2`` is the mean squared
    residual over the interior samples divided by ``1 - h0``. On noise-free data the result
    is the (small) error of the local cubic, which is what weighting needs there too.

    Parameters
    ----------
    y : ndarray, shape (N, k)
        Samples on a uniform grid, one signal per column.
    window : int
        SG window length (samples); the half window at each end is left out.
    polyorder : int
        Polynomial order of the smoother.

    Returns
    -------
    ndarray, shape (k,)
        Noise standard deviation per column (units of ``y``).
    """
    y = np.asarray(y, dtype=float)
    y2 = y.reshape(len(y), -1)
    h0 = float(savgol_coeffs(window, polyorder)[window // 2])
    half = window // 2
    res = (y2 - savgol_filter(y2, window, polyorder, axis=0, mode="interp"))[half:-half]
    return np.sqrt(np.mean(res**2, axis=0) / (1.0 - h0))


@dataclass(frozen=True)
class WheelKinematics:
    """Wheel speeds and accelerations from the encoders, and the body-frame velocity.

    Attributes
    ----------
    w, wdot : ndarray, shape (N, 4)
        Wheel speeds [rad/s] and accelerations [rad/s^2].
    u, udot : ndarray, shape (N, 3)
        Body-frame wheel-driven velocity ``[ux, uy, vphi]`` = ``J_r w`` (eq. 2) and its time
        derivative ``J_r wdot``.
    window : int
        SG window (samples).
    edge : int
        Samples at each end whose estimates come from the end polynomial (``window // 2``).
    """

    w: np.ndarray
    wdot: np.ndarray
    u: np.ndarray
    udot: np.ndarray
    window: int
    edge: int


def wheel_kinematics(theta: np.ndarray, dt: float, geometry: RobotParams,
                     window: int | None = None) -> WheelKinematics:
    """SG first and second derivatives of the encoder angles ``theta`` (N, 4).

    Parameters
    ----------
    theta : ndarray, shape (N, 4)
        Cumulative encoder angles [rad].
    dt : float
        Sampling step [s].
    geometry : RobotParams
        Supplies ``r`` and ``a`` for ``J_r``.
    window : int, optional
        SG window (samples); default :func:`sg_window` of ``dt``.

    Returns
    -------
    WheelKinematics
        Wheel speeds and accelerations and the body-frame velocity and its derivative.

    Raises
    ------
    ValueError
        If there are no more samples than the window.
    """
    window = window or sg_window(dt)
    if len(theta) <= window:
        raise ValueError(f"{len(theta)} samples are fewer than the derivative window {window}")
    w = sg(theta, dt, window, 1)
    wdot = sg(theta, dt, window, 2)
    jr = body_jacobian(geometry.r, geometry.a)
    return WheelKinematics(w=w, wdot=wdot, u=w @ jr.T, udot=wdot @ jr.T, window=window,
                           edge=window // 2)


def pose_rates(pose: np.ndarray, dt: float, window: int | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """SG-smoothed pose (N, 3) and its time derivative ``[xdot, ydot, phidot]`` (N, 3).

    ``phidot`` equals ``vphi`` from the encoders plus the yaw disturbance ``fw``; comparing
    the two tells whether a log was taken with a disturbance acting.

    Parameters
    ----------
    pose : ndarray, shape (N, 3)
        Measured ``x, y`` [m] and unwrapped ``phi`` [rad].
    dt : float
        Sampling step [s].
    window : int, optional
        SG window (samples); default :func:`sg_window` of ``dt``.

    Returns
    -------
    smoothed : ndarray, shape (N, 3)
        SG-smoothed pose [m, m, rad].
    rates : ndarray, shape (N, 3)
        ``[xdot, ydot, phidot]`` [m/s, m/s, rad/s].
    """
    window = window or sg_window(dt)
    return sg(pose, dt, window, 0), sg(pose, dt, window, 1)


DRIFT_SPAN = 2.0
"""Window [s] of the yaw-disturbance estimate (disturbances are slow, the pose is noisy)."""
DRIFT_POLYORDER = 4
"""Polynomial order of the yaw-disturbance estimate (follows e.g. 0.2 sin(0.3 t) to 1e-5)."""


@dataclass(frozen=True)
class YawDrift:
    """Yaw-rate disturbance ``fw`` estimated from pose and encoders (eq. 23-24).

    Attributes
    ----------
    fw : ndarray, shape (N,)
        Estimate [rad/s].
    noise : float
        Its standard deviation from the pose noise [rad/s].
    significant : bool
        Whether it stands out of that noise (RMS above 5 sd and 1e-4 rad/s).
    """

    fw: np.ndarray
    noise: float
    significant: bool


def yaw_drift(theta: np.ndarray, phi: np.ndarray, dt: float, geometry: RobotParams,
              span: float = DRIFT_SPAN) -> YawDrift:
    """``fw = phidot - vphi``: the measured heading against the encoders' yaw.

    The encoders give the wheel-driven heading exactly, ``phi_w = (r / 4a) (-theta1 +
    theta2 - theta3 + theta4)`` (eq. 2), so ``phi - phi_w`` is the integral of the yaw
    disturbance plus pose noise; its SG derivative over ``span`` is the estimate. A yaw
    disturbance matters for the wheels too: it turns the body under the wheel-driven world
    velocity ``v``, which changes ``w = F(phi) v / r``.

    Parameters
    ----------
    theta : ndarray, shape (N, 4)
        Cumulative encoder angles [rad].
    phi : ndarray, shape (N,)
        Measured, unwrapped heading [rad].
    dt : float
        Sampling step [s].
    geometry : RobotParams
        Supplies ``r`` and ``a``.
    span : float
        Window of the estimate [s] (at most the whole log), polynomial order
        ``DRIFT_POLYORDER``.

    Returns
    -------
    YawDrift
        The estimate, its noise level and whether it is significant.
    """
    jr = body_jacobian(geometry.r, geometry.a)
    drift = np.asarray(phi, dtype=float) - np.asarray(theta, dtype=float) @ jr[2]
    window = sg_window(dt, span, DRIFT_POLYORDER)
    window = min(window, len(drift) - (1 - len(drift) % 2))
    fw = savgol_filter(drift, window, DRIFT_POLYORDER, deriv=1, delta=dt, mode="interp")
    sigma = float(noise_std(drift[:, None], sg_window(dt))[0])
    c1 = savgol_coeffs(window, DRIFT_POLYORDER, deriv=1, delta=dt)
    noise = sigma * float(np.linalg.norm(c1))
    rms = float(np.sqrt(np.mean(fw**2)))
    return YawDrift(fw=fw, noise=noise, significant=rms > max(5.0 * noise, 1e-4))


def world_velocity(u: np.ndarray, phi: np.ndarray) -> np.ndarray:
    """World-frame velocity ``v = R(phi) u`` (N, 3) from body velocities u (N, 3).

    Parameters
    ----------
    u : ndarray, shape (N, 3)
        Body-frame velocities ``[ux, uy, vphi]`` [m/s, m/s, rad/s].
    phi : ndarray, shape (N,)
        Heading [rad].

    Returns
    -------
    ndarray, shape (N, 3)
        ``[vx, vy, vphi]`` [m/s, m/s, rad/s].
    """
    c, s = np.cos(phi), np.sin(phi)
    return np.column_stack([c * u[:, 0] - s * u[:, 1], s * u[:, 0] + c * u[:, 1], u[:, 2]])
