"""Output-error refinement of the linear estimate (docs/design.md §6).

The plant (docs/design.md §2, the equations of ``plant_fmu/reference.py``) is simulated
with the logged torques (the input hold's polynomial on each step: held, linear or cubic,
:mod:`identification.holds`, docs/design.md §6.1) and
``theta = [m, Jz, Jw, D_theta, fc1..fc4, fs]`` (and the Stribeck speed ``w_s`` with the
Stribeck model, :data:`OE_NAMES`) is fitted with ``scipy.optimize.least_squares`` (bounds
``theta >= 0``, ``w_s`` within W_S_BOUNDS, started from the linear estimate) to the
measured encoder angles and pose.

What is simulated. The dynamics of the wheel-driven velocity do not depend on the heading,
so they are integrated in the body frame, ``u = R(phi)^T v`` (the same equations as
``reference.velocity_derivative`` multiplied by ``R^T``; a test checks they agree)::

    (m + k) udot_x = g_x + m vphi u_y,   (m + k) udot_y = g_y - m vphi u_x,
    (Jz + k a^2) vphidot = g_phi,         g = (1/r) F0^T (tau - D w - Fc(w)),  k = 4 Jw / r^2

with ``w = F0 u / r``, together with ``s = int u`` (so ``theta - theta_0 = F0 s / r`` and
``phi - phi_0 = s_phi``) and the displacement ``q = int R(s_phi) [u_x, u_y]`` in the frame
of the segment start. Classic RK4 with substeps ``h <= H_MAX = 0.5 ms`` (half the FMU's
default: near wheel reversals the smooth-sign friction is stiff, see H_MAX), vectorized with
numpy over segments and over the parameter perturbations of a finite-difference Jacobian.

Segments. Over a long horizon the pose drifts and the fit becomes ill-conditioned and
non-convex, so the fitted part of the log is cut into segments of about ``SEGMENT_S = 2 s``
(shorter segments lose information: the intervals widen quickly below 2 s), each
re-initialized; of more than MAX_SEGMENTS pieces (a long log) that many, spread evenly, are
fitted. A segment starts, within the first eighth of its piece of the log, where the
slowest wheel is fastest (a start on the stiff Coulomb region w ~ 0 has an initial velocity
the outputs hardly see). Nuisance parameters per segment are eliminated by projection
(variable projection): the initial body velocity ``u0`` (3 per segment; the SG estimate is
only the starting value) by a Gauss-Newton step per evaluation (Kaufman's projected
Jacobian, see ``_Problem``), the angle and position offsets by subtracting segment means;
the start heading, which rotates the displacement, is the mean of ``phi_measured - s_phi``.
``least_squares`` then sees only theta (a rows x p Jacobian). All segments and all
finite-difference perturbations are simulated in one batch, which is what makes it fast.

Residuals and weights. The encoder angles (not SG-differentiated speeds) are fitted: they are
the raw measurement, integrals of the wheel speeds, with errors close to white, so the
covariance from the Jacobian is meaningful. Each channel (theta1..4, x, y, phi) is divided
by its noise level, first estimated from the Savitzky-Golay residual, then by the channel's
own residual RMS after each fit (never below SIGMA_FLOOR), and the fit is repeated until
the weights and the estimate settle (so a pose that drifts because of an unmodelled
disturbance loses weight by itself).

Covariance: ``s^2 (J^T J)^-1`` at the solution (Jacobian of the projected problem, i.e.
marginalized over the segments' u0), with ``s^2`` the residual variance per degree of
freedom; 95 % intervals ``+-1.96 sd``. When the encoder angles lie on a grid (quantized
encoders, step detected from the data), the error is not white noise but a fixed function
of the angle and the unknown encoder zero; the covariance is then that of the linearized
estimate ``(J^T J)^-1 J^T e`` over simulated errors e: the fitted angles quantized with a
random encoder zero per draw (QUANT_DRAWS draws), plus white noise for the pose
(docs/design.md §6.6). That is the nominal interval (``ci95_nominal``); the reported one
(``ci95``) is per parameter the wider of it and the cluster-robust interval over the
segments (:func:`cluster_covariance`, Student's t with S - 1 degrees of freedom), which
holds when the residuals are correlated within a segment (a mild model error, timing
jitter, the integration error left on a noise-free log).

Whether a parameter held in a fit is wanted by the data (the Stribeck torque at the Coulomb
model's fit, docs/design.md §6.9) is judged by :func:`step_test`, one Gauss-Newton step
with it freed, instead of a second fit.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.stats import t as student_t

from identification.data import IdentData
from identification.derivatives import noise_std, sg, sg_window
from identification.holds import evaluate, step_polynomials
from identification.regression import PARAM_NAMES, Z95
from plant_fmu.reference import BodyDynamics, Friction, RobotParams, body_jacobian, wheel_matrix

SEGMENT_S = 2.0
"""Target segment length [s]."""
MAX_SEGMENTS = 32
"""Most segments fitted: a longer log is cut into pieces as usual and this many, spread
evenly over it, are used (``segments`` of ``segments_available`` in the JSON report), so the
fit's cost and memory do not grow with the log's length (docs/design.md §6.10)."""
OE_NAMES = (*PARAM_NAMES, "w_s")
"""The parameters of the output-error stage: the identified ones and the Stribeck speed,
which enters nonlinearly and is fitted (with ``W_S_BOUNDS``) only when the Stribeck model
is (docs/design.md §6.9); otherwise held at the geometry's value."""
W_S_BOUNDS = (0.025, 10.0)
"""Bounds of a fitted Stribeck speed [rad/s]: half the smallest and twice the largest speed
of the linear stage's profile (identification.friction_models.W_S_GRID); below a few
``w_eps`` the Stribeck bump would be the smooth sign's own ramp."""
TYPICAL_SCALE = {"m": 1.0, "Jz": 0.1, "Jw": 1e-3, "D_theta": 1e-3, "w_s": 0.1}
"""Smallest scale of each parameter for steps and finite differences (1e-2 for the others,
the friction torques [N m])."""
H_MAX = 5e-4
"""Largest RK4 substep [s]. Near a wheel reversal the smooth sign tanh(w/w_eps) makes the
friction stiff and the motion can stay on the sliding surface ``w_i ~ 0`` for a while; there
RK4 at the FMU's default 1 ms is off the exact solution by a visible fraction of an encoder
count, at 0.5 ms by much less than the noise of a 4096-count encoder
(``bench/bench_identify.py`` and the tests check the resulting accuracy)."""
RK4_STABLE = 2.5
"""Largest ``h * lambda`` used (RK4 is stable on the real axis up to 2.78)."""
EXP_FLOOR = -700.0
"""Floor of the Stribeck term's exponent in the simulation: ``exp(-700)`` ~ 1e-304 is zero
beside any torque, and underflowing arguments make numpy's ``exp`` some ten times slower."""
CHANNELS = ("theta1", "theta2", "theta3", "theta4", "x", "y", "phi")
QUANT_DRAWS = 400
"""Simulated error draws for the covariance under encoder quantization."""
MAX_OUTER = 5
"""Most least-squares runs (each after moving the segments' u0 and the channel weights)."""
SIGMA_FLOOR = 1e-5
"""Smallest noise level assumed for a channel [rad or m]: about the integration accuracy of
the simulation (see H_MAX); a residual below it is model error, not noise, and must not
give a noise-free channel (e.g. a simulated pose) an unbounded weight."""


