"""Linear least squares on the projected wheel equations (docs/design.md §6).

Per sample, the wheel equations projected onto the body (docs/design.md §2) read

    (1/r) F^T tau = Mq vdot + (Jw/r^2) F^T Fdot v + (1/r) F^T (D w + Fc(w)),

three rows linear in ``theta = [m, Jz, Jw, D_theta, fc1..fc4]`` (``Fc_i = fc_i tanh(w_i /
w_eps)``). The four wheel equations are not regressed one by one: the torque component along
``[1, 1, -1, -1]`` is taken by the rollers and moves nothing.

Rows are written in the body frame, i.e. multiplied by ``R(phi)^T`` (``F = F0 R^T``,
``Mq`` commutes with ``R``). That leaves the least-squares problem unchanged (R is orthogonal
and both translation rows get the same weight) and removes the measured heading from the
regressor; everything comes from the encoders through ``u = J_r w`` (body velocity):

* ``m``:  ``[udot_x - vphi u_y, udot_y + vphi u_x, 0]`` (the world-frame acceleration),
* ``Jz``: ``[0, 0, vphidot]``,
* ``Jw``: ``(4/r^2) [udot_x, udot_y, a^2 vphidot]`` (the wheels' own acceleration),
* ``D_theta``: ``(1/r) F0^T w``; ``fc_i``: ``(1/r) F0^T e_i tanh(w_i / w_eps)``.

(with a yaw disturbance ``fw`` the body turns at ``vphi + fw``: see :func:`build_regressor`).
``m`` and ``Jw`` differ only by the centripetal term ``vphi x u``, ``Jz`` and ``Jw`` only by
the translation rows: Jw needs rotation combined with translation. The rotation rows are
divided by ``a`` (N m -> N) and each row type is weighted by the inverse of its residual
standard deviation (two passes; the two weights differ by at most a factor 10).
Columns are scaled to unit norm, the bounded problem
``theta >= 0`` is solved with ``scipy.optimize.lsq_linear``.

Covariance: the residuals are correlated over the Savitzky-Golay window, so the plain
``sigma^2 (A^T A)^-1`` is too optimistic; a Newey-West (Bartlett, lag = one window) sandwich
is used instead (it equals ``sigma^2 (A^T A)^-1`` for white, homoscedastic residuals).

Identifiability: a column that explains less than ``EXCITATION_MIN`` of the generalized force
(at the default value of its parameter, docs/design.md §2.1) is "not excited"; a column whose
variance inflation factor (uncentred, of the unit-norm columns) exceeds ``VIF_MAX`` is nearly a
combination of the others. Such a parameter is held at its default for the fit (moved to
the left-hand side, like a ``fixed`` one) and flagged, together with the parameters it is
confounded with; a parameter whose 95 % interval is wider than its value is flagged too.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import lsq_linear

from identification.data import IdentificationError
from identification.derivatives import acceleration_kernel, sg_window, wheel_kinematics
from identification.holds import step_integrals, step_polynomials
from plant_fmu.reference import IDENTIFIED, Friction, RobotParams, wheel_matrix

PARAM_NAMES = IDENTIFIED
"""The fitted parameters, in column order: m, Jz, Jw, D_theta, then the friction feed-forward
parameters of :class:`plant_fmu.reference.Friction`."""
N_INERTIAL = 4
"""Columns before the feed-forward friction parameters (m, Jz, Jw, D_theta)."""
VIF_MAX = 1e6
"""Largest accepted variance inflation factor: above it the part of a column independent of
the others is below 0.1 % of its norm, at the level of sampling and integration errors."""
HOLD_ORDER = ("Jw", "Jz", *reversed(Friction.FEEDFORWARD_PARAMETERS), "D_theta", "m")
"""Which of several mutually dependent parameters is held at its default: the wheel inertia
first (it has the smallest effect on the motion), the mass last."""
EXCITATION_MIN = 1e-6
"""A column whose term (at the default parameter value) is below this fraction of the
generalized force is not excited."""
Z95 = 1.959963984540054


def default_values(base: RobotParams) -> np.ndarray:
    """The parameters of ``base`` in PARAM_NAMES order.

    Parameters
    ----------
    base : RobotParams
        The robot.

    Returns
    -------
    ndarray, shape (8,)
        ``m, Jz, Jw, D_theta, fc1..fc4`` of ``base`` (SI units of :data:`PARAMETERS`).
    """
    values = base.values()
    return np.array([values[n] for n in PARAM_NAMES], dtype=float)


@dataclass(frozen=True)
class Regressor:
    """Stacked rows ``A theta = b``: three per sample (body x, body y, yaw / a).

    Attributes
    ----------
    A : ndarray, shape (3n, 8)
        Regressor, columns in PARAM_NAMES order.
    b : ndarray, shape (3n,)
        Filtered generalized force [N].
    samples : ndarray, shape (n,)
        Indices into the log of the rows' samples.
    """

    A: np.ndarray
    b: np.ndarray
    samples: np.ndarray


def _windows(x: np.ndarray, weights: np.ndarray, count: int, step: int = 1) -> np.ndarray:
    """Weighted sums over sliding windows along axis 0: ``out[c] = sum_l weights[l]
    x[c step + l]`` (count, ...).

    One pass per weight over a contiguous slice of x, so the memory is that of x and the
    result: a matrix product on a strided window view would copy every window, i.e.
    ``len(weights)`` times the data.
    """
    blocks = -(-len(weights) // step)
    padded = np.zeros(blocks * step)
    padded[: len(weights)] = weights
    rows = (count + blocks - 1) * step
    if len(x) < rows:                    # the missing samples only meet zero weights
        x = np.concatenate([x, np.zeros((rows - len(x), *x.shape[1:]))])
    # phase-major copy: xt[p, k] = x[k step + p], so each weight meets a contiguous slice
    xt = np.ascontiguousarray(np.moveaxis(x[:rows].reshape(-1, step, *x.shape[1:]), 1, 0))
    out = np.zeros((count, *x.shape[1:]))
    for lag, wl in enumerate(padded):
        if wl != 0.0:
            q, p = divmod(lag, step)
            out += wl * xt[p, q: q + count]
    return out


CHUNK_SAMPLES = 50_000
"""Samples per piece in which :func:`build_regressor` builds the rows of a long log."""


def build_regressor(theta: np.ndarray, tau: np.ndarray, dt: float, geometry: RobotParams,
                    window: int | None = None, fine: int = 8,
                    fw: np.ndarray | None = None, hold: str = "zoh") -> Regressor:
    """The rows of :func:`_rows` for a log of any length, built CHUNK_SAMPLES at a time.

    Each piece is extended by two half windows on each side, so its rows use only
    derivative estimates from the interior of the piece and equal those built from the whole
    log; the working memory is that of one piece (docs/design.md §6.10). Parameters, return
    value and errors as for :func:`_rows`.
    """
    window = window or sg_window(dt)
    n, half = len(theta), window // 2
    if n <= CHUNK_SAMPLES + 4 * half:
        return _rows(theta, tau, dt, geometry, window, fine, fw, hold)

    def rows_of(a: int, b: int) -> tuple[np.ndarray, np.ndarray]:
        reg = _rows(theta[a:b], tau[a:b], dt, geometry, window, fine,
                    None if fw is None else fw[a:b], hold)
        return reg.A.reshape(-1, 3, len(PARAM_NAMES)), reg.b.reshape(-1, 3)

    A, rhs = _in_pieces(n, half, rows_of)
    return Regressor(A=A.reshape(-1, len(PARAM_NAMES)), b=rhs.reshape(-1),
                     samples=np.arange(half, n - half))


def _in_pieces(n: int, half: int, rows_of: Callable[[int, int], tuple[np.ndarray, ...]]
               ) -> tuple[np.ndarray, ...]:
    """Per-sample arrays of the samples ``half .. n - half - 1`` of a long log, built a
    piece of CHUNK_SAMPLES at a time (:func:`build_regressor`).

    ``rows_of(a, b)`` gives the arrays (first axis: samples ``a + half .. b - half - 1``)
    built from the samples ``a .. b - 1``; each piece is extended by two half windows on
    each side, so the rows kept use only derivative estimates from its interior.
    """
    outs: tuple[np.ndarray, ...] = ()
    for s0 in range(half, n - half, CHUNK_SAMPLES):
        s1 = min(s0 + CHUNK_SAMPLES, n - half)
        a, b = max(0, s0 - 2 * half), min(n, s1 + 2 * half)
        pieces = rows_of(a, b)
        if not outs:
            outs = tuple(np.empty((n - 2 * half, *p.shape[1:])) for p in pieces)
        for out, piece in zip(outs, pieces, strict=True):
            out[s0 - half: s1 - half] = piece[s0 - a - half: s1 - a - half]
    return outs


def stribeck_column(theta: np.ndarray, dt: float, geometry: RobotParams,
                    window: int | None = None, fine: int = 8) -> np.ndarray:
    """The ``fs`` column of :func:`build_regressor`'s rows for ``geometry.w_s``, alone.

    ``w_s`` enters the rows only there, so the rows of another Stribeck speed are those of
    any with this column put in: the ``w_s`` profile and the Stribeck model's rows
    (docs/design.md §6.9) filter only the Stribeck function of the wheel speeds, which is
    half the friction filtering and none of the rest. Built in the pieces of
    :func:`build_regressor`, with the same arithmetic (equal to its column).

    Parameters
    ----------
    theta : ndarray, shape (N, 4)
        Cumulative encoder angles [rad].
    dt : float
        Sampling step [s].
    geometry : RobotParams
        Supplies ``r``, ``a``, ``w_eps`` and ``w_s``.
    window : int, optional
        SG window (samples), as for :func:`build_regressor`.
    fine : int
        As for :func:`build_regressor`.

    Returns
    -------
    ndarray, shape (3n,)
        The column, rows as those of :func:`build_regressor`.
    """
    window = window or sg_window(dt)
    n, half = len(theta), window // 2
    if n <= CHUNK_SAMPLES + 4 * half:
        return _stribeck_rows(theta, dt, geometry, window, fine).reshape(-1)
    (col,) = _in_pieces(n, half, lambda a, b: (
        _stribeck_rows(theta[a:b], dt, geometry, window, fine),))
    return col.reshape(-1)


def _friction_filtered(w: np.ndarray, dt: float, geometry: RobotParams, window: int,
                       fine: int, which: slice) -> np.ndarray:
    """The functions ``which`` selects of
    :meth:`plant_fmu.reference.Friction.feedforward_basis` of the SG wheel speeds ``w``
    (N, 4), linearly interpolated on a grid ``fine`` times finer than the log and filtered
    by the acceleration kernel g: (N - 2 half, 4, the functions selected)."""
    half = window // 2
    count = len(w) - 2 * half
    g = acceleration_kernel(window, dt)
    frac = np.arange(fine) / fine
    wf = (w[:-1, None, :] + (w[1:] - w[:-1])[:, None, :] * frac[None, :, None])
    wf = np.concatenate([wf.reshape(-1, 4), w[-1:]])
    # the friction regressors are diagonal in the wheels: filter their two functions of w_i
    basis = Friction.feedforward_basis(wf, geometry.w_eps, geometry.w_s)[..., which]
    offsets = np.arange(-half * fine, half * fine + 1) / fine
    g_f = np.interp(offsets, np.arange(-half, half + 1), g) * (dt / fine)
    return _windows(basis, g_f, count, fine)


def _stribeck_rows(theta: np.ndarray, dt: float, geometry: RobotParams, window: int,
                   fine: int) -> np.ndarray:
    """The ``fs`` column of :func:`_rows` (N - 2 half, 3)."""
    kin = wheel_kinematics(np.asarray(theta, dtype=float), dt, geometry, window)
    fb = _friction_filtered(kin.w, dt, geometry, window, fine, slice(1, 2))
    col = np.einsum("ik,cij->ckj", wheel_matrix(0.0, geometry.a), fb)[..., 0] / geometry.r
    col[:, 2] /= geometry.a
    return col


def _rows(theta: np.ndarray, tau: np.ndarray, dt: float, geometry: RobotParams,
          window: int | None = None, fine: int = 8,
          fw: np.ndarray | None = None, hold: str = "zoh") -> Regressor:
    """The body-frame rows of docs/design.md §6 at every sample a full window from the ends.

    Consistent filtering: the SG second derivative of the encoder angles is exactly the
    acceleration smoothed by the kernel g of
    :func:`identification.derivatives.acceleration_kernel`. Every other term is filtered
    with the same g, so the rows stay exact where the motion is not polynomial over a window
    (Coulomb friction flips the acceleration at each wheel reversal; torques change every
    step), which a point-wise evaluation would turn into a bias of several per cent:

    * torques: integrated exactly against g (g is linear per step) as the input hold's
      polynomial on each step (:mod:`identification.holds`: held, linear or cubic);
    * viscous term: ``int g w = -int g' theta``, from the encoder angles (trapezoid);
    * centripetal term ``vphi x u``: trapezoid-exact for linear interpolation of SG speeds;
    * Coulomb terms ``tanh(w_i / w_eps)``: on a grid ``fine`` times finer than the log, with
      the SG speeds interpolated linearly, so reversals between samples are resolved.

    Parameters
    ----------
    theta : ndarray, shape (N, 4)
        Cumulative encoder angles [rad].
    tau : ndarray, shape (N, 4)
        Torques [N m] at the samples.
    dt : float
        Sampling step [s].
    geometry : RobotParams
        Supplies ``r``, ``a`` and ``w_eps``.
    window : int, optional
        SG window (samples); default :func:`~identification.derivatives.sg_window` of
        ``dt``.
    fine : int
        The Coulomb terms are evaluated on a grid ``fine`` times finer than the log.
    fw : ndarray, shape (N,), optional
        Yaw-rate disturbance [rad/s] if the log has one
        (:func:`~identification.derivatives.yaw_drift`): the body then turns at
        ``phidot = vphi + fw``, so the world acceleration of the m column is
        ``udot + phidot S u`` and the Jw column gains ``fw S u`` (``S u = [-u_y, u_x]``).
    hold : str
        How the torques act between samples (:data:`identification.data.INPUT_HOLDS`):
        ``zoh`` held on ``[t_k, t_k+1)``, ``foh`` linear between samples, ``cubic`` the
        cubic through the four nearest samples.

    Returns
    -------
    Regressor
        Three rows per sample ``window // 2 .. N - 1 - window // 2``.

    Raises
    ------
    ValueError
        If the log has no more samples than the window.
    """
    theta = np.asarray(theta, dtype=float)
    tau = np.asarray(tau, dtype=float)
    window = window or sg_window(dt)
    kin = wheel_kinematics(theta, dt, geometry, window)
    n, half = len(theta), window // 2
    count = n - 2 * half
    samples = np.arange(half, n - half)
    r, a = geometry.r, geometry.a
    f0 = wheel_matrix(0.0, a)                      # F(phi) = F0 R(phi)^T
    g = acceleration_kernel(window, dt)
    gp = np.concatenate([[0.0], g, [0.0]])
    w_smooth = dt / 6.0 * (gp[:-2] + 4.0 * gp[1:-1] + gp[2:])     # for sampled smooth terms
    w_theta = 0.5 * (gp[:-2] - gp[2:])                               # int g w from theta

    acc = kin.udot[samples]                                          # = int g udot
    u = kin.u
    su = np.column_stack([-u[:, 1], u[:, 0]])                        # S u
    fw_s = np.zeros(n) if fw is None else np.asarray(fw, dtype=float)
    cen = _windows((u[:, 2] + fw_s)[:, None] * su, w_smooth, count)   # (count, 2)
    cen_w = _windows(fw_s[:, None] * su, w_smooth, count)
    visc = _windows(theta, w_theta, count)                  # (count, 4): int g w
    # int g tau, exactly for the hold's polynomial on each step (g is linear on a step)
    poly = step_polynomials(tau, hold)                      # (n - 1, K, 4)
    w_tau = dt * step_integrals(g[:-1], g[1:], poly.shape[1])        # (K, window - 1)
    tq = sum(_windows(poly[:, p], w_tau[p], count) for p in range(poly.shape[1]))
    fb = _friction_filtered(kin.w, dt, geometry, window, fine, slice(0, 2))  # (count, 4, 2)
    coul = np.concatenate([fb[..., :1] * np.eye(4), fb[..., 1:]], axis=-1)    # (count, 4, K)

    A = np.zeros((count, 3, len(PARAM_NAMES)))
    A[:, 0, 0] = acc[:, 0] + cen[:, 0]
    A[:, 1, 0] = acc[:, 1] + cen[:, 1]
    A[:, 2, 1] = acc[:, 2]
    A[:, 0, 2] = 4.0 / r**2 * (acc[:, 0] + cen_w[:, 0])
    A[:, 1, 2] = 4.0 / r**2 * (acc[:, 1] + cen_w[:, 1])
    A[:, 2, 2] = 4.0 * a**2 / r**2 * acc[:, 2]
    A[:, :, 3] = visc @ f0 / r
    A[:, :, N_INERTIAL:] = np.einsum("ik,cij->ckj", f0, coul) / r
    b = tq @ f0 / r
    A[:, 2, :] /= a                                # yaw rows in N like the others
    b[:, 2] /= a
    return Regressor(A=A.reshape(3 * count, len(PARAM_NAMES)), b=b.reshape(3 * count),
                     samples=samples)


@dataclass
class LinearEstimate:
    """Result of :func:`fit_linear` (all arrays in PARAM_NAMES order).

    Attributes
    ----------
    values : ndarray, shape (8,)
        Estimates (held and fixed parameters at their held value).
    cov : ndarray, shape (8, 8)
        Covariance (zero rows/columns for held and fixed ones).
    ci95 : ndarray, shape (8, 2)
        95 % intervals ``values +- 1.96 sd``.
    estimated : ndarray of bool, shape (8,)
        Which were fitted.
    identifiable : ndarray of bool, shape (8,)
        The verdict per parameter.
    reasons : dict of str to str
        Why a parameter is fixed, held or not identifiable, by name.
    vif : ndarray, shape (8,)
        Variance inflation factors of the fitted columns (nan for the others).
    condition_number : float
        Condition number of the scaled regressor.
    sigma : tuple of float
        Residual standard deviation of the translation and (yaw / a) rows [N].
    rows : int
        Number of regression rows (three per sample).
    held : dict of str to float
        Parameters held at their default for the fit (not excited or nearly dependent).
    confounded : dict of str to str
        Fitted parameter -> the held parameter it is confounded with.
    """

    values: np.ndarray
    cov: np.ndarray
    ci95: np.ndarray
    estimated: np.ndarray
    identifiable: np.ndarray
    reasons: dict[str, str]
    vif: np.ndarray
    condition_number: float
    sigma: tuple[float, float]
    rows: int
    held: dict[str, float] = field(default_factory=dict)
    confounded: dict[str, str] = field(default_factory=dict)

    def uncertain(self) -> list[str]:
        """Estimated parameters flagged only because their interval is wider than the value.

        Returns
        -------
        list of str
            Their names, in PARAM_NAMES order.
        """
        return [n for j, n in enumerate(PARAM_NAMES) if self.estimated[j]
                and not self.identifiable[j] and n not in self.confounded]

    def as_dict(self) -> dict[str, float]:
        """Estimates by name.

        Returns
        -------
        dict of str to float
            ``values`` keyed by PARAM_NAMES.
        """
        return {n: float(v) for n, v in zip(PARAM_NAMES, self.values, strict=True)}


def collinearity(As: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Condition number, VIFs and the weakest right singular vector of unit-norm columns.

    Parameters
    ----------
    As : ndarray, shape (rows, p)
        Regressor with columns scaled to unit norm.

    Returns
    -------
    cond : float
        Ratio of the largest to the smallest singular value (inf when rank deficient).
    vif : ndarray, shape (p,)
        Uncentred variance inflation factor of each column.
    weak : ndarray, shape (p,)
        Right singular vector of the smallest singular value.
    """
    _, s, vt = np.linalg.svd(_factor(As), full_matrices=False)
    with np.errstate(divide="ignore"):
        inv_s2 = np.where(s > 0, 1.0 / s**2, np.inf)
    vif = (vt.T**2) @ inv_s2
    cond = float(s[0] / s[-1]) if s[-1] > 0 else float("inf")
    return cond, vif, vt[-1]


