"""Output-error refinement of the linear estimate (DESIGN.md section 6).

The plant (DESIGN.md section 2, the equations of ``plant_fmu/reference.py``) is simulated
with the logged zero-order-hold torques and ``theta = [m, Jz, Jw, D_theta, fc1..fc4]`` is
fitted with ``scipy.optimize.least_squares`` (bounds ``theta >= 0``, started from the
linear estimate) to the measured encoder angles and pose.

What is simulated. The dynamics of the wheel-driven velocity do not depend on the heading,
so they are integrated in the body frame, ``u = R(phi)^T v`` (the same equations as
``reference.velocity_derivative`` multiplied by ``R^T``; a test checks they agree)::

    (m + k) udot_x = g_x + m vphi u_y,   (m + k) udot_y = g_y - m vphi u_x,
    (Jz + k a^2) vphidot = g_phi,         g = (1/r) F0^T (tau - D w - Fc(w)),  k = 4 Jw / r^2

with ``w = F0 u / r``, together with ``s = int u`` (so ``theta - theta_0 = F0 s / r`` and
``phi - phi_0 = s_phi``) and the displacement ``q = int R(s_phi) [u_x, u_y]`` in the frame
of the segment start. Classic RK4 with the substep of the FMU (``h <= h_max = 1 ms``, and
short enough for the stiff smooth-sign friction near ``w = 0``), vectorized with numpy over
segments and over the parameter perturbations of a finite-difference Jacobian.

Segments. Over a long horizon the pose drifts and the fit becomes ill-conditioned and
non-convex, so the fitted part of the log is cut into segments of about ``SEGMENT_S = 2 s``,
each re-initialized: its initial body velocity ``u0`` (3 per segment) is fitted along with
theta (the SG estimate is only the starting value); the angle and position offsets of each
segment are eliminated by projection (variable projection: residuals minus their segment
means; the start heading of a segment, which rotates its displacement, is the mean of
``phi_measured - s_phi``). All segments are simulated at once, which is also what makes the
fit fast.

Residuals and weights. The encoder angles (not SG-differentiated speeds) are fitted: they are
the raw measurement, integrals of the wheel speeds, and their quantization noise is close to
white, so the covariance from the Jacobian is meaningful. Each channel (theta1..4, x, y, phi)
is divided by its noise level, first estimated from the Savitzky-Golay residual, then, after
a first fit, by the channel's own residual RMS, and the fit is repeated (so a pose that
drifts because of an unmodelled disturbance loses weight by itself).

Covariance: ``s^2 (J^T J)^-1`` at the solution (weighted Jacobian over theta and the u0 of
all segments; the theta block is reported), with ``s^2`` the residual variance per degree of
freedom; 95 % intervals ``+-1.96 sd``.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import csr_matrix

from identification.data import IdentData
from identification.derivatives import noise_std, sg, sg_window
from identification.regression import PARAM_NAMES, Z95
from plant_fmu.reference import RobotParams, body_jacobian, wheel_matrix

SEGMENT_S = 2.0
"""Target segment length [s]."""
H_MAX = 1e-3
"""Largest RK4 substep [s] (the FMU's default ``h_max``)."""
RK4_STABLE = 2.5
"""Largest ``h * lambda`` used (RK4 is stable on the real axis up to 2.78)."""
CHANNELS = ("theta1", "theta2", "theta3", "theta4", "x", "y", "phi")


def substeps(dt: float, values: Mapping[str, float], geometry: RobotParams,
             h_max: float = H_MAX, margin: float = 1.25) -> int:
    """RK4 substeps per log step: ``h <= h_max`` and ``h lambda <= RK4_STABLE``.

    lambda bounds the fastest friction mode near ``w = 0``, where the smooth sign has slope
    ``fc / w_eps``: ``(D + fc_max/w_eps) |F0 col|^2 / (r^2 Mq_ii)``, with ``margin`` on the
    friction for parameter changes during the fit.
    """
    r, a = geometry.r, geometry.a
    k = 4.0 * values["Jw"] / r**2
    fcmax = max(values[f"fc{i}"] for i in range(1, 5))
    slope = margin * (values["D_theta"] + fcmax / geometry.w_eps)
    mt = max(values["m"] + k, 1e-9)
    jt = max(values["Jz"] + k * a**2, 1e-12)
    lam = slope / r**2 * max(4.0 / mt, 4.0 * a**2 / jt)
    h = min(h_max, RK4_STABLE / lam)
    return max(1, int(np.ceil(dt / h - 1e-9)))


class BodySimulator:
    """Vectorized RK4 of the body-frame dynamics for a batch of parameter sets and segments.

    State per trajectory (axis 0 of the arrays): ``[u_x, u_y, vphi, s_x, s_y, s_phi, q_x,
    q_y]``; batch axes ``(B, S)``: B parameter sets, S segments.
    """

    def __init__(self, geometry: RobotParams) -> None:
        self.r = geometry.r
        self.a = geometry.a
        self.w_eps = geometry.w_eps
        self.f0_r = wheel_matrix(0.0, geometry.a) / geometry.r          # w = F0 u / r
        self.f0t_r = self.f0_r.T.copy()                                   # g = F0^T Q / r

    def _rates(self, y: np.ndarray, tau: np.ndarray, prm: dict[str, np.ndarray]) -> np.ndarray:
        u = y[0:3]
        shape = u.shape[1:]
        w = (self.f0_r @ u.reshape(3, -1)).reshape((4, *shape))
        q = tau - prm["D"] * w - prm["fc"] * np.tanh(w * (1.0 / self.w_eps))
        g = (self.f0t_r @ q.reshape(4, -1)).reshape((3, *shape))
        out = np.empty_like(y)
        out[0] = (g[0] + prm["m"] * u[2] * u[1]) * prm["imt"]
        out[1] = (g[1] - prm["m"] * u[2] * u[0]) * prm["imt"]
        out[2] = g[2] * prm["ijt"]
        out[3:6] = u
        c, s = np.cos(y[5]), np.sin(y[5])
        out[6] = c * u[0] - s * u[1]
        out[7] = s * u[0] + c * u[1]
        return out

    def params(self, values: np.ndarray) -> dict[str, np.ndarray]:
        """Batch parameter arrays from ``values`` (B, 8) in PARAM_NAMES order."""
        values = np.asarray(values, dtype=float)
        m, jz, jw, d = (values[:, i][:, None] for i in range(4))
        k = 4.0 * jw / self.r**2
        return {"m": m, "D": d[None], "fc": values[:, 4:8].T[:, :, None],
                "imt": 1.0 / np.maximum(m + k, 1e-12),
                "ijt": 1.0 / np.maximum(jz + k * self.a**2, 1e-15)}

    def simulate(self, values: np.ndarray, u0: np.ndarray, tau: np.ndarray, dt: float,
                 n_sub: int) -> np.ndarray:
        """Trajectories at the log samples.

        values: (B, 8) parameter sets; u0: (3, B, S) initial body velocities; tau: (L-1, 4, S)
        torques held on each log step; returns (L, 8, B, S) states (s and q start at 0).
        """
        prm = self.params(values)
        n_steps = tau.shape[0]
        b, s = u0.shape[1], u0.shape[2]
        y = np.zeros((8, b, s))
        y[0:3] = u0
        out = np.empty((n_steps + 1, 8, b, s))
        out[0] = y
        h = dt / n_sub
        for j in range(n_steps):
            tq = tau[j][:, None, :]
            for _ in range(n_sub):
                k1 = self._rates(y, tq, prm)
                k2 = self._rates(y + (0.5 * h) * k1, tq, prm)
                k3 = self._rates(y + (0.5 * h) * k2, tq, prm)
                k4 = self._rates(y + h * k3, tq, prm)
                y = y + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
            out[j + 1] = y
        return out


@dataclass
class OEResult:
    """Output-error estimate (arrays in PARAM_NAMES order).

    values: estimates (fixed/held ones at their value); cov: (8, 8) covariance, zero for
    parameters not fitted; ci95: (8, 2); fitted: which were fitted; sigma: per-channel
    residual RMS (CHANNELS; rad or m); cost: final weighted cost; n_segments, segment_samples,
    n_substeps: the layout; nfev: residual evaluations; success/message from least_squares.
    """

    values: np.ndarray
    cov: np.ndarray
    ci95: np.ndarray
    fitted: np.ndarray
    sigma: dict[str, float]
    cost: float
    n_segments: int
    segment_samples: int
    n_substeps: int
    nfev: int
    success: bool
    message: str
    wall_s: float


class _Problem:
    """Residuals and batched finite-difference Jacobian of the segmented output error."""

    def __init__(self, data: IdentData, geometry: RobotParams, base: np.ndarray,
                 fitted: np.ndarray, seg_len: int, n_seg: int, n_sub: int) -> None:
        self.sim = BodySimulator(geometry)
        self.base = base.copy()
        self.fitted = np.flatnonzero(fitted)
        self.n_p = len(self.fitted)
        self.S, self.L = n_seg, seg_len
        self.dt, self.n_sub = data.dt, n_sub
        idx = np.arange(n_seg)[:, None] * seg_len + np.arange(seg_len)[None, :]   # (S, L)
        self.tau = np.transpose(data.tau[idx[:, :-1]], (1, 2, 0))                 # (L-1, 4, S)
        self.theta = np.transpose(data.theta[idx], (1, 2, 0))                     # (L, 4, S)
        self.pose = np.transpose(data.pose[idx], (1, 2, 0))                       # (L, 3, S)
        self.f0_r = wheel_matrix(0.0, geometry.a) / geometry.r
        self.inv_sigma = np.ones(len(CHANNELS))
        self._cache: tuple[np.ndarray, np.ndarray, csr_matrix] | None = None

    def split(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        values = self.base.copy()
        values[self.fitted] = z[: self.n_p]
        return values, z[self.n_p:].reshape(self.S, 3).T          # u0: (3, S)

    def raw_residuals(self, states: np.ndarray) -> np.ndarray:
        """Unweighted residuals (B, S, L, 7) from states (L, 8, B, S)."""
        th_sim = np.einsum("ij,ljbs->libs", self.f0_r, states[:, 3:6])      # (L, 4, B, S)
        e_th = self.theta[:, :, None, :] - th_sim
        e_th -= e_th.mean(axis=0)
        psi = states[:, 5]                                                 # (L, B, S)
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

    def _steps(self, values: np.ndarray, u0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        hp = 1e-7 * np.maximum(np.abs(values[self.fitted]), self.phys_scale)
        hu = 1e-7 * np.maximum(np.abs(u0), self.u_scale[:, None])
        return hp, hu

    def evaluate(self, z: np.ndarray) -> tuple[np.ndarray, csr_matrix]:
        """Weighted residual vector and sparse Jacobian at z (one batched simulation)."""
        if self._cache is not None and np.array_equal(self._cache[0], z):
            return self._cache[1], self._cache[2]
        values, u0 = self.split(z)
        hp, hu = self._steps(values, u0)
        nb = 1 + self.n_p + 3
        batch = np.repeat(values[None], nb, axis=0)
        for i, j in enumerate(self.fitted):
            batch[1 + i, j] += hp[i]
        u0b = np.repeat(u0[:, None, :], nb, axis=1)                       # (3, B, S)
        for c in range(3):
            u0b[c, 1 + self.n_p + c] += hu[c]
        states = self.sim.simulate(batch, u0b, self.tau, self.dt, self.n_sub)
        e = self.raw_residuals(states) * self.inv_sigma                    # (B, S, L, 7)
        r0 = e[0].reshape(-1)
        n_rows = r0.size
        dense = np.empty((n_rows, self.n_p))
        for i in range(self.n_p):
            dense[:, i] = (e[1 + i].reshape(-1) - r0) / hp[i]
        # u0 of segment s moves only the rows of segment s: one perturbation per component
        # serves all segments at once (block-sparse columns)
        block = self.L * len(CHANNELS)
        blocks = np.stack([(e[1 + self.n_p + c] - e[0]).reshape(self.S, block)
                           / hu[c][:, None] for c in range(3)], axis=-1)     # (S, block, 3)
        rows = np.arange(n_rows)
        cols_u = (self.n_p + 3 * np.repeat(np.arange(self.S), block))[:, None] + np.arange(3)
        data = np.concatenate([dense, blocks.reshape(n_rows, 3)], axis=1).reshape(-1)
        cols = np.concatenate([np.broadcast_to(np.arange(self.n_p), (n_rows, self.n_p)),
                               cols_u], axis=1).reshape(-1)
        jac = csr_matrix((data, (np.repeat(rows, self.n_p + 3), cols)),
                         shape=(n_rows, self.n_p + 3 * self.S))
        self._cache = (z.copy(), r0, jac)
        return r0, jac

    def fun(self, z: np.ndarray) -> np.ndarray:
        return self.evaluate(z)[0]

    def jac(self, z: np.ndarray) -> csr_matrix:
        return self.evaluate(z)[1]


def fit_output_error(data: IdentData, geometry: RobotParams, start: Mapping[str, float],
                     fitted: Sequence[str], *, segment_s: float = SEGMENT_S,
                     h_max: float = H_MAX, max_nfev: int = 40) -> OEResult:
    """Refine ``start`` (all 8 parameters by name) by output error; fit the names in
    ``fitted``, hold the others. See the module docstring for the method."""
    t0 = time.perf_counter()
    values0 = np.array([float(start[n]) for n in PARAM_NAMES])
    fit_mask = np.array([n in fitted for n in PARAM_NAMES])
    seg_len = max(20, int(round(segment_s / data.dt)))
    n_seg = max(1, data.n // seg_len)
    seg_len = data.n // n_seg
    n_sub = substeps(data.dt, dict(zip(PARAM_NAMES, values0, strict=True)), geometry, h_max)
    prob = _Problem(data, geometry, values0, fit_mask, seg_len, n_seg, n_sub)
    window = sg_window(data.dt)
    w_sg = sg(data.theta, data.dt, window, 1)
    u_sg = w_sg @ body_jacobian(geometry.r, geometry.a).T
    u0 = u_sg[np.arange(n_seg) * seg_len]                                  # (S, 3)
    prob.phys_scale = np.maximum(np.abs(values0[prob.fitted]),
                                 np.array([1.0, 0.1, 1e-3, 1e-3, 1e-2, 1e-2, 1e-2, 1e-2])
                                 [prob.fitted])
    prob.u_scale = np.maximum(np.sqrt(np.mean(u_sg**2, axis=0)), 1e-3)
    noise = np.concatenate([noise_std(data.theta, window), noise_std(data.pose, window)])
    prob.inv_sigma = 1.0 / np.maximum(noise, 1e-9)
    z = np.concatenate([values0[prob.fitted], u0.reshape(-1)])
    lb = np.concatenate([np.zeros(prob.n_p), np.full(3 * n_seg, -np.inf)])
    ub = np.full(z.size, np.inf)
    x_scale = np.concatenate([prob.phys_scale, np.tile(prob.u_scale, n_seg)])
    nfev = 0
    sol = None
    for _pass in range(2):
        sol = least_squares(prob.fun, z, jac=prob.jac, bounds=(lb, ub), x_scale=x_scale,
                            method="trf", ftol=1e-10, xtol=1e-10, gtol=1e-10,
                            max_nfev=max_nfev)
        nfev += sol.nfev
        z = sol.x
        values, u0m = prob.split(z)
        states = prob.sim.simulate(values[None], u0m[:, None, :], prob.tau, prob.dt, n_sub)
        raw = prob.raw_residuals(states)[0]                                # (S, L, 7)
        rms = np.sqrt(np.mean(raw**2, axis=(0, 1)))
        rms[4:6] = np.sqrt(np.mean(rms[4:6] ** 2))                          # x, y alike
        prob.inv_sigma = 1.0 / np.maximum(rms, 1e-12)
        prob._cache = None
    r, jac = prob.evaluate(z)
    n_free = jac.shape[1] + n_seg * len(CHANNELS)           # + the projected offsets
    dof = max(r.size - n_free, 1)
    s2 = float(r @ r) / dof
    jtj_inv = np.linalg.pinv((jac.T @ jac).toarray())
    cov_p = s2 * jtj_inv[: prob.n_p, : prob.n_p]
    values, _ = prob.split(z)
    cov = np.zeros((8, 8))
    cov[np.ix_(prob.fitted, prob.fitted)] = cov_p
    half = Z95 * np.sqrt(np.clip(np.diag(cov), 0.0, None))
    return OEResult(values=values, cov=cov,
                    ci95=np.column_stack([values - half, values + half]),
                    fitted=fit_mask, sigma=dict(zip(CHANNELS, map(float, rms), strict=True)),
                    cost=float(sol.cost), n_segments=n_seg, segment_samples=seg_len,
                    n_substeps=n_sub, nfev=nfev, success=bool(sol.success),
                    message=str(sol.message), wall_s=time.perf_counter() - t0)