def substeps(dt: float, values: Mapping[str, float], geometry: RobotParams,
             h_max: float = H_MAX, margin: float = 1.25) -> int:
    """RK4 substeps per log step (even): ``h <= h_max`` and ``h lambda <= RK4_STABLE``.

    lambda bounds the fastest friction mode near ``w = 0``, where the smooth sign has slope
    ``fc / w_eps``: ``(D + fc_max/w_eps) |F0 col|^2 / (r^2 Mq_ii)``, with ``margin`` on the
    friction for parameter changes during the fit.

    Parameters
    ----------
    dt : float
        Log step [s].
    values : mapping of str to float
        ``m, Jz, Jw, D_theta, fc1..fc4, fs`` by name.
    geometry : RobotParams
        Supplies ``r``, ``a``, ``w_eps`` and ``w_s``.
    h_max : float
        Largest substep [s].
    margin : float
        Factor on the friction slope.

    Returns
    -------
    int
        Number of substeps, even and at least 2.
    """
    r, a = geometry.r, geometry.a
    k = 4.0 * values["Jw"] / r**2
    slope = margin * Friction.from_values(values, geometry.w_eps, geometry.w_s).slope_bound()
    mt = max(values["m"] + k, 1e-9)
    jt = max(values["Jz"] + k * a**2, 1e-12)
    lam = slope / r**2 * max(4.0 / mt, 4.0 * a**2 / jt)
    n = max(1, int(np.ceil(dt / min(h_max, RK4_STABLE / lam) - 1e-9)))
    return n + n % 2