def hac_covariance(scores: np.ndarray, gram: np.ndarray, lag: int) -> np.ndarray:
    """Newey-West covariance of LS coefficients from per-sample scores (Bartlett lag).

    Parameters
    ----------
    scores : ndarray, shape (n, p)
        Per sample, ``As_t^T e_t`` summed over the rows of the sample (regressor As,
        residuals e at the solution).
    gram : ndarray, shape (p, p)
        ``As^T As``.
    lag : int
        Bartlett lag in samples.

    Returns
    -------
    ndarray, shape (p, p)
        Sandwich covariance, with the small-sample factor ``n / (n - p)``.
    """
    n, p = scores.shape
    g = scores
    meat = g.T @ g
    for lag_k in range(1, min(lag, n - 1) + 1):
        gamma = g[lag_k:].T @ g[:-lag_k]
        meat += (1.0 - lag_k / (lag + 1.0)) * (gamma + gamma.T)
    bread = np.linalg.pinv(gram)
    return bread @ meat @ bread * n / max(n - p, 1)


ROW_BLOCK = 200_000
"""Rows per block of the triangular factorizations (bounds their working memory)."""


def _factor(M: np.ndarray, rows: np.ndarray | None = None,
            last: np.ndarray | None = None) -> np.ndarray:
    """The triangular factor R of ``M[rows] = Q R``, computed ROW_BLOCK rows at a time.

    R has the singular values and right singular vectors of ``M[rows]``, its column norms
    and ``||M[rows] x|| = ||R x||`` for every x: the fits below work on it, so they cost one
    pass over the rows (linear in the log's length, with bounded working memory).

    Parameters
    ----------
    M : ndarray, shape (n, k)
        The matrix.
    rows : ndarray of bool, shape (n,), optional
        The rows used (default: all).
    last : ndarray, shape (n,), optional
        A column appended to M (block by block, so ``[M last]`` is never formed whole).

    Returns
    -------
    ndarray, shape (k, k) (or (n, k) with n <= k rows)
        R (k counts ``last``).
    """
    r = np.zeros((0, M.shape[1] + (last is not None)))
    for i in range(0, len(M), ROW_BLOCK):
        blk = M[i: i + ROW_BLOCK]
        if last is not None:
            blk = np.column_stack([blk, last[i: i + ROW_BLOCK]])
        if rows is not None:
            blk = blk[rows[i: i + ROW_BLOCK]]
        blk = np.vstack([r, blk])
        r = np.linalg.qr(blk, mode="r") if blk.shape[0] > blk.shape[1] else blk
    return r


