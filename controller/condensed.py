"""The MPC's QP as CVXPY compiled it, condensed onto the inputs and slacks, solved by DAQP.

The QP (17)-(18) is written once, in CVXPY (:class:`controller.mpc.MPC`). CVXPY compiles a
DPP problem into an affine map from the parameter vector ``theta`` to the data of

    min 1/2 z' P z + q(theta)' z + d(theta)   s.t.  A(theta) z + b(theta) in {0}^neq x R+^m

over its variable vector ``z`` (the problem's variables and the auxiliary ones of its
canonicalization). :class:`CondensedQP` takes that map once (docs/design.md §4.2a) and, per
solve, only evaluates it and condenses it with numpy: the auxiliary variables are eliminated
once, at construction (their defining equalities do not depend on ``theta``), the states per
solve (their equalities, the dynamics (15), do), which leaves a dense QP in the kept
variables ``k`` (inputs and slacks) for DAQP's ``daqp.solve``:

    min 1/2 k' Hc k + fc' k   s.t.  lower <= k <= upper (simple bounds),
                                    blower <= Ac k <= bupper.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import cvxpy as cp
import daqp
import numpy as np
import scipy.sparse as sp
from scipy.linalg.lapack import dtrtrs

DAQP_INF = 1e30
"""DAQP's infinite bound."""

REDUCED_COST_TOL = 1e-9
"""Relative tolerance on the reduced costs of the fixed slacks (see ``CondensedQP._daqp``)."""

DAQP_EXIT_FLAGS = {
    2: "soft optimal", -1: "infeasible", -2: "cycling", -3: "unbounded",
    -4: "iteration limit", -5: "nonconvex", -6: "initial working set overdetermined",
}
"""DAQP's exit flags other than 1 (optimal), by its documentation."""