class BodySimulator:
    """Vectorized RK4 of the body-frame dynamics for a batch of parameter sets and segments.

    Integrated state ``[u_x, u_y, vphi, s_x, s_y, s_phi]`` (``s = int u``) with batch axes
    ``(B, S)``: B parameter sets, S segments; the rates of ``u`` are those of
    :class:`plant_fmu.reference.BodyDynamics` with :class:`plant_fmu.reference.Friction`,
    written with the batch's constants folded in (:meth:`params`, :meth:`_udot`) so that an
    RK4 stage is a dozen numpy operations: this loop is the cost of the output-error stage
    (docs/design.md §6.10; a test checks the rates against the reference equations). The
    displacement ``q = int R(s_phi) [u_x, u_y]`` is integrated afterwards with Simpson's rule
    on the log steps (midpoints from the RK4 substeps), which saves the trigonometry in every
    RK4 stage.

    Parameters
    ----------
    geometry : RobotParams
        Supplies ``r``, ``a``, ``w_eps`` and ``w_s`` (the fitted parameters come with each
        call).

    Attributes
    ----------
    dynamics : BodyDynamics
        The body-frame equations for this geometry.
    a, r, w_eps, w_s : float
        Lever arm [m], wheel radius [m], smooth-sign and Stribeck speed scales [rad/s].
    """

    def __init__(self, geometry: RobotParams) -> None:
        self.dynamics = BodyDynamics(geometry.r, geometry.a)
        self.a = geometry.a
        self.r = geometry.r
        self.w_eps, self.w_s = geometry.w_eps, geometry.w_s
        self.paper_model = geometry.model_variant == 1
        self.x_of_u = self.dynamics.f0_r / self.w_eps          # w / w_eps = x_of_u u
        # F0^T F0 = diag(4, 4, 4 a^2) (docs/design.md §6.5): the viscous generalized force
        # F0^T D w / r = D diag(4, 4, 4 a^2) u / r^2
        self.viscous = np.diag(self.dynamics.f0t_r @ self.dynamics.f0_r)[:, None]

    def _udot(self, u: np.ndarray, force: np.ndarray, prm: dict,
              fw: np.ndarray | None = None) -> np.ndarray:
        """``udot`` (3, N) of :meth:`plant_fmu.reference.BodyDynamics.rates` for ``u``
        (3, N), the generalized torque ``force`` = ``M^-1 F0^T tau / r`` (3, N) and the
        batch constants ``prm`` of :meth:`params`; ``fw`` (N,) is a yaw-rate disturbance.

        The friction ``(fc + fs exp(-(w / w_s)^2)) tanh(w / w_eps)`` of
        :class:`plant_fmu.reference.Friction` is evaluated in ``x = w / w_eps``, as
        ``(fc + fs exp(c x^2)) tanh(x)`` with ``c = -(w_eps / w_s)^2``, and without the
        Stribeck term when the batch has none; the exponent is floored at EXP_FLOOR."""
        x = self.x_of_u @ u
        sgn = np.tanh(x)
        if prm["stribeck"]:
            bump = x * x
            bump *= prm["c"]
            # exp(-700) ~ 1e-304 for what would underflow: fs times it vanishes beside fc
            # all the same, and numpy's exp is some ten times slower on underflow
            np.maximum(bump, EXP_FLOOR, out=bump)
            np.exp(bump, out=bump)
            bump *= prm["fs"]
            bump += prm["fc"]
            sgn *= bump
        else:
            sgn *= prm["fc"]
        g = self.dynamics.f0t_r @ sgn
        g *= prm["minv"]
        out = force - g
        out -= prm["kv"] * u
        mu = prm["gyro"] * u[2]
        if fw is not None:
            mu += fw
        out[0] += mu * u[1]
        out[1] -= mu * u[0]
        return out

    def _rates(self, y: np.ndarray, tau: np.ndarray, prm: dict,
               fw: np.ndarray | None = None) -> np.ndarray:
        """Time derivative of ``y`` (6, N) for torques ``tau`` (4, N) (flattened batch) and
        an optional yaw-rate disturbance ``fw`` (N,), which turns the body under the
        wheel-driven world velocity: ``udot += fw [u_y, -u_x]`` (the heading then turns at
        ``vphi + fw``, see :meth:`simulate`). The ODE that :meth:`simulate`'s RK4 stages
        integrate, composed of the same :meth:`_udot`, for the tests to check it against the
        plant's equations."""
        u = y[0:3]
        out = np.empty_like(y)
        out[0:3] = self._udot(u, prm["minv"] * (self.dynamics.f0t_r @ tau), prm, fw)
        out[3:6] = u
        return out

    def params(self, values: np.ndarray, segments: int = 1) -> dict:
        """Flattened batch constants of :meth:`_udot` from ``values`` (B, 9) or (B, 10) in
        OE_NAMES order.

        Parameters
        ----------
        values : ndarray, shape (B, 9) or (B, 10)
            Parameter sets in OE_NAMES order: PARAM_NAMES, then optionally ``w_s`` (else
            the geometry's).
        segments : int
            Segments S per parameter set: each set is repeated S times.

        Returns
        -------
        dict
            With ``M = diag(m + k, m + k, Jz + k a^2)`` of
            :class:`plant_fmu.reference.BodyDynamics` (its inverse from ``inertia``) over
            the batch of N = B * S: ``minv`` (3, N) the diagonal of ``M^-1``, ``gyro`` (N,)
            ``m_c / (m + k)`` (0 for eq. 10), ``kv`` (3, N) the viscous term
            ``M^-1 D_theta F0^T F0 / r^2``, ``fc`` (4, N) the Coulomb torques, ``fs`` (N,)
            the Stribeck torque, ``c`` (N,) ``-(w_eps / w_s)^2`` and ``stribeck`` whether
            any ``fs`` is non-zero.
        """
        values = np.asarray(values, dtype=float)
        by_name = {n: np.repeat(values[:, i], segments)
                   for i, n in enumerate(OE_NAMES[: values.shape[1]])}
        m_c, imt, ijt = self.dynamics.inertia(by_name["m"], by_name["Jz"], by_name["Jw"],
                                              self.paper_model)
        minv = np.stack([imt, imt, ijt])
        w_s = by_name.get("w_s", np.full_like(by_name["m"], self.w_s))
        fs = by_name["fs"]
        return {"minv": minv, "gyro": m_c * imt,
                "kv": minv * by_name["D_theta"] * self.viscous,
                "fc": np.stack([by_name[f"fc{i}"] for i in range(1, 5)]), "fs": fs,
                "c": -((self.w_eps / w_s) ** 2), "stribeck": bool(np.any(fs != 0.0))}

    def simulate(self, values: np.ndarray, u0: np.ndarray, tau: np.ndarray, dt: float,
                 n_sub: int, fw: np.ndarray | None = None) -> np.ndarray:
        """Trajectories at the log samples.

        Parameters
        ----------
        values : ndarray, shape (B, 9) or (B, 10)
            Parameter sets in OE_NAMES order (:meth:`params`).
        u0 : ndarray, shape (3, B, S)
            Initial body velocities [m/s, m/s, rad/s].
        tau : ndarray, shape (L-1, 4, S) or (L-1, K, 4, S)
            Torques [N m] on each log step: held, or the coefficients of the input hold's
            polynomial (:func:`identification.holds.step_polynomials`, docs/design.md §6.1).
        dt : float
            Log step [s].
        n_sub : int
            RK4 substeps per log step (even, see :func:`substeps`; an odd number is rounded
            down, at least 2).
        fw : ndarray, shape (L-1, S), optional
            Yaw-rate disturbance [rad/s] held on each step.

        Returns
        -------
        ndarray, shape (L, 9, B, S)
            States ``[u, s, q, psi]``: ``s = int u`` (so ``theta - theta0 = F0 s / r``), the
            displacement ``q = int R(psi) [u_x, u_y]`` and the heading change
            ``psi = s_phi + int fw``, all starting at 0.
        """
        b, s = u0.shape[1], u0.shape[2]
        n = b * s
        prm = self.params(values, s)
        tau = np.asarray(tau, dtype=float)
        if tau.ndim == 3:
            tau = tau[:, None]
        n_steps, terms = tau.shape[0], tau.shape[1]
        half = max(n_sub // 2, 1)
        n_sub = 2 * half
        y = np.zeros((6, n))
        y[0:3] = u0.reshape(3, n)
        out = np.empty((n_steps + 1, 6, n))
        mid = np.empty((n_steps, 6, n))
        out[0] = y
        h = dt / n_sub
        # the generalized torque M^-1 F0^T tau / r of each step (its polynomial's
        # coefficients), for the whole batch: once per step, not per RK4 stage
        force = np.einsum("ki,ltis->ltks", self.dynamics.f0t_r, tau)          # (L-1, K, 3, S)
        forces = (np.repeat(force[:, :, :, None, :], b, axis=3).reshape(n_steps, terms, 3, n)
                  * prm["minv"])
        fws = None if fw is None else np.repeat(np.asarray(fw, dtype=float)[:, None, :], b,
                                                axis=1).reshape(n_steps, n)
        k = np.empty((6, n))
        for j in range(n_steps):
            f0 = f1 = f2 = forces[j, 0]
            fj = None if fws is None else fws[j]
            for i in range(n_sub):
                if terms > 1:               # torque at the RK4 stage times
                    f0 = evaluate(forces[j], i / n_sub)
                    f1 = evaluate(forces[j], (i + 0.5) / n_sub)
                    f2 = evaluate(forces[j], (i + 1.0) / n_sub)
                u = y[0:3]
                k1 = self._udot(u, f0, prm, fj)
                u2 = u + (0.5 * h) * k1
                k2 = self._udot(u2, f1, prm, fj)
                u3 = u + (0.5 * h) * k2
                k3 = self._udot(u3, f1, prm, fj)
                u4 = u + h * k3
                k4 = self._udot(u4, f2, prm, fj)
                # y + h/6 (k1 + 2 k2 + 2 k3 + k4) for [udot, sdot = u] at the four stages
                k2 += k3
                k2 *= 2.0
                k2 += k1
                k2 += k4
                u2 += u3
                u2 *= 2.0
                u2 += u
                u2 += u4
                k[0:3] = k2
                k[3:6] = u2
                k *= h / 6.0
                y = y + k
                if i == half - 1:
                    mid[j] = y
            out[j + 1] = y
        psi = out[:, 5].copy()
        psi_mid = mid[:, 5].copy()
        if fws is not None:               # int fw: fw is held on each step
            turned = np.zeros((n_steps + 1, n))
            np.cumsum(fws * dt, axis=0, out=turned[1:])
            psi += turned
            psi_mid += turned[:-1] + 0.5 * dt * fws
        q = self._displacement(out, mid, psi, psi_mid, dt)
        full = np.concatenate([out, q, psi[:, None]], axis=1)
        return full.reshape(n_steps + 1, 9, b, s)

    @staticmethod
    def _displacement(out: np.ndarray, mid: np.ndarray, psi: np.ndarray, psi_mid: np.ndarray,
                      dt: float) -> np.ndarray:
        """``q = int R(psi) [u_x, u_y]`` at the samples by Simpson's rule (L, 2, N)."""
        def rate(y: np.ndarray, heading: np.ndarray) -> np.ndarray:
            c, s = np.cos(heading), np.sin(heading)
            return np.stack([c * y[:, 0] - s * y[:, 1], s * y[:, 0] + c * y[:, 1]], axis=1)

        f = rate(out, psi)
        fm = rate(mid, psi_mid)
        inc = dt / 6.0 * (f[:-1] + 4.0 * fm + f[1:])
        q = np.zeros((len(out), 2, out.shape[2]))
        np.cumsum(inc, axis=0, out=q[1:])
        return q


@dataclass
class OEResult:
    """Output-error estimate (arrays in OE_NAMES order: ``w_s`` last, fitted or held).

    Attributes
    ----------
    values : ndarray, shape (10,)
        Estimates (fixed/held ones at their value).
    cov : ndarray, shape (10, 10)
        Nominal covariance (white residuals or simulated quantization, module docstring),
        zero for parameters not fitted.
    cov_robust : ndarray, shape (10, 10)
        Cluster-robust (sandwich) covariance over the segments, zero for parameters not
        fitted.
    ci95 : ndarray, shape (10, 2)
        The reported 95 % intervals: the wider of ``ci95_nominal`` and
        ``values +- t sd_robust`` (module docstring).
    ci95_nominal : ndarray, shape (10, 2)
        ``values +- 1.96 sd`` from ``cov``.
    fitted : ndarray of bool, shape (10,)
        Which were fitted.
    sigma : dict of str to float
        Per-channel residual RMS (CHANNELS; rad or m), as used for the channel weights
        (x and y pooled, at least SIGMA_FLOOR).
    cost : float
        Final weighted cost.
    n_segments, segment_samples, n_substeps : int
        The layout: segments, samples per segment, RK4 substeps per log step.
    segments_available : int
        Pieces the fitted data was cut into; ``n_segments`` of them (at most MAX_SEGMENTS,
        spread evenly) were fitted.
    nfev : int
        Residual evaluations.
    success : bool
        From least_squares.
    message : str
        From least_squares.
    wall_s : float
        Wall-clock time of the fit [s].
    encoder_step : float or None
        Detected encoder resolution [rad] (None: angles not quantized), which selects the
        covariance under quantization (module docstring).
    start_theta_rms, theta_rms : float
        RMS of the encoder-angle residuals at the starting values and at the solution
        [rad].
    noise_estimate : dict of str to float or None
        White-noise level per channel from the SG residual.
    residuals : ndarray, shape (S, L, 7) or None
        Measured minus simulated channels (CHANNELS order) at the solution, per segment,
        offsets eliminated (:meth:`_Problem.raw_residuals`).
    segment_index : ndarray of int, shape (S, L) or None
        The samples of the fitted data that each segment covers.
    hold : str
        The input hold used (:data:`identification.data.INPUT_HOLDS`).
    u0 : ndarray, shape (3, S) or None
        The segments' initial body velocities at the solution [m/s, m/s, rad/s].
    """

    values: np.ndarray
    cov: np.ndarray
    cov_robust: np.ndarray
    ci95: np.ndarray
    ci95_nominal: np.ndarray
    fitted: np.ndarray
    sigma: dict[str, float]
    cost: float
    n_segments: int
    segments_available: int
    segment_samples: int
    n_substeps: int
    nfev: int
    success: bool
    message: str
    wall_s: float
    encoder_step: float | None = None
    start_theta_rms: float = float("nan")
    theta_rms: float = float("nan")
    noise_estimate: dict[str, float] | None = None
    residuals: np.ndarray | None = None
    segment_index: np.ndarray | None = None
    hold: str = "zoh"
    u0: np.ndarray | None = None

    @property
    def improved(self) -> bool:
        """Whether the fit reduced the encoder-angle residual of the starting values.

        Also requires finite values and covariance.
        """
        return bool(np.isfinite(self.theta_rms) and self.theta_rms <= self.start_theta_rms
                    and np.all(np.isfinite(self.values)) and np.all(np.isfinite(self.cov)))


def quantization_step(theta: np.ndarray, tol: float = 1e-3) -> float | None:
    """The encoder resolution [rad] if the angles (N, 4) lie on a uniform grid, else None.

    The step is the smallest non-zero angle change (a wheel passing through zero speed moves
    single counts), taken as the median of the changes below 1.5 times the smallest; the
    angles count as quantized when every ``(theta - theta_0) / q`` is within ``tol`` of an
    integer.

    Parameters
    ----------
    theta : ndarray, shape (N, 4)
        Cumulative encoder angles [rad].
    tol : float
        Largest accepted distance from an integer number of steps.

    Returns
    -------
    float or None
        The step ``q`` [rad], or None when the angles do not change or are not quantized.
    """
    d = np.abs(np.diff(theta, axis=0))
    d = d[d > 1e-9]
    if d.size == 0:
        return None
    q = float(d.min())
    q = float(np.median(d[d < 1.5 * q]))
    k = (theta - theta[0]) / q
    if np.max(np.abs(k - np.round(k))) > tol:
        return None
    return q


def quantization_errors(theta: np.ndarray, q: float, sigma: np.ndarray,
                        rng: np.random.Generator) -> np.ndarray:
    """A simulated error of quantized encoders reading the angles ``theta``.

    ``q round((theta + c) / q) - (theta + c)`` with a random zero ``c`` per wheel (uniform
    in ``[0, q)``), plus white noise for any variance of ``sigma`` beyond ``q^2 / 12``.
    Where a wheel creeps the error stays put for several samples: it is not white.

    Parameters
    ----------
    theta : ndarray, shape (..., 4)
        Angles [rad] (e.g. the fitted ones, per segment and sample).
    q : float
        Encoder step [rad].
    sigma : ndarray, shape (4,)
        Residual RMS per wheel [rad].
    rng : numpy.random.Generator
        Source of the zeros and the noise.

    Returns
    -------
    ndarray, shape of ``theta``
        One draw of the error [rad].
    """
    th = theta + rng.uniform(0.0, q, 4)
    extra = np.sqrt(np.maximum(np.asarray(sigma) ** 2 - q**2 / 12.0, 0.0))
    return q * np.round(th / q) - th + extra * rng.standard_normal(th.shape)


def segment_starts(w: np.ndarray, dt: float, segment_s: float = SEGMENT_S,
                   slack: float = 0.125, max_segments: int = MAX_SEGMENTS
                   ) -> tuple[np.ndarray, int, int]:
    """Start samples and common length of the output-error segments.

    The log is cut into ``S`` pieces of about ``segment_s``; each segment is ``slack`` of a
    piece shorter than the piece and starts where, within the first ``slack`` of its piece,
    the smallest wheel speed ``min_i |w_i|`` (SG estimate ``w``, (N, 4)) is largest. A
    segment that starts with a wheel near ``w = 0``, where Coulomb friction is stiff, has an
    initial velocity that the outputs hardly see and a Gauss-Newton step on it that
    converges slowly.

    Parameters
    ----------
    w : ndarray, shape (N, 4)
        SG estimate of the wheel speeds [rad/s].
    dt : float
        Log step [s].
    segment_s : float
        Target piece length [s] (at least 20 samples).
    slack : float
        Fraction of a piece in which the segment may start.
    max_segments : int
        Most segments: of more pieces, this many spread evenly over the log are used.

    Returns
    -------
    starts : ndarray of int, shape (S,)
        Start sample of each segment.
    seg_len : int
        Samples per segment, the same for all.
    pieces : int
        Pieces the log was cut into (S when at most ``max_segments``).
    """
    n = len(w)
    piece = max(20, int(round(segment_s / dt)))
    n_seg = max(1, n // piece)
    piece = n // n_seg
    free = int(slack * piece)
    seg_len = piece - free
    low = np.abs(w).min(axis=1)
    used = np.unique(np.linspace(0, n_seg - 1, min(n_seg, max_segments)).round().astype(int))
    starts = np.array([s * piece + int(np.argmax(low[s * piece: s * piece + free + 1]))
                       for s in used])
    return starts, seg_len, n_seg


class _Problem:
    """Segmented output error with the segments' initial velocities projected out.

    The least-squares variables are the fitted physical parameters only. Each call simulates
    from the reference initial velocities ``u0`` of the segments (3 per segment) and returns
    the residual and Jacobian of the variable-projection problem, ``(I - P_u) r`` and
    ``(I - P_u) J_theta`` (Kaufman), with ``P_u`` the projector on the columns of ``J_u`` of
    each segment: the residual minimized over ``u0`` to second order in the ``u0`` step. The
    reference ``u0`` stays fixed during one ``least_squares`` run (so the function is a
    deterministic function of theta) and is moved to the optimum between runs
    (:meth:`settle`). ``least_squares`` works on a (rows x p) Jacobian, and ``(J^T J)^-1``
    of the projected Jacobian is the covariance of theta marginalized over the ``u0``.
    """

    def __init__(self, data: IdentData, geometry: RobotParams, base: np.ndarray,
                 fitted: np.ndarray, starts: np.ndarray, seg_len: int, n_sub: int,
                 u0: np.ndarray, phys_scale: np.ndarray, inv_sigma: np.ndarray,
                 fw: np.ndarray | None = None, hold: str = "zoh") -> None:
        self.sim = BodySimulator(geometry)
        self.base = base.copy()
        self.fitted = np.flatnonzero(fitted)
        self.n_p = len(self.fitted)
        self.S, self.L = len(starts), seg_len
        self.dt, self.n_sub = data.dt, n_sub
        idx = np.asarray(starts)[:, None] + np.arange(seg_len)[None, :]            # (S, L)
        self.tau = np.transpose(step_polynomials(data.tau, hold, idx[:, :-1]),
                                (1, 2, 3, 0))                                     # (L-1, K, 4, S)
        self.starts = np.asarray(starts)
        self.theta = np.transpose(data.theta[idx], (1, 2, 0))                     # (L, 4, S)
        self.pose = np.transpose(data.pose[idx], (1, 2, 0))                       # (L, 3, S)
        self.fw = None
        if fw is not None:                  # held on each step: mean of its end values
            fw = np.asarray(fw, dtype=float)
            self.fw = (0.5 * (fw[idx[:, :-1]] + fw[idx[:, 1:]])).T                # (L-1, S)
        self.f0_r = wheel_matrix(0.0, geometry.a) / geometry.r
        self.u0 = np.array(u0, dtype=float).T.copy()                              # (3, S)
        self.u_scale = np.maximum(np.sqrt(np.mean(self.u0**2, axis=1)), 1e-3)
        self.phys_scale = phys_scale
        self.inv_sigma = inv_sigma
        self.last_step = np.inf
        self.n_eval = 0
        self._cache: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def values(self, z: np.ndarray) -> np.ndarray:
        """All OE_NAMES parameters for the fitted ones ``z``.

        Parameters
        ----------
        z : ndarray, shape (n_p,)
            Values of the fitted parameters.

        Returns
        -------
        ndarray, shape (10,)
            The held values with ``z`` put in, OE_NAMES order.
        """
        values = self.base.copy()
        values[self.fitted] = z
        return values

    def raw_residuals(self, states: np.ndarray) -> np.ndarray:
        """Unweighted residuals (B, S, L, 7) from states (L, 9, B, S).

        Parameters
        ----------
        states : ndarray, shape (L, 9, B, S)
            Output of :meth:`BodySimulator.simulate`.

        Returns
        -------
        ndarray, shape (B, S, L, 7)
            Measured minus simulated channels (CHANNELS order), with the angle and position
            offsets and the start heading of each segment eliminated (module docstring).
        """
        th_sim = np.einsum("ij,ljbs->libs", self.f0_r, states[:, 3:6])      # (L, 4, B, S)
        e_th = self.theta[:, :, None, :] - th_sim
        e_th -= e_th.mean(axis=0)
        psi = states[:, 8]                                                 # (L, B, S)
        e_phi = self.pose[:, None, 2, :] - psi
        phi0 = e_phi.mean(axis=0)                                          # (B, S)
        e_phi = e_phi - phi0
        c, s = np.cos(phi0), np.sin(phi0)
        qx, qy = states[:, 6], states[:, 7]
        ex = self.pose[:, None, 0, :] - (c * qx - s * qy)
        ey = self.pose[:, None, 1, :] - (s * qx + c * qy)
        ex -= ex.mean(axis=0)
        ey -= ey.mean(axis=0)
        e = np.concatenate([e_th, ex[:, None], ey[:, None], e_phi[:, None]], axis=1)
        return np.transpose(e, (2, 3, 0, 1))                               # (B, S, L, 7)

    def simulate(self, values: np.ndarray, u0: np.ndarray) -> np.ndarray:
        """Raw residuals (S, L, 7) of one parameter set.

        Parameters
        ----------
        values : ndarray, shape (10,)
            Parameters in OE_NAMES order.
        u0 : ndarray, shape (3, S)
            Initial body velocities of the segments.

        Returns
        -------
        ndarray, shape (S, L, 7)
            As :meth:`raw_residuals`.
        """
        states = self.sim.simulate(values[None], u0[:, None, :], self.tau, self.dt,
                                   self.n_sub, self.fw)
        return self.raw_residuals(states)[0]

    def evaluate(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Projected weighted residuals and Jacobian at z (one batched simulation).

        Also stores the Gauss-Newton step of the segments' ``u0`` (``u0_next``) and the
        cost it would remove (``last_gain``). The result is cached for the last ``z``.

        Parameters
        ----------
        z : ndarray, shape (n_p,)
            Values of the fitted parameters.

        Returns
        -------
        residuals : ndarray, shape (S * L * 7,)
            ``(I - P_u) r`` of the class docstring.
        jacobian : ndarray, shape (S * L * 7, n_p)
            ``(I - P_u) J_theta``.
        """
        if self._cache is not None and np.array_equal(self._cache[0], z):
            return self._cache[1], self._cache[2]
        self.n_eval += 1
        values = self.values(z)
        u0 = self.u0
        hp = 1e-7 * np.maximum(np.abs(values[self.fitted]), self.phys_scale)
        hu = 1e-7 * np.maximum(np.abs(u0), self.u_scale[:, None])          # (3, S)
        nb = 1 + self.n_p + 3
        batch = np.repeat(values[None], nb, axis=0)
        for i, j in enumerate(self.fitted):
            batch[1 + i, j] += hp[i]
        u0b = np.repeat(u0[:, None, :], nb, axis=1)                       # (3, B, S)
        for c in range(3):
            u0b[c, 1 + self.n_p + c] += hu[c]
        states = self.sim.simulate(batch, u0b, self.tau, self.dt, self.n_sub, self.fw)
        raw = self.raw_residuals(states)
        self.last_raw = raw[0]
        e = (raw * self.inv_sigma).reshape(nb, self.S, -1)
        r0 = e[0]                                                          # (S, rows)
        jp = np.stack([(e[1 + i] - r0) / hp[i] for i in range(self.n_p)], axis=-1)
        ju = np.stack([(e[1 + self.n_p + c] - r0) / hu[c][:, None] for c in range(3)],
                      axis=-1)                                             # (S, rows, 3)
        q, rr = np.linalg.qr(ju)                                           # per segment
        qt_r = np.einsum("srk,sr->sk", q, r0)
        # minimum-norm Gauss-Newton step: a u0 direction that the outputs hardly see (e.g.
        # a wheel held at w ~ 0 by Coulomb friction at the segment start) is left alone
        step = -(np.linalg.pinv(rr, rcond=1e-8) @ qt_r[..., None])[..., 0]    # (S, 3)
        self.last_gain = float(np.sum(qt_r**2))
        self.last_cost = float(np.sum(r0**2))
        r_proj = r0 - np.einsum("srk,sk->sr", q, qt_r)
        j_proj = jp - np.einsum("srk,skp->srp", q, np.einsum("srk,srp->skp", q, jp))
        self.last_step = float(np.max(np.abs(step.T) / self.u_scale[:, None]))
        self.u0_next = u0 + step.T
        out = (r_proj.reshape(-1), j_proj.reshape(-1, self.n_p))
        self._cache = (z.copy(), *out)
        return out

    def quantization_scores(self, q: float, sigma: np.ndarray, draws: int,
                            rng: np.random.Generator) -> np.ndarray:
        """``J^T e_b`` (draws, n_p) for simulated measurement errors ``e_b`` at the fit.

        Encoder channels: ``e = q round((theta_fit + c) / q) - (theta_fit + c)`` with a
        random phase c per wheel and draw (the unknown zero of each encoder), plus white
        noise for any residual variance beyond ``q^2 / 12``; pose channels: white noise of
        the residual RMS. Uses the projected Jacobian of the last :meth:`evaluate`.

        Parameters
        ----------
        q : float
            Encoder step [rad].
        sigma : ndarray, shape (7,)
            Noise level per channel (CHANNELS order) [rad or m].
        draws : int
            Number of simulated errors.
        rng : numpy.random.Generator
            Source of the random phases and noise.

        Returns
        -------
        ndarray, shape (draws, n_p)
            One row ``J^T e_b`` per draw.
        """
        jac = self._cache[2].reshape(self.S, self.L, len(CHANNELS), self.n_p)
        theta_fit = np.transpose(self.theta, (2, 0, 1)) - self.last_raw[..., :4]  # (S, L, 4)
        out = np.empty((draws, self.n_p))
        for b in range(draws):
            e = np.empty((self.S, self.L, len(CHANNELS)))
            e[..., :4] = quantization_errors(theta_fit, q, sigma[:4], rng)
            e[..., 4:] = sigma[4:] * rng.standard_normal((self.S, self.L, 3))
            out[b] = np.einsum("slcp,slc->p", jac, e * self.inv_sigma)
        return out

    def fun(self, z: np.ndarray) -> np.ndarray:
        """The residuals of :meth:`evaluate` (for ``least_squares``)."""
        return self.evaluate(z)[0]

    def jac(self, z: np.ndarray) -> np.ndarray:
        """The Jacobian of :meth:`evaluate` (for ``least_squares``)."""
        return self.evaluate(z)[1]

    def settle(self, z: np.ndarray, tol: float = 1e-9, max_iter: int = 5) -> None:
        """Gauss-Newton steps on the u0 alone at fixed z until the cost they would remove is small.

        Stops when that cost is below ``tol`` of the cost, or after ``max_iter`` steps;
        ``last_eval`` holds the last evaluation, made before the final u0 step.

        Parameters
        ----------
        z : ndarray, shape (n_p,)
            Values of the fitted parameters.
        tol : float
            Relative cost reduction below which the u0 count as settled.
        max_iter : int
            Most steps.
        """
        for _ in range(max_iter):
            self._cache = None
            self.last_eval = self.evaluate(z)
            self.u0 = self.u0_next
            if self.last_gain <= tol * self.last_cost:
                break
        self._cache = None


def cluster_covariance(r: np.ndarray, jac: np.ndarray, n_seg: int,
                       bread: np.ndarray) -> np.ndarray:
    """Cluster-robust sandwich covariance of the fit, the segments as clusters (CR1).

    ``bread (sum_s G_s G_s^T) bread * S / (S - 1)`` with ``G_s = J_s^T r_s`` the score of
    segment s: valid whatever the correlation and the spread of the residuals within a
    segment (model error, timing jitter, quantization, integration error), as long as the
    segments are nearly independent of one another.

    Parameters
    ----------
    r : ndarray, shape (S * rows,)
        Projected weighted residuals, segment by segment.
    jac : ndarray, shape (S * rows, n_p)
        Their projected Jacobian.
    n_seg : int
        Segments S.
    bread : ndarray, shape (n_p, n_p)
        ``(J^T J)^-1``.

    Returns
    -------
    ndarray, shape (n_p, n_p)
        The covariance of the fitted parameters.
    """
    scores = np.einsum("sr,srp->sp", r.reshape(n_seg, -1),
                       jac.reshape(n_seg, -1, jac.shape[1]))
    meat = scores.T @ scores * n_seg / max(n_seg - 1, 1)
    return bread @ meat @ bread


def robust_quantile(n_seg: int) -> float:
    """97.5 % quantile of Student's t with ``S - 1`` degrees of freedom (1.96 as S grows).

    The cluster covariance is estimated from S segment scores, so it is itself uncertain;
    t with S - 1 degrees of freedom accounts for that (docs/design.md §6.6).

    Parameters
    ----------
    n_seg : int
        Segments S.

    Returns
    -------
    float
        The quantile.
    """
    return float(student_t.ppf(0.975, max(n_seg - 1, 1)))


def _covariances(prob: _Problem, r: np.ndarray, jac: np.ndarray, sigma: np.ndarray,
                 q: float | None) -> tuple[np.ndarray, np.ndarray]:
    """The nominal and the cluster-robust covariance (10, 10) of ``prob``'s fitted
    parameters at its evaluation ``r, jac`` (the last one of ``prob``; zero rows and columns
    for the others): ``s^2 (J^T J)^-1``, or under encoder quantization of step ``q`` that
    over QUANT_DRAWS simulated errors (channel noise ``sigma``), and the sandwich of
    :func:`cluster_covariance` (module docstring)."""
    n_eff = prob.n_p + prob.S * (3 + len(CHANNELS))        # theta, u0, projected offsets
    dof = max(r.size - n_eff, 1)
    s2 = float(r @ r) / dof
    jtj_inv = np.linalg.pinv(jac.T @ jac)
    cov_p = s2 * jtj_inv
    if q is not None:
        scores = prob.quantization_scores(q, sigma, QUANT_DRAWS, np.random.default_rng(0))
        cov_p = jtj_inv @ (scores.T @ scores / QUANT_DRAWS) @ jtj_inv
    cov, cov_rob = np.zeros((2, len(OE_NAMES), len(OE_NAMES)))
    cov[np.ix_(prob.fitted, prob.fitted)] = cov_p
    cov_rob[np.ix_(prob.fitted, prob.fitted)] = cluster_covariance(r, jac, prob.S, jtj_inv)
    return cov, cov_rob


def _half_widths(cov: np.ndarray, cov_rob: np.ndarray, n_seg: int
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Half widths (10,) of the nominal 95 % intervals and of the reported ones, the wider
    of the nominal and the cluster-robust (Student's t over ``n_seg`` segments)."""
    half_nom = Z95 * np.sqrt(np.clip(np.diag(cov), 0.0, None))
    half_rob = robust_quantile(n_seg) * np.sqrt(np.clip(np.diag(cov_rob), 0.0, None))
    return half_nom, np.maximum(half_nom, half_rob)


def _box(values: np.ndarray, fit_mask: np.ndarray
         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Lower and upper bounds of the fitted parameters (>= 0; ``w_s`` within W_S_BOUNDS)
    and their scales for ``least_squares`` (their magnitude in ``values``, at least
    TYPICAL_SCALE)."""
    names = np.array(OE_NAMES)
    typical = np.array([TYPICAL_SCALE.get(n, 1e-2) for n in OE_NAMES])
    lower = np.where(names == "w_s", W_S_BOUNDS[0], 0.0)[fit_mask]
    upper = np.where(names == "w_s", W_S_BOUNDS[1], np.inf)[fit_mask]
    return lower, upper, np.maximum(np.abs(values), typical)[fit_mask]


def step_test(data: IdentData, geometry: RobotParams, oe: OEResult, free: str,
              fw: np.ndarray | None = None) -> tuple[float, tuple[float, float]]:
    """Whether the data want parameter ``free``, held in the output-error fit ``oe``: one
    Gauss-Newton step from ``oe``'s solution with ``free`` fitted too, and its 95 % interval.

    The step is the one-step estimator from the restricted fit (at which the other
    parameters' gradient vanishes, so the step in ``free`` is its score test), bounded as
    in :func:`fit_output_error`; its interval is that of :func:`fit_output_error`, the wider
    of the nominal and the cluster-robust one, evaluated where the step ends (at the
    restricted fit, whose residuals a real ``free`` inflates, it is far too wide;
    docs/design.md §6.9). Two batched evaluations, on ``oe``'s segments, channel weights,
    initial velocities (moved by the first evaluation's Gauss-Newton step) and substeps.

    Parameters
    ----------
    data : IdentData
        The data ``oe`` was fitted to.
    geometry : RobotParams
        Supplies ``r``, ``a``, ``w_eps`` and, when ``oe`` held it, ``w_s``.
    oe : OEResult
        The restricted fit.
    free : str
        The parameter to free (of OE_NAMES, held in ``oe``).
    fw : ndarray, shape (N,), optional
        The yaw-rate disturbance ``oe`` was fitted with.

    Returns
    -------
    value : float
        ``free`` after the step.
    ci95 : tuple of float
        Its 95 % interval (not clipped).
    """
    j = OE_NAMES.index(free)
    values = oe.values.copy()
    w_s = OE_NAMES.index("w_s")
    if not oe.fitted[w_s]:
        values[w_s] = geometry.w_s
    fit_mask = oe.fitted.copy()
    fit_mask[j] = True
    lower, upper, phys_scale = _box(values, fit_mask)
    sigma = np.array([oe.sigma[c] for c in CHANNELS])
    prob = _Problem(data, geometry, values, fit_mask, oe.segment_index[:, 0],
                    oe.segment_samples, oe.n_substeps, u0=oe.u0.T, phys_scale=phys_scale,
                    inv_sigma=1.0 / sigma, fw=fw, hold=oe.hold)
    z = values[fit_mask]
    r, jac = prob.evaluate(z)
    z = np.clip(z + np.linalg.lstsq(jac, -r, rcond=None)[0], lower, upper)
    prob.u0 = prob.u0_next
    r, jac = prob.evaluate(z)                   # the interval where the step ends
    cov, cov_rob = _covariances(prob, r, jac, sigma, oe.encoder_step)
    value = float(prob.values(z)[j])
    half = float(_half_widths(cov, cov_rob, prob.S)[1][j])
    return value, (value - half, value + half)


def fit_output_error(data: IdentData, geometry: RobotParams, start: Mapping[str, float],
                     fitted: Sequence[str], *, segment_s: float = SEGMENT_S,
                     max_nfev: int = 30, fw: np.ndarray | None = None,
                     hold: str = "zoh") -> OEResult:
    """Refine ``start`` (the PARAM_NAMES parameters, and ``w_s``, by name) by output error.

    See the module docstring.

    Parameters
    ----------
    data : IdentData
        The fit part of the log.
    geometry : RobotParams
        Supplies ``r``, ``a`` and ``w_eps``.
    start : mapping of str to float
        The PARAM_NAMES parameters by name, and optionally ``w_s`` (default the geometry's):
        the starting values.
    fitted : sequence of str
        The names to fit (of OE_NAMES; ``w_s`` within W_S_BOUNDS); the others are held at
        their ``start`` value.
    segment_s : float
        Target segment length [s].
    max_nfev : int
        Most evaluations of each ``least_squares`` run.
    fw : ndarray, shape (N,), optional
        Estimated yaw-rate disturbance at the samples [rad/s], if any.
    hold : str
        How the torques act between samples (:data:`identification.data.INPUT_HOLDS`).

    Returns
    -------
    OEResult
        The estimate, its covariance and the fit's diagnostics.
    """
    t0 = time.perf_counter()
    start = {"w_s": geometry.w_s, **start}
    values0 = np.array([float(start[n]) for n in OE_NAMES])
    fit_mask = np.array([n in fitted for n in OE_NAMES])
    lower, upper, phys_scale = _box(values0, fit_mask)
    n_sub = substeps(data.dt, dict(zip(OE_NAMES, values0, strict=True)), geometry)
    window = sg_window(data.dt)
    w_sg = sg(data.theta, data.dt, window, 1)
    u_sg = w_sg @ body_jacobian(geometry.r, geometry.a).T
    starts, seg_len, pieces = segment_starts(w_sg, data.dt, segment_s)
    n_seg = len(starts)
    noise = np.concatenate([noise_std(data.theta, window), noise_std(data.pose, window)])
    # first fit on the encoders alone: the pose may drift with a disturbance the wheels do
    # not feel, and must not pull the first estimate; it enters with the weight of its own
    # residual from the second fit on
    sigma = np.maximum(noise, SIGMA_FLOOR)
    sigma[4:] = np.inf
    prob = _Problem(data, geometry, values0, fit_mask, starts, seg_len, n_sub,
                    u0=u_sg[starts], phys_scale=phys_scale, inv_sigma=1.0 / sigma, fw=fw,
                    hold=hold)
    z = np.clip(values0[fit_mask], lower, upper)
    sol = None
    moved = np.inf
    settled = False
    for it in range(MAX_OUTER):
        prob.settle(z)                              # u0 at their optimum for this z
        settled = True
        if it == 0:
            start_rms = float(np.sqrt(np.mean(prob.last_raw[..., :4] ** 2)))
        else:
            rms = np.sqrt(np.mean(prob.last_raw**2, axis=(0, 1)))
            rms[4:6] = np.sqrt(np.mean(rms[4:6] ** 2))                      # x, y alike
            rms = np.maximum(rms, SIGMA_FLOOR)
            with np.errstate(divide="ignore"):
                reweight = float(np.max(np.abs(np.log(rms / sigma))))
            sigma = rms
            prob.inv_sigma = 1.0 / sigma
            if moved < 1e-5 and reweight < np.log(1.2):
                break
        sol = least_squares(prob.fun, z, jac=prob.jac, bounds=(lower, upper),
                            x_scale=phys_scale, method="trf", ftol=1e-10, xtol=1e-9,
                            gtol=1e-10, max_nfev=max_nfev)
        moved = float(np.max(np.abs(sol.x - z) / phys_scale))
        z = sol.x
        settled = False
    if not settled:
        prob.settle(z)
    r, jac = prob.last_eval                         # projected, at z with settled u0
    prob._cache = (z.copy(), r, jac)
    q = quantization_step(data.theta)
    values = prob.values(z)
    cov, cov_rob = _covariances(prob, r, jac, sigma, q)
    half_nom, half = _half_widths(cov, cov_rob, n_seg)
    idx = prob.starts[:, None] + np.arange(seg_len)[None, :]
    return OEResult(values=values, cov=cov, cov_robust=cov_rob,
                    ci95=np.column_stack([values - half, values + half]),
                    ci95_nominal=np.column_stack([values - half_nom, values + half_nom]),
                    residuals=prob.last_raw.copy(), segment_index=idx, hold=hold,
                    fitted=fit_mask, sigma=dict(zip(CHANNELS, map(float, sigma), strict=True)),
                    cost=float(0.5 * r @ r), n_segments=n_seg, segments_available=pieces,
                    segment_samples=seg_len,
                    n_substeps=n_sub, nfev=prob.n_eval, success=bool(sol.success),
                    encoder_step=q, start_theta_rms=start_rms,
                    noise_estimate=dict(zip(CHANNELS, map(float, noise), strict=True)),
                    theta_rms=float(np.sqrt(np.mean(prob.last_raw[..., :4] ** 2))),
                    message=str(sol.message), wall_s=time.perf_counter() - t0,
                    u0=prob.u0.copy())