def _solve(r: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """``argmin ||As z - b||, z >= 0`` from ``r`` with ``||r [x; -1]|| = ||Aw x - b||`` (a
    factor of ``[Aw b]``), ``As = Aw / scale``."""
    p = len(scale)
    return lsq_linear(r[:, :p] / scale, r[:, p], bounds=(0.0, np.inf), method="bvls",
                      tol=1e-12).x


def fit_linear(reg: Regressor, *, fixed: Mapping[str, float] | None = None,
               base: RobotParams | None = None, source: str = "log",
               lag: int = 15) -> LinearEstimate:
    """Bounded, weighted, scaled least squares on ``reg`` (see the module docstring).

    Parameters
    ----------
    reg : Regressor
        The rows of :func:`build_regressor`.
    fixed : mapping of str to float, optional
        Parameters held at known values (moved to the left-hand side).
    base : RobotParams, optional
        Default values for parameters that cannot be estimated (docs/design.md §2.1 by
        default).
    source : str
        Name of the log, for the messages.
    lag : int
        Newey-West lag in samples (the SG window).

    Returns
    -------
    LinearEstimate
        Estimates, covariance, intervals and verdicts.

    Raises
    ------
    IdentificationError
        When the log does not excite the robot at all or no parameter can be estimated.
    """
    base = base or RobotParams()
    fixed = dict(fixed or {})
    defaults = default_values(base)
    A, b = reg.A, reg.b
    n_rows = len(b)
    bnorm = float(np.linalg.norm(b))
    if not np.isfinite(bnorm) or bnorm == 0.0:
        raise IdentificationError(
            f"{source}: no excitation: the torques produce no generalized force "
            "((1/r) F^T tau = 0; only the [1, 1, -1, -1] component, which moves nothing)")
    values = defaults.copy()
    estimated = np.ones(len(PARAM_NAMES), dtype=bool)
    reasons: dict[str, str] = {}
    held: dict[str, float] = {}
    for name, val in fixed.items():
        j = PARAM_NAMES.index(name)
        values[j] = val
        estimated[j] = False
        reasons[name] = "fixed at a known value"
    confounded: dict[int, str] = {}
    colnorm = np.sqrt(np.einsum("ij,ij->j", A, A))        # (no n x p temporaries)
    for j in np.flatnonzero(estimated):
        if colnorm[j] * max(defaults[j], 1e-12) < EXCITATION_MIN * bnorm:
            estimated[j] = False
            held[PARAM_NAMES[j]] = defaults[j]
            reasons[PARAM_NAMES[j]] = (f"not excited by this log (its column is zero); held "
                                       f"at the default {defaults[j]:g} for the fit")
    if not estimated.any():
        raise IdentificationError(f"{source}: no excitation: no parameter appears in the data")
    row_kind = np.tile([0, 0, 1], n_rows // 3)
    weights = np.ones(n_rows)
    # [A b] of each row type as a small factor: every weighted fit on columns of A and a
    # right-hand side b - A x_held below is a product of these (docs/design.md §6.10)
    factors = [_factor(A, row_kind == k, b) for k in (0, 1)]
    row_weights = (1.0, 1.0)
    ab_cols = A.shape[1] + 1

    def weighted(cols: np.ndarray, rhs_of: np.ndarray | None = None) -> np.ndarray:
        """A factor of ``W A[:, cols]`` (and of ``W (b - A x)`` last, x = ``rhs_of`` where
        not estimated): ``||factor z|| = ||W [A[:, cols] rhs] z||``."""
        t = np.zeros((ab_cols, len(cols) + (rhs_of is not None)))
        t[cols, np.arange(len(cols))] = 1.0
        if rhs_of is not None:
            t[:-1, -1] = np.where(estimated, 0.0, -rhs_of)
            t[-1, -1] = 1.0
        return np.vstack([w * f for w, f in zip(row_weights, factors, strict=True)]) @ t
    cond = 1.0
    sol = np.zeros(len(PARAM_NAMES))
    for _pass in range(2):
        # hold nearly dependent columns one at a time until every VIF is acceptable: of
        # the columns in the weakest direction, the one first in HOLD_ORDER
        while True:
            idx = np.flatnonzero(estimated)
            rw = weighted(idx)
            scale = np.linalg.norm(rw, axis=0)
            cond, v, weak = collinearity(rw / scale)
            if v.max() <= VIF_MAX or len(idx) == 1:
                break
            involved = {PARAM_NAMES[idx[i]] for i in
                        np.flatnonzero(np.abs(weak) >= 0.1 * np.abs(weak).max())}
            name = next(n for n in HOLD_ORDER if n in involved)
            j = PARAM_NAMES.index(name)
            rest = idx[idx != j]
            rr = weighted(rest)
            _, v_rest, _ = collinearity(rr / np.linalg.norm(rr, axis=0))
            before = dict(zip(idx, v, strict=True))
            partners = [PARAM_NAMES[k] for k, vk in zip(rest, v_rest, strict=True)
                        if before[k] > VIF_MAX >= vk]
            estimated[j] = False
            held[name] = defaults[j]
            with_ = ", ".join(partners) if partners else "the other columns"
            reasons[name] = (f"column nearly dependent on {with_} (VIF {before[j]:.3g}); "
                             f"held at the default {defaults[j]:g} for the fit")
            for p in partners:
                confounded.setdefault(PARAM_NAMES.index(p), name)
        idx = np.flatnonzero(estimated)
        rhs = b - A @ np.where(estimated, 0.0, values)
        r = weighted(idx, values)
        scale = np.linalg.norm(r[:, :-1], axis=0)
        solve_weights = weights            # the row weights of this solve (As below)
        rs = r[:, :-1] / scale                 # a factor of As
        gram = rs.T @ rs
        z = _solve(r, scale)
        sol = np.zeros(len(PARAM_NAMES))
        sol[idx] = z / scale
        e = rhs - A @ sol
        sig_t = float(np.sqrt(np.mean(e[row_kind == 0] ** 2)))
        sig_r = float(np.sqrt(np.mean(e[row_kind == 1] ** 2)))
        # a row type fitted (almost) exactly, e.g. the yaw rows of a log without rotation,
        # must not swamp the other: weights differ by at most a factor 10
        floor = max(0.1 * max(sig_t, sig_r), 1e-12 * bnorm / np.sqrt(n_rows))
        row_weights = (1.0 / max(sig_t, floor), 1.0 / max(sig_r, floor))
        weights = np.where(row_kind == 0, *row_weights)
    vif = np.full(len(PARAM_NAMES), np.nan)
    vif[idx] = v
    values[idx] = sol[idx]
    ew = (rhs - A @ sol) * weights
    # scores of As = W A[:, idx] / scale (W the weights of the solve) without forming As
    scores = np.einsum("nkp,nk->np", A.reshape(-1, 3, A.shape[1]),
                       (ew * solve_weights).reshape(-1, 3))[:, idx] / scale
    cov_z = hac_covariance(scores, gram, lag)
    cov = np.zeros((len(PARAM_NAMES),) * 2)
    cov[np.ix_(idx, idx)] = cov_z / np.outer(scale, scale)
    half = Z95 * np.sqrt(np.clip(np.diag(cov), 0.0, None))
    ci95 = np.column_stack([values - half, values + half])
    identifiable = estimated.copy()
    for j in idx:
        name = PARAM_NAMES[j]
        if j in confounded:
            identifiable[j] = False
            reasons[name] = (f"identified only in combination with {confounded[j]} (held at "
                             f"its default); the value assumes that default")
        elif half[j] > abs(values[j]):
            identifiable[j] = False
            reasons[name] = (f"95 % interval +-{half[j]:.3g} is wider than the value "
                             f"{values[j]:.3g}")
    for name in fixed:
        identifiable[PARAM_NAMES.index(name)] = True
    return LinearEstimate(values=values, cov=cov, ci95=ci95, estimated=estimated,
                          identifiable=identifiable, reasons=reasons, vif=vif,
                          condition_number=cond, sigma=(sig_t, sig_r), rows=n_rows, held=held,
                          confounded={PARAM_NAMES[j]: confounded[j] for j in idx
                                      if j in confounded})
