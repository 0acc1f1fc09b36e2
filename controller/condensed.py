"""The MPC's QP as CVXPY compiled it, condensed onto the inputs and slacks, solved by DAQP.

The QP (17)-(18) is written once, in CVXPY (:class:`controller.mpc.MPC`). CVXPY compiles a
DPP problem into an affine map from the parameter vector ``theta`` to the data of

    min 1/2 z' P z + q(theta)' z + d(theta)   s.t.  A(theta) z + b(theta) in {0}^neq x R+^m

over its variable vector ``z`` (the problem's variables and the auxiliary ones of its
canonicalization). :class:`CondensedQP` takes that map once (docs/design.md §4.2a): the
auxiliary variables are eliminated at construction (their defining equalities do not depend
on ``theta``), which leaves the QP in ``w = (x, k)``, the states ``x`` and the kept variables
``k`` (inputs and slacks). Per solve it only evaluates the map and condenses it, with a fixed
sequence of numpy products into preallocated buffers: the state equalities (the dynamics
(15)) give ``x = Gamma k + g``, and DAQP's ``daqp.solve`` gets the dense QP

    min 1/2 k' Hc k + fc' k   s.t.  lower <= k <= upper (simple bounds),
                                    Ac k <= bupper (the other inequalities).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import cvxpy as cp
import daqp
import numpy as np
import scipy.sparse as sp

DAQP_INF = 1e30
"""DAQP's infinite bound."""

REDUCED_COST_TOL = 1e-9
"""Relative tolerance on the reduced costs of the fixed slacks (see ``CondensedQP.solve``)."""

DAQP_EXIT_FLAGS = {
    2: "soft optimal", -1: "infeasible", -2: "cycling", -3: "unbounded",
    -4: "iteration limit", -5: "nonconvex", -6: "initial working set overdetermined",
}
"""DAQP's exit flags other than 1 (optimal), by its documentation."""


@dataclass
class CondensedSolution:
    """One DAQP solve mapped back to the CVXPY variables.

    flag: DAQP's exit flag (1: optimal); solve_ms: wall time of the ``daqp.solve`` calls
    [ms]; values: variable id -> value (CVXPY's shape), None unless ``flag == 1``; cost: the
    problem's objective value at that point; finite: all values and the cost are finite.
    """

    flag: int
    solve_ms: float
    values: dict[int, np.ndarray] | None = None
    cost: float | None = None
    finite: bool = False