@dataclass
class CondensedSolution:
    """One DAQP solve mapped back to the CVXPY variables.

    flag: DAQP's exit flag (1: optimal); solve_ms: wall time of ``daqp.solve`` [ms];
    values: variable id -> value (CVXPY's shape), None unless ``flag == 1``; cost: the
    problem's objective value at that point.
    """

    flag: int
    solve_ms: float
    values: dict[int, np.ndarray] | None = None
    cost: float | None = None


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
        as many of those equality rows as it has entries, with an invertible block.
    kept : list of cvxpy.Variable
        The variables DAQP solves for (inputs, slacks). Every other variable must be fixed
        by parameter-independent equalities.

    Raises
    ------
    ValueError
        The compiled problem does not have that structure (a programming error).
    """

    def __init__(self, problem: cp.Problem, parameters: list[cp.Parameter],
                 states: cp.Variable, kept: list[cp.Variable]) -> None:
        data, _, _ = problem.get_problem_data(cp.CLARABEL, enforce_dpp=True)
        prog = data["param_prob"]
        dims = prog.cone_dims
        if dims.exp or dims.soc or dims.psd or dims.p3d:
            raise ValueError("CondensedQP: only equality and nonnegative cones are supported")
        nz, nrows, neq = prog.x.size, prog.constr_size, dims.zero
        self._nth = prog.total_param_size + 1
        self._slots = [(prog.param_id_to_col[p.id], p) for p in parameters]
        self._order = np.argsort([col for col, _ in self._slots])  # CVXPY's layout
        starts = np.cumsum([0] + [self._slots[i][1].size for i in self._order])
        if (starts[-1] != prog.total_param_size
                or [self._slots[i][0] for i in self._order] != list(starts[:-1])):
            raise ValueError("CondensedQP: parameters must be all of the problem's")
        self._one = np.ones(1)

        def cols(var: cp.Variable) -> np.ndarray:
            start = prog.var_id_to_col[var.id]
            return np.arange(start, start + var.size)

        ix = cols(states)
        ik = np.concatenate([cols(v) for v in kept])
        ia = np.setdiff1d(np.arange(nz), np.concatenate([ix, ik]))
        offsets = np.cumsum([0] + [v.size for v in kept])
        self._layout = [(v.id, v.shape, slice(offsets[i], offsets[i + 1]))
                        for i, v in enumerate(kept)]
        self._states = (states.id, states.shape)
        nx, nk = ix.size, ik.size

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
        tensor_q = sp.csr_array(prog.q)  # [q; d], (nz + 1) x theta

        eq_rows = np.arange(neq)
        aux_rows = eq_rows[(constant[:neq][:, ia] != 0).any(axis=1) | varies[:neq][:, ia].any(1)]
        state_rows = np.setdiff1d(eq_rows, aux_rows)
        ineq_rows = np.arange(neq, nrows)
        if (aux_rows.size != ia.size or state_rows.size != nx
                or varies[aux_rows][:, :nz].any() or varies[ineq_rows][:, :nz].any()):
            raise ValueError("CondensedQP: unexpected structure of the compiled problem")

        def b_map(rows: np.ndarray) -> sp.csr_array:
            """theta -> b[rows] (including the constant column)."""
            return sp.csr_array(tensor_a[rows + nz * nrows])

        # auxiliary variables: A_aa z_a + A_aw w + b_a = 0 -> z_a = Ta w + Sa theta, with
        # w = (states, kept) in that order
        iw = np.concatenate([ix, ik])
        inv_aa = np.linalg.inv(constant[np.ix_(aux_rows, ia)])
        ta = -inv_aa @ constant[np.ix_(aux_rows, iw)]
        sa = -inv_aa @ b_map(aux_rows).toarray()
        # z = J w + Jt theta
        J = np.zeros((nz, nx + nk))
        J[iw, np.arange(nx + nk)] = 1.0
        J[ia] = ta
        Jt = np.zeros((nz, self._nth))
        Jt[ia] = sa
        q_map = tensor_q.toarray()  # (nz + 1) x theta: objective q and constant d
        pw = J.T @ P @ J
        self._pxx, self._pxk = pw[:nx, :nx], pw[:nx, nx:]
        self._pkx, self._pkk = pw[nx:, :nx], pw[nx:, nx:]
        self._pw = pw
        qw = J.T @ (P @ Jt + q_map[:nz])  # theta -> gradient in w at w = 0
        # objective at w = 0: theta' cost_quad theta + cost_lin theta
        self._cost_quad = 0.5 * Jt.T @ P @ Jt + q_map[:nz].T @ Jt
        cost_lin = q_map[nz]

        # inequalities A z + b >= 0, i.e. -A z <= b: in w, Cw w <= cw(theta)
        a_in = constant[np.ix_(ineq_rows, np.arange(nz))]
        cw = -a_in @ J
        rhs_in = b_map(ineq_rows).toarray() + a_in @ Jt
        on_x = (cw[:, :nx] != 0).any(axis=1)
        single = (~on_x) & ((cw[:, nx:] != 0).sum(axis=1) == 1)
        self._general = np.flatnonzero(~single)
        bound_rows = np.flatnonzero(single)
        var = np.argmax(cw[bound_rows, nx:] != 0, axis=1)
        coef = cw[bound_rows, nx + var]
        self._upper = (var[coef > 0], bound_rows[coef > 0], coef[coef > 0])
        self._lower = (var[coef < 0], bound_rows[coef < 0], coef[coef < 0])
        self._cx = np.ascontiguousarray(cw[self._general, :nx])
        self._ck = np.ascontiguousarray(cw[self._general, nx:])

        # state equalities: A_s(theta) w + b_s(theta) = 0; the theta-dependent entries.
        # Their block on the states is lower triangular in CVXPY's order (x_{j+1} after x_j).
        rows_s = state_rows
        entries = varies[rows_s][:, iw]
        pattern = (constant[np.ix_(rows_s, ix)] != 0) | varies[np.ix_(rows_s, ix)]
        if (np.triu(pattern, 1).any() or varies[rows_s, ix].any()
                or not constant[rows_s, ix].all()):
            raise ValueError("CondensedQP: the state equalities are not lower triangular "
                             "with a constant diagonal")
        r, c = np.nonzero(entries)
        moving_s = sp.csr_array(moving[iw[c] * nrows + rows_s[r]])
        if np.any(np.diff(moving_s.indptr) != 1):
            raise ValueError("CondensedQP: each parameter-dependent entry of the state "
                             "equalities must be one parameter entry times a constant")
        # entry = constant + coefficient * theta[column]
        self._as_const = constant[np.ix_(rows_s, iw)]
        self._as_flat = r * iw.size + c
        self._as_base = self._as_const.ravel()[self._as_flat]
        self._as_coef, self._as_col = moving_s.data, moving_s.indices
        # every affine map of theta in one sparse matrix: [b_s; cw rhs; qw; cost_lin]
        self._affine = sp.csr_array(np.vstack([b_map(rows_s).toarray(), rhs_in, qw,
                                               cost_lin[None, :]]))
        self._n = (nx, nk, ineq_rows.size)
        # kept variables with a linear cost only (the slacks), if they come last: their
        # Hessian block is zero
        linear = ~pw[nx:].any(axis=1) & ~pw[:, nx:].any(axis=0)
        nq = nk - int(linear[::-1].cumprod().sum())  # the trailing linear ones
        self._quadratic, self._linear = slice(0, nq), slice(nq, nk)

        # the maps must reproduce CVXPY's own data at the current values (at a random w)
        th = self.theta()
        P_ref, q_ref, d_ref, A_ref, b_ref = prog.apply_parameters(quad_obj=True)
        w = np.random.default_rng(0).standard_normal(nx + nk)
        z = J @ w + Jt @ th
        res = A_ref @ z + b_ref
        P_ref = P_ref.toarray()
        checks = (
            np.allclose(q_map @ th, np.append(q_ref, d_ref)),
            np.allclose(z @ P @ z, z @ (np.triu(P_ref) + np.triu(P_ref, 1).T) @ z),
            np.allclose(res[aux_rows], 0.0),
            np.allclose(res[state_rows], self._state_matrix(th) @ w + b_map(rows_s) @ th),
            np.allclose(-res[ineq_rows], cw @ w - rhs_in @ th),
        )
        if not all(checks):
            raise ValueError(f"CondensedQP: the extracted maps do not match CVXPY's data "
                             f"{checks}")

    def theta(self, values: list[np.ndarray] | None = None) -> np.ndarray:
        """The parameter vector (CVXPY's layout, column-major, 1 appended).

        Parameters
        ----------
        values : list of numpy.ndarray, optional
            One value per parameter, in the order of ``parameters``, each of the
            parameter's shape; default the parameters' current values.
        """
        if values is None:
            values = [p.value for _, p in self._slots]
        parts = [np.ravel(values[i], order="F") for i in self._order]
        parts.append(self._one)
        return np.concatenate(parts)

    def _daqp(self, hc: np.ndarray, fc: np.ndarray, ac: np.ndarray, upper: np.ndarray,
              lower: np.ndarray, bu_gen: np.ndarray,
              settings: dict) -> tuple[np.ndarray, int, float]:
        """DAQP on ``min 1/2 k' hc k + fc' k``, ``lower <= k <= upper``, ``ac k <= bu_gen``.

        The linear-cost variables (slacks) make ``hc`` singular, which DAQP handles by
        proximal iterations that stop short of the exact optimum (by ~1e-6). So first the
        QP with them fixed at their lower bounds (slack 0) is solved, strictly convex, to
        DAQP's exact active-set optimum; it is the optimum of the whole QP when the reduced
        costs of the fixed variables, ``fc + hc k + ac' lambda``, are >= 0 (KKT with the
        bounds' multipliers; for the soft bounds of eq. 18: the exact L1 penalty exceeds the
        multipliers). Otherwise the whole QP is solved (proximal). Returns ``(k, flag,
        solve_ms)``, ``solve_ms`` the wall time of the ``daqp.solve`` calls [ms].
        """
        lin, quad = self._linear, self._quadratic
        gen_lower = np.full(bu_gen.size, -DAQP_INF)
        if lin.start < lin.stop and np.all(lower[lin] > -DAQP_INF):
            k = np.zeros(fc.size)
            k[lin] = lower[lin]
            a_q = np.ascontiguousarray(ac[:, quad])
            h_q = np.ascontiguousarray(hc[quad, quad])
            f_q = fc[quad] + hc[quad, lin] @ k[lin]
            bu_q = np.concatenate([upper[quad], bu_gen - ac[:, lin] @ k[lin]])
            bl_q = np.concatenate([lower[quad], gen_lower])
            t0 = time.perf_counter()
            kq, _, flag, info = daqp.solve(h_q, f_q, a_q, bu_q, bl_q, **settings)
            elapsed = time.perf_counter() - t0
            if flag == 1:
                k[quad] = kq
                reduced = fc[lin] + hc[lin] @ k + ac[:, lin].T @ info["lam"][quad.stop:]
                if np.all(reduced >= -REDUCED_COST_TOL * max(1.0, np.abs(fc[lin]).max())):
                    return k, 1, elapsed * 1e3
        else:
            elapsed = 0.0
        h, a = np.ascontiguousarray(hc), np.ascontiguousarray(ac)
        bu, bl = np.concatenate([upper, bu_gen]), np.concatenate([lower, gen_lower])
        t0 = time.perf_counter()
        k, _, flag, _ = daqp.solve(h, fc, a, bu, bl, **settings)
        return k, int(flag), (elapsed + time.perf_counter() - t0) * 1e3

    def _state_matrix(self, th: np.ndarray) -> np.ndarray:
        """``[A_sx | A_sk]`` of the state equalities at ``theta``."""
        a_s = self._as_const.copy()
        a_s.flat[self._as_flat] = self._as_base + self._as_coef * th[self._as_col]
        return a_s

    def solve(self, values: list[np.ndarray], **settings: float) -> CondensedSolution:
        """Solve for the given parameter values, without touching the CVXPY parameters.

        Parameters
        ----------
        values : list of numpy.ndarray
            One value per parameter, in the order of ``parameters`` (see :meth:`theta`).
        **settings : float
            DAQP settings (``primal_tol``, ``iter_limit``, ...).

        Returns
        -------
        CondensedSolution
            With the variables' values and the cost when DAQP reports optimal (flag 1).
        """
        nx, nk, nin = self._n
        th = self.theta(values)
        aff = self._affine @ th
        b_s, rhs, qw = aff[:nx], aff[nx:nx + nin], aff[nx + nin:-1]
        # states: A_sx x + A_sk k + b_s = 0 -> x = gam k + g (A_sx lower triangular)
        a_s = self._state_matrix(th)
        sol, _ = dtrtrs(a_s[:, :nx], np.column_stack([-a_s[:, nx:], -b_s]), lower=1)
        gam, g = sol[:, :nk], sol[:, nk]
        pxg = self._pxx @ gam + self._pxk
        hc = self._pkk + gam.T @ pxg + self._pkx @ gam
        fc = gam.T @ (self._pxx @ g + qw[:nx]) + self._pkx @ g + qw[nx:]
        ac = self._cx @ gam + self._ck
        bu_gen = rhs[self._general] - self._cx @ g
        upper = np.full(nk, DAQP_INF)
        lower = np.full(nk, -DAQP_INF)
        var, rows, coef = self._upper
        np.minimum.at(upper, var, rhs[rows] / coef)
        var, rows, coef = self._lower
        np.maximum.at(lower, var, rhs[rows] / coef)
        k, flag, solve_ms = self._daqp(hc, fc, ac, upper, lower, bu_gen, settings)
        if flag != 1:
            return CondensedSolution(flag=int(flag), solve_ms=solve_ms)
        x = gam @ k + g
        w = np.concatenate([x, k])
        cost = 0.5 * w @ self._pw @ w + qw @ w + th @ self._cost_quad @ th + aff[-1]
        values = {vid: k[s].reshape(shape, order="F") for vid, shape, s in self._layout}
        values[self._states[0]] = x.reshape(self._states[1], order="F")
        return CondensedSolution(flag=1, solve_ms=solve_ms, values=values, cost=float(cost))