class CondensedQP:
    """The compiled QP of a DPP problem in the form DAQP solves (module docstring).

    Parameters
    ----------
    problem : cvxpy.Problem
        A DPP quadratic program whose cones are equalities and nonnegative orthants only.
    parameters : list of cvxpy.Parameter
        All of its parameters.
    states : cvxpy.Variable
        The variable fixed by the parameter-dependent equalities (the predicted states):
        as many of those equality rows as it has entries, with a lower triangular block
        and a constant diagonal.
    kept : list of cvxpy.Variable
        The variables DAQP solves for: first those that drive the states or have a
        quadratic cost (inputs), then those with a linear cost only (slacks). Every other
        variable must be fixed by parameter-independent equalities.

    Raises
    ------
    ValueError
        The compiled problem does not have that structure (a programming error).
    """

    def __init__(self, problem: cp.Problem, parameters: list[cp.Parameter],
                 states: cp.Variable, kept: list[cp.Variable]) -> None:
        self._args = (problem, parameters, states, kept)
        data, _, _ = problem.get_problem_data(cp.CLARABEL, enforce_dpp=True)
        prog = data["param_prob"]
        dims = prog.cone_dims
        if dims.exp or dims.soc or dims.psd or dims.p3d:
            raise ValueError("CondensedQP: only equality and nonnegative cones are supported")
        nz, nrows, neq = prog.x.size, prog.constr_size, dims.zero
        nth = prog.total_param_size + 1
        slots = [(prog.param_id_to_col[p.id], p) for p in parameters]
        order = np.argsort([col for col, _ in slots])  # CVXPY's layout
        starts = np.cumsum([0] + [slots[i][1].size for i in order])
        if (starts[-1] != prog.total_param_size
                or [slots[i][0] for i in order] != list(starts[:-1])):
            raise ValueError("CondensedQP: parameters must be all of the problem's")
        # theta, 1 appended; each parameter's value is written into its view (column-major)
        self._theta = np.zeros(nth)
        self._theta[-1] = 1.0
        self._views = [np.empty(0)] * len(slots)
        for i, start in zip(order, starts[:-1], strict=True):
            p = slots[i][1]
            self._views[i] = self._theta[start:start + p.size].reshape(p.shape, order="F")

        def cols(var: cp.Variable) -> np.ndarray:
            start = prog.var_id_to_col[var.id]
            return np.arange(start, start + var.size)

        ix = cols(states)
        ik = np.concatenate([cols(v) for v in kept])
        ia = np.setdiff1d(np.arange(nz), np.concatenate([ix, ik]))
        nx, nk = ix.size, ik.size
        nw = nx + nk
        offsets = nx + np.cumsum([0] + [v.size for v in kept])
        self._layout = [(v.id, v.shape, slice(offsets[i], offsets[i + 1]))
                        for i, v in enumerate(kept)]
        self._layout.append((states.id, states.shape, slice(0, nx)))

        # [A | b] (nrows x (nz + 1)) as a sparse map of theta; column nz is b
        tensor_a = sp.csr_array(prog.A)
        constant = tensor_a[:, [-1]].toarray().reshape(nz + 1, nrows).T
        moving = sp.csr_array(tensor_a[:, :-1])
        varies = (np.diff(moving.indptr) > 0).reshape(nz + 1, nrows).T  # entry depends on theta
        tensor_p = sp.csc_array(prog.P)
        if tensor_p[:, :-1].nnz:
            raise ValueError("CondensedQP: the quadratic cost must not depend on parameters")
        P = tensor_p[:, [-1]].toarray().reshape(nz, nz, order="F")
        if not np.any(np.tril(P, -1)):  # CVXPY may store the upper triangle only
            P = P + np.triu(P, 1).T
        q_map = sp.csr_array(prog.q).toarray()  # (nz + 1) x theta: objective q and constant d

        eq_rows = np.arange(neq)
        aux_rows = eq_rows[(constant[:neq][:, ia] != 0).any(axis=1) | varies[:neq][:, ia].any(1)]
        state_rows = np.setdiff1d(eq_rows, aux_rows)
        ineq_rows = np.arange(neq, nrows)
        if (aux_rows.size != ia.size or state_rows.size != nx
                or varies[aux_rows][:, :nz].any() or varies[ineq_rows][:, :nz].any()):
            raise ValueError("CondensedQP: unexpected structure of the compiled problem")

        def b_map(rows: np.ndarray) -> np.ndarray:
            """theta -> b[rows] (including the constant column), dense."""
            return tensor_a[rows + nz * nrows].toarray()

        # auxiliary variables: A_aa z_a + A_aw w + b_a = 0 -> z_a = Ta w + Sa theta; then
        # z = J w + Jt theta
        iw = np.concatenate([ix, ik])
        inv_aa = np.linalg.inv(constant[np.ix_(aux_rows, ia)])
        J = np.zeros((nz, nw))
        J[iw, np.arange(nw)] = 1.0
        J[ia] = -inv_aa @ constant[np.ix_(aux_rows, iw)]
        Jt = np.zeros((nz, nth))
        Jt[ia] = -inv_aa @ b_map(aux_rows)
        pw = J.T @ P @ J  # Hessian in w
        qw_map = J.T @ (P @ Jt + q_map[:nz])  # theta -> gradient in w at w = 0
        # objective at w = 0: theta' cost_quad theta + cost_lin theta
        cost_quad = 0.5 * Jt.T @ P @ Jt + q_map[:nz].T @ Jt
        self._cost_theta = np.flatnonzero(cost_quad.any(axis=0) | cost_quad.any(axis=1))
        self._cost_quad = cost_quad[np.ix_(self._cost_theta, self._cost_theta)]
        cost_lin = q_map[nz]

        # inequalities A z + b >= 0, i.e. -A z <= b: in w, Cw w <= cw(theta)
        a_in = constant[np.ix_(ineq_rows, np.arange(nz))]
        cw = -a_in @ J
        rhs_map = b_map(ineq_rows) + a_in @ Jt
        single = ~(cw[:, :nx] != 0).any(axis=1) & ((cw[:, nx:] != 0).sum(axis=1) == 1)
        general = np.flatnonzero(~single)

        # state equalities A_s(theta) w + b_s(theta) = 0, lower triangular in the states
        # (CVXPY's order: x_{j+1} after x_j) with a constant diagonal D; each
        # theta-dependent entry is a constant plus one parameter entry times a constant
        const_s = constant[np.ix_(state_rows, iw)]
        entries = varies[state_rows][:, iw]
        pattern = (const_s != 0) | entries
        diag = np.diag(const_s[:, :nx]).copy()
        if (np.triu(pattern[:, :nx], 1).any() or np.diag(entries[:, :nx]).any()
                or not diag.all()):
            raise ValueError("CondensedQP: the state equalities are not lower triangular "
                             "with a constant diagonal")
        r, c = np.nonzero(entries)
        moving_s = sp.csr_array(moving[iw[c] * nrows + state_rows[r]])
        if np.any(np.diff(moving_s.indptr) != 1):
            raise ValueError("CondensedQP: each parameter-dependent entry of the state "
                             "equalities must be one parameter entry times a constant")

        # the kept variables: the leading nd drive the states or have a quadratic cost
        # (inputs), the others have neither (slacks, a linear cost only)
        active = pattern[:, nx:].any(axis=0) | pw[nx:].any(axis=1)
        nd = int(active.sum())
        if not active[:nd].all():
            raise ValueError("CondensedQP: the kept variables must list those that drive "
                             "the states or have a quadratic cost first")
        lin = slice(nx + nd, nw)  # the slacks, in w

        # x = Gamma k + g from D^-1 A_s: x = N x + R [k_d; 1] with N = I - D^-1 A_sx strictly
        # lower triangular and R = -D^-1 [A_sk,d | b_s], by forward substitution in stages:
        # the rows of a stage depend on earlier ones only (x_{j+1} on x_j), so per stage
        # x[rows] = N[rows, cols] x[cols] + R[rows], one product of the stage's columns
        scale = -1.0 / diag
        self._system = np.zeros(nx * nx + nx * (nd + 1))  # N (C order), then R (F order)
        self._N = self._system[:nx * nx].reshape(nx, nx)
        self._R = self._system[nx * nx:].reshape((nx, nd + 1), order="F")
        self._N[:] = scale[:, None] * const_s[:, :nx]
        np.fill_diagonal(self._N, 0.0)
        self._R[:, :nd] = scale[:, None] * const_s[:, nx:nx + nd]
        flat = np.where(c < nx, r * nx + c, nx * nx + (c - nx) * nx + r)
        self._s_index = flat
        self._s_base = scale[r] * const_s[r, c]
        self._s_coef = scale[r] * moving_s.data
        self._s_col = moving_s.indices
        self._s_values = np.empty(flat.size)
        map_g = scale[:, None] * b_map(state_rows)  # theta -> R[:, nd]
        lower_part = pattern[:, :nx] & ~np.eye(nx, dtype=bool)
        stage = np.zeros(nx, dtype=int)
        for i in range(nx):
            stage[i] = 1 + stage[:i][lower_part[i, :i]].max(initial=-1)
        if np.any(np.diff(stage) < 0):
            raise ValueError("CondensedQP: the state equalities are not ordered by stage")
        self._j2 = np.zeros((nw + 1, nd + 1))  # J2 below; its first rows: [Gamma, g]
        self._x = self._j2[:nx]
        first = int((stage == 0).sum())
        self._first = (self._x[:first], self._R[:first])
        self._stages = []  # views (N block, x used, x out, R out) per stage
        for j in range(1, stage.max() + 1):
            rows = np.flatnonzero(stage == j)
            used = np.flatnonzero(lower_part[rows].any(axis=0))
            rs, cs = slice(rows[0], rows[-1] + 1), slice(used[0], used[-1] + 1)
            self._stages.append((self._N[rs, cs], self._x[cs], self._x[rs], self._R[rs]))
        # J2 = [[Gamma, g], [E, 0], [0, k_lin], [0, 1]]: (w; 1) = J2 (k_d; 1) with the slacks
        # fixed at k_lin; Hessian and gradient of the fixed-slack QP: blocks of
        # J2' [[Pw, qw], [qw', 0]] J2
        self._j2[nx:nx + nd, :nd] = np.eye(nd)
        self._j2[nw, nd] = 1.0
        self._pw_aug = np.zeros((nw + 1, nw + 1))
        self._pw_aug[:nw, :nw] = pw
        self._pj = np.empty((nw + 1, nd + 1))
        self._h2 = np.empty((nd + 1, nd + 1))

        # simple bounds (rows on one kept variable): per variable, the tightest of its rows,
        # each row scaled to k_i <= rhs / coef (or >=); in slots (slot j: the j-th row of
        # every variable, DAQP_INF where it has fewer)
        var = np.argmax(cw[:, nx:] != 0, axis=1)
        coef = cw[np.arange(cw.shape[0]), nx + var]

        def slots(sign: float) -> np.ndarray:
            rows = [np.flatnonzero(single & (var == i) & (sign * coef > 0)) for i in range(nk)]
            out = np.zeros((max(1, max(len(x) for x in rows)), nk, nth))
            out[:, :, -1] = sign * DAQP_INF
            for i, ri in enumerate(rows):
                out[:len(ri), i] = rhs_map[ri] / coef[ri, None]
            return out

        upper_map, lower_map = slots(1.0), slots(-1.0)
        # the slacks have lower bounds to be fixed at (else the whole QP is solved)
        self._fixed_slacks = nd < nk and bool((lower_map[:, nd:, -1] > -DAQP_INF).any(0).all())
        nu, nl, ngen = upper_map.shape[0] * nk, lower_map.shape[0] * nk, general.size
        map_b = np.vstack([upper_map.reshape(nu, nth), lower_map.reshape(nl, nth),
                           rhs_map[general], cost_lin[None, :]])
        self._b = np.empty(map_b.shape[0])
        # each affine map reads a few parameters (x0, the reference, ...): their entries of
        # theta, gathered per solve into a buffer
        self._maps = []
        self._qw = self._pw_aug[-1, :-1]  # the gradient's map writes the last row
        for m, out in ((map_b, self._b), (map_g, self._R[:, nd]), (qw_map, self._qw)):
            used = np.flatnonzero(m.any(axis=0))
            self._maps.append((np.ascontiguousarray(m[:, used]), used, np.empty(used.size),
                               out))
        self._upper = self._b[:nu].reshape(-1, nk)
        self._lower = self._b[nu:nu + nl].reshape(-1, nk)
        self._rhs = self._b[nu + nl:nu + nl + ngen]
        self._cg = np.ascontiguousarray(cw[general])  # general rows, on w
        self._ck_lin_t = np.ascontiguousarray(cw[general][:, lin].T)
        # DAQP's data of the fixed-slack QP
        self._hq = np.empty((nd, nd))
        self._fq = np.empty(nd)
        self._aq = np.empty((ngen, nd))
        self._offset = np.empty(ngen)
        self._bu = np.empty(nd + ngen)
        self._bl = np.full(nd + ngen, -DAQP_INF)
        self._kk = np.ones(nd + 1)
        # views of the buffers, taken once
        j2, h2 = self._j2, self._h2
        self._slices = (
            self._pw_aug[:-1, -1], self._lower[:, nd:], j2[nx + nd:-1, nd], h2[:nd, :nd],
            h2[:nd, nd], j2[:-1, :nd], j2[:-1, nd], self._upper[:, :nd], self._bu[:nd],
            self._lower[:, :nd], self._bl[:nd], self._bu[nd:])
        self._qw_lin = self._qw[nx + nd:]
        self._n = (nx, nd, nk)

        # the maps must reproduce CVXPY's own data at the current values (at a random w)
        for view, p in zip(self._views, parameters, strict=True):
            view[...] = p.value
        th = self._theta
        P_ref, q_ref, d_ref, A_ref, b_ref = prog.apply_parameters(quad_obj=True)
        w = np.random.default_rng(0).standard_normal(nw)
        z = J @ w + Jt @ th
        res = A_ref @ z + b_ref
        P_ref = P_ref.toarray()
        a_s = const_s.copy()
        a_s[r, c] += moving_s.data * th[moving_s.indices]
        checks = (
            np.allclose(q_map @ th, np.append(q_ref, d_ref)),
            np.allclose(z @ P @ z, z @ (np.triu(P_ref) + np.triu(P_ref, 1).T) @ z),
            np.allclose(res[aux_rows], 0.0),
            np.allclose(res[state_rows], a_s @ w + b_map(state_rows) @ th),
            np.allclose(-res[ineq_rows], cw @ w - rhs_map @ th),
        )
        if not all(checks):
            raise ValueError(f"CondensedQP: the extracted maps do not match CVXPY's data "
                             f"{checks}")

    def __reduce__(self) -> tuple:
        """Pickled as its construction: its buffers are views of each other."""
        return (CondensedQP, self._args)

    def _condense(self) -> None:
        """Evaluate the maps at ``self._theta`` and condense (docs/design.md §4.2a):
        ``[Gamma, g]`` in ``self._x`` and the fixed-slack QP in ``_hq, _fq, _aq, _bu, _bl``
        (Hessian, gradient, general rows, upper and lower bounds: simple bounds first)."""
        (qw_col, lower_lin, k_lin, hq, fq, j2_kd, j2_one, upper_kd, bu_kd, lower_kd, bl_kd,
         bu_gen) = self._slices
        th = self._theta
        for matrix, used, entries, out in self._maps:
            th.take(used, out=entries)
            np.dot(matrix, entries, out=out)
        qw_col[:] = self._qw
        vals = self._s_values
        th.take(self._s_col, out=vals)
        vals *= self._s_coef
        vals += self._s_base
        self._system[self._s_index] = vals
        np.copyto(*self._first)
        for n_block, x_used, x_out, r_out in self._stages:
            np.matmul(n_block, x_used, out=x_out)
            x_out += r_out
        np.maximum.reduce(lower_lin, axis=0, out=k_lin)  # the slacks at their lower bounds
        np.matmul(self._pw_aug, self._j2, out=self._pj)
        np.matmul(self._j2.T, self._pj, out=self._h2)
        np.copyto(self._hq, hq)
        np.copyto(self._fq, fq)
        np.matmul(self._cg, j2_kd, out=self._aq)
        np.matmul(self._cg, j2_one, out=self._offset)
        np.minimum.reduce(upper_kd, axis=0, out=bu_kd)
        np.maximum.reduce(lower_kd, axis=0, out=bl_kd)
        np.subtract(self._rhs, self._offset, out=bu_gen)

    def solve(self, values: list[np.ndarray], **settings: float) -> CondensedSolution:
        """Solve for the given parameter values, without touching the CVXPY parameters.

        The slacks (linear cost) make the Hessian singular, which DAQP handles by proximal
        iterations that stop short of the exact optimum (by ~1e-6). So first the QP with
        them fixed at their lower bounds (slack 0) is solved, strictly convex, to DAQP's
        exact active-set optimum; it is the optimum of the whole QP when the reduced costs
        of the fixed variables, ``fc + Ac' lambda`` (their Hessian rows are zero), are >= 0
        (KKT with the bounds' multipliers; for the soft bounds of eq. 18: the exact L1
        penalty exceeds the multipliers). Otherwise the whole QP is solved (proximal).

        Parameters
        ----------
        values : list of numpy.ndarray
            One value per parameter, in the order of ``parameters``, each of the
            parameter's shape or broadcastable to it.
        **settings : float
            DAQP settings (``primal_tol``, ``iter_limit``, ...).

        Returns
        -------
        CondensedSolution
            With the variables' values and the cost when DAQP reports optimal (flag 1).
        """
        for view, value in zip(self._views, values, strict=True):
            view[...] = value
        self._condense()
        nd = self._n[1]
        elapsed = 0.0
        if self._fixed_slacks:
            t0 = time.perf_counter()
            k, _, flag, info = daqp.solve(self._hq, self._fq, self._aq, self._bu, self._bl,
                                          **settings)
            elapsed = time.perf_counter() - t0
            if flag == 1:
                qw_lin = self._qw_lin
                reduced = self._ck_lin_t @ info["lam"][nd:] + qw_lin
                if reduced.min() >= -REDUCED_COST_TOL * max(1.0, np.abs(qw_lin).max()):
                    self._kk[:nd] = k
                    return self._solution(self._j2 @ self._kk, 1, elapsed)
        w, flag, solve_ms = self._solve_whole(settings)
        return self._solution(w, flag, elapsed + solve_ms)

    def _solve_whole(self, settings: dict) -> tuple[np.ndarray, int, float]:
        """DAQP on the whole QP, slacks free; returns ``((w; 1), flag, seconds)``."""
        nx, nd, nk = self._n
        ngen = self._rhs.size
        hc = np.zeros((nk, nk))
        hc[:nd, :nd] = self._hq
        fc = np.concatenate([self._fq, self._qw_lin])
        ac = np.hstack([self._aq, self._ck_lin_t.T])
        gen = self._rhs - self._cg[:, :nx] @ self._x[:, nd]
        bu = np.concatenate([self._upper.min(axis=0), gen])
        bl = np.concatenate([self._lower.max(axis=0), np.full(ngen, -DAQP_INF)])
        t0 = time.perf_counter()
        k, _, flag, _ = daqp.solve(hc, fc, ac, bu, bl, **settings)
        elapsed = time.perf_counter() - t0
        x = self._x[:, :nd] @ k[:nd] + self._x[:, nd]
        return np.concatenate([x, k, [1.0]]), int(flag), elapsed

    def _solution(self, w: np.ndarray, flag: int, seconds: float) -> CondensedSolution:
        """The solution ``(w; 1)`` as the variables' values, with the cost."""
        if flag != 1:
            return CondensedSolution(flag=flag, solve_ms=seconds * 1e3)
        th = self._theta[self._cost_theta]
        cost = 0.5 * w @ (self._pw_aug @ w) + th @ (self._cost_quad @ th) + self._b[-1]
        values = {vid: w[s].reshape(shape, order="F") for vid, shape, s in self._layout}
        return CondensedSolution(flag=1, solve_ms=seconds * 1e3, values=values,
                                 cost=float(cost),
                                 finite=bool(np.isfinite(w).all() and np.isfinite(cost)))
