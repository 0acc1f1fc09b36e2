"""The MPC's QP as CVXPY compiled it, condensed onto the inputs and slacks, solved by DAQP.

The QP (17)-(18) is written once, in CVXPY (:class:`controller.mpc.MPC`). CVXPY compiles a
DPP problem into an affine map from the parameter vector ``theta`` to the data of

    min 1/2 z' P z + q(theta)' z + d(theta)   s.t.  A(theta) z + b(theta) in {0}^neq x R+^m

over its variable vector ``z`` (the problem's variables and the auxiliary ones of its
canonicalization). :class:`CondensedQP` takes that map once (docs/design.md §4.2a): the
auxiliary variables are eliminated at construction (their defining equalities do not depend
on ``theta``), which leaves the QP in ``w = (x, k)``, the states ``x`` and the kept variables
``k`` (inputs and slacks). Per solve it only evaluates the map and condenses it, in the C
kernel ``controller/condense.c`` (sparse loops over the constant matrices stored at
construction, into preallocated buffers): the state equalities (the dynamics (15)) give
``x = Gamma k + g``, and DAQP's ``daqp.solve`` gets the dense QP

    min 1/2 k' Hc k + fc' k   s.t.  lower <= k <= upper (simple bounds),
                                    Ac k <= bupper (the other inequalities).
"""

from __future__ import annotations

import ctypes
import functools
import time
from dataclasses import dataclass, field

import cvxpy as cp
import daqp
import numpy as np
import scipy.sparse as sp

from controller.kernel import Kernel, load_kernel

DAQP_INF = 1e30
"""DAQP's infinite bound."""

REDUCED_COST_TOL = 1e-9
"""Relative tolerance on the reduced costs of the fixed slacks (see
``CondensedQP.solve_written``; tested in ``condense.c``'s ``mwmr_accept``)."""

KERNEL_CHECK_TOL = 1e-9
"""Largest relative difference between the kernel's QP and CVXPY's data accepted at
construction (``CondensedQP.kernel_errors``; measured <= 5e-16)."""

DAQP_EXIT_FLAGS = {
    2: "soft optimal", -1: "infeasible", -2: "cycling", -3: "unbounded",
    -4: "iteration limit", -5: "nonconvex", -6: "initial working set overdetermined",
}
"""DAQP's exit flags other than 1 (optimal), by its documentation."""


@dataclass
class CondensedSolution:
    """One DAQP solve mapped back to the CVXPY variables.

    flag: DAQP's exit flag (1: optimal); solve_ms: wall time of the ``daqp.solve`` calls
    [ms]; w: the solution ``(x, k)`` (states, then the kept variables; each variable's
    entries column-major, see ``CondensedQP.slice_of``), None unless ``flag == 1``; cost:
    the problem's objective value at that point; finite: all of ``w`` and the cost are
    finite; max_slack: the largest of the kept variables with a linear cost only, or 0 when
    none is positive; layout: variable id, shape and slice of ``w`` per variable.
    """

    flag: int
    solve_ms: float
    w: np.ndarray | None = None
    cost: float | None = None
    finite: bool = False
    max_slack: float = 0.0
    layout: list[tuple[int, tuple[int, ...], slice]] = field(default_factory=list)

    @property
    def values(self) -> dict[int, np.ndarray] | None:
        """Variable id -> value (CVXPY's shape), None unless ``flag == 1``."""
        if self.w is None:
            return None
        return {vid: self.w[s].reshape(shape, order="F") for vid, shape, s in self.layout}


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

    Attributes
    ----------
    theta : numpy.ndarray
        The parameter vector the kernel reads (CVXPY's layout, each parameter column-major,
        a trailing 1).
    views : list of numpy.ndarray
        One writable view per parameter (its shape, in the order of ``parameters``) into
        ``theta``: :meth:`solve_written` solves for the values written there.

    Raises
    ------
    ValueError
        The compiled problem does not have that structure (a programming error).
    plant_fmu.build.BuildError
        The kernel could not be compiled (:func:`controller.kernel.load_kernel`).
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
        self.theta = np.zeros(nth)
        self.theta[-1] = 1.0
        self.views = [np.empty(0)] * len(slots)
        for i, start in zip(order, starts[:-1], strict=True):
            p = slots[i][1]
            self.views[i] = self.theta[start:start + p.size].reshape(p.shape, order="F")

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

        # x = Gamma k_d + g from D^-1 A_s: x = N x + R (k_d; 1) with N = I - D^-1 A_sx
        # strictly lower triangular and R = -D^-1 [A_sk,d | b_s], by forward substitution
        # (the kernel). Each entry of [N | R_k]: base + coef * theta[tix] (coef 0 when
        # constant); R's last column, the offset g_rhs, is an affine map of theta.
        scale = -1.0 / diag
        system = scale[:, None] * const_s[:, :nx + nd]
        system[np.arange(nx), np.arange(nx)] = 0.0
        coef = np.zeros_like(system)
        tix = np.full(system.shape, nth - 1)
        coef[r, c], tix[r, c] = scale[r] * moving_s.data, moving_s.indices
        s_pattern = (system != 0) | (coef != 0)
        sr, sc = np.nonzero(s_pattern)
        map_g = scale[:, None] * b_map(state_rows)
        # J2 = [[Gamma, g], [E, 0], [0, k_lin], [0, 1]]: (w; 1) = J2 (k_d; 1) with the slacks
        # fixed at k_lin; its pattern (Gamma's from the system's, row after row) bounds the
        # kernel's loops: per row, the span of its input columns (Gamma's rows: u_0..u_{j-1})
        j2_pattern = np.zeros((nw + 1, nd + 1), dtype=bool)
        j2_pattern[:nx, nd] = True
        for i in range(nx):
            j2_pattern[i, :nd] |= s_pattern[i, nx:]
            j2_pattern[i] |= j2_pattern[np.flatnonzero(s_pattern[i, :nx])].any(axis=0)
        j2_pattern[np.arange(nx, nx + nd), np.arange(nd)] = True
        j2_pattern[nx + nd:, nd] = True
        j2 = np.zeros((nw + 1, nd + 1))
        j2[np.arange(nx, nx + nd), np.arange(nd)] = 1.0
        j2[nw, nd] = 1.0

        # simple bounds (rows on one kept variable): per variable, the tightest of its rows,
        # each row scaled to k_i <= rhs / coef (or >=); in slots (slot j: the j-th row of
        # every variable, DAQP_INF where it has fewer)
        var = np.argmax(cw[:, nx:] != 0, axis=1)
        coef_k = cw[np.arange(cw.shape[0]), nx + var]

        def slots(sign: float) -> np.ndarray:
            rows = [np.flatnonzero(single & (var == i) & (sign * coef_k > 0)) for i in range(nk)]
            out = np.zeros((max(1, max(len(x) for x in rows)), nk, nth))
            out[:, :, -1] = sign * DAQP_INF
            for i, ri in enumerate(rows):
                out[:len(ri), i] = rhs_map[ri] / coef_k[ri, None]
            return out

        upper_map, lower_map = slots(1.0), slots(-1.0)
        # the slacks have lower bounds to be fixed at (else the whole QP is solved)
        self._fixed_slacks = nd < nk and bool((lower_map[:, nd:, -1] > -DAQP_INF).any(0).all())
        nu, nl, ngen = upper_map.shape[0] * nk, lower_map.shape[0] * nk, general.size
        map_b = np.vstack([upper_map.reshape(nu, nth), lower_map.reshape(nl, nth),
                           rhs_map[general], cost_lin[None, :]])
        cg = cw[general]  # the general rows, on w
        cq_i, cq_j = np.nonzero(cost_quad)

        # the kernel's struct: sizes, the constant matrices (CSR), the buffers
        self._n = (nx, nd, nk)
        self._keep: list[np.ndarray] = []  # every array the struct points to
        kern = Kernel(nx=nx, nd=nd, nk=nk, ngen=ngen, nup=nu, nlow=nl,
                      ncq=cq_i.size, reduced_tol=REDUCED_COST_TOL)

        def point(name: str, array: np.ndarray) -> np.ndarray:
            """Set field ``name`` to ``array``'s address; keep it alive; return it."""
            self._keep.append(array)
            setattr(kern, name, array.ctypes.data)
            return array

        def csr(prefix: str, matrix: np.ndarray) -> None:
            m = sp.csr_array(matrix)
            point(f"{prefix}_ptr", m.indptr.astype(np.int32))
            point(f"{prefix}_col", m.indices.astype(np.int32))
            point(f"{prefix}_val", m.data.astype(float))

        for prefix, matrix in (("b", map_b), ("g", map_g), ("q", qw_map), ("p", pw),
                               ("c", cg)):
            csr(prefix, matrix)
        point("s_ptr", np.concatenate([[0], np.cumsum(s_pattern.sum(axis=1))]).astype(np.int32))
        point("s_col", sc.astype(np.int32))
        point("s_tix", tix[sr, sc].astype(np.int32))
        point("s_base", system[sr, sc].copy())
        point("s_coef", coef[sr, sc].copy())
        inputs = j2_pattern[:, :nd]
        j_lo = np.where(inputs.any(axis=1), inputs.argmax(axis=1), 0)
        point("j_lo", j_lo.astype(np.int32))
        point("j_hi", np.where(inputs.any(axis=1), nd - inputs[:, ::-1].argmax(axis=1),
                               0).astype(np.int32))
        point("cq_i", cq_i.astype(np.int32))
        point("cq_j", cq_j.astype(np.int32))
        point("cq_v", cost_quad[cq_i, cq_j].copy())
        point("theta", self.theta)
        point("b", np.zeros(map_b.shape[0]))
        point("g_rhs", np.zeros(nx))
        point("qw", np.zeros(nw))
        self._j2 = point("j2", j2)
        # DAQP's data of the fixed-slack QP and of the whole QP (simple bounds first), its
        # solutions, the result
        self._hq = point("hq", np.zeros((nd, nd)))
        self._fq = point("fq", np.zeros(nd))
        self._aq = point("aq", np.zeros((ngen, nd)))
        self._bu = point("bu", np.zeros(nd + ngen))
        self._bl = point("bl", np.full(nd + ngen, -DAQP_INF))
        self._k = point("k", np.zeros(nd))
        self._lam = point("lam", np.zeros(nd + ngen))
        self._hc = point("hc", np.zeros((nk, nk)))
        self._fc = point("fc", np.zeros(nk))
        self._ac = point("ac", np.zeros((ngen, nk)))
        self._buw = point("buw", np.zeros(nk + ngen))
        self._blw = point("blw", np.full(nk + ngen, -DAQP_INF))
        self._kw = point("kw", np.zeros(nk))
        point("reduced", np.zeros(max(1, nk - nd)))
        self._w = point("w", np.zeros(nw))
        self._out = point("out", np.zeros(3))
        self._struct = kern
        self._lib = load_kernel()
        address = ctypes.addressof(kern)
        self._condense, self._accept, self._whole, self._whole_back = (
            functools.partial(getattr(self._lib, name), address)
            for name in ("mwmr_condense", "mwmr_accept", "mwmr_whole", "mwmr_whole_back"))

        # the maps must reproduce CVXPY's own data at the current values (at a random w)
        for view, p in zip(self.views, parameters, strict=True):
            view[...] = p.value
        th = self.theta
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
        # and the kernel's condensed QP must be CVXPY's, at random parameter values
        self._reference = (prog, parameters, J, Jt, state_rows, ineq_rows[general],
                           upper_map, lower_map)
        rng = np.random.default_rng(1)
        errors = self.kernel_errors([rng.standard_normal(p.shape) for p in parameters])
        if max(errors.values()) > KERNEL_CHECK_TOL:
            raise ValueError(f"CondensedQP: the kernel's condensed QP does not match CVXPY's "
                             f"data: {errors}")

    def __reduce__(self) -> tuple:
        """Pickled as its construction: the kernel and its buffers are rebuilt."""
        return (CondensedQP, self._args)

    def kernel_errors(self, values: list[np.ndarray]) -> dict[str, float]:
        """Largest relative differences between the kernel's condensed QPs and CVXPY's own
        data (``apply_parameters``) at the given parameter values, at random points.

        The fixed-slack QP and the whole QP, each at a random point ``k`` (slacks >= 0) mapped
        back by the kernel to ``w``: the dynamics' residual of CVXPY's equalities at ``w``;
        CVXPY's objective at ``w`` against the kernel's cost and against the condensed
        quadratic (Hessian, gradient) relative to its value at ``k = 0``; the Hessian against
        its transpose; CVXPY's general
        inequality rows against the condensed rows; the bounds against the slot maps.

        Parameters
        ----------
        values : list of numpy.ndarray
            One value per parameter (as for :meth:`solve`).

        Returns
        -------
        dict of str to float
            Per quantity, the largest difference over ``max(1, the largest magnitude)``.
        """
        prog, parameters, J, Jt, state_rows, general_rows, upper_map, lower_map = (
            self._reference)
        nx, nd, nk = self._n
        for view, value in zip(self.views, values, strict=True):
            view[...] = value
        th = self.theta
        P, q, d, A, b = prog.apply_parameters(
            {p.id: np.array(view) for p, view in zip(parameters, self.views, strict=True)},
            quad_obj=True)
        P = P.toarray()
        P = np.triu(P) + np.triu(P, 1).T  # CVXPY may store the upper triangle only

        def at(kw: np.ndarray) -> tuple[float, float, np.ndarray, float]:
            """The kernel's cost at kw; CVXPY's objective, rows and largest |z| there."""
            self._kw[:] = kw
            self._whole_back()
            z = J @ self._w + Jt @ th
            return self._out[0], 0.5 * z @ P @ z + q @ z + d, A @ z + b, np.abs(z).max()

        def rel(a: np.ndarray, b: np.ndarray) -> float:
            a, b = np.atleast_1d(a), np.atleast_1d(b)
            return float(np.abs(a - b).max() / max(1.0, np.abs(a).max(), np.abs(b).max()))

        rng = np.random.default_rng(2)
        self._condense()
        self._whole()
        k_lin = self._j2[nx + nd:nx + nk, nd]
        errors: dict[str, float] = {}
        for name, kw, hess, grad, rows, rhs in (
                ("fixed", np.concatenate([rng.standard_normal(nd), k_lin]), self._hq,
                 self._fq, self._aq, self._bu[nd:]),
                ("whole", np.concatenate([rng.standard_normal(nd), rng.random(nk - nd)]),
                 self._hc, self._fc, self._ac, self._buw[nk:])):
            free = kw[:nd] if name == "fixed" else kw
            cost, objective, res, size = at(kw)
            objective0 = at(kw * (np.arange(nk) >= free.size))[1]
            errors[f"{name} dynamics"] = np.abs(res[state_rows]).max() / max(1.0, size)
            errors[f"{name} cost"] = rel(cost, objective)
            errors[f"{name} Hessian, gradient"] = rel(
                0.5 * free @ hess @ free + grad @ free, objective - objective0)
            # the quadratic form sees only hess + hess', DAQP factors hess itself
            errors[f"{name} Hessian symmetry"] = rel(hess, hess.T)
            errors[f"{name} general rows"] = rel(rows @ free - rhs, -res[general_rows])
        upper, lower = upper_map @ th, lower_map @ th
        errors["bounds"] = max(rel(self._bu[:nd], upper.min(0)[:nd]),
                               rel(self._bl[:nd], lower.max(0)[:nd]),
                               rel(self._buw[:nk], upper.min(0)), rel(self._blw[:nk], lower.max(0)))
        return errors

    def slice_of(self, var: cp.Variable) -> slice:
        """Where ``var`` (the states or a kept variable) is in a solution's ``w``, its entries
        column-major (so a 2-D variable read row-major from there is its transpose)."""
        return next(s for vid, _, s in self._layout if vid == var.id)

    def solve(self, values: list[np.ndarray], **settings: float) -> CondensedSolution:
        """Write the parameter values into :attr:`views`, then :meth:`solve_written`.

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
            As :meth:`solve_written`.
        """
        for view, value in zip(self.views, values, strict=True):
            view[...] = value
        return self.solve_written(**settings)

    def solve_written(self, **settings: float) -> CondensedSolution:
        """Solve for the parameter values in :attr:`views`, without touching the CVXPY
        parameters.

        The slacks (linear cost) make the Hessian singular, which DAQP handles by proximal
        iterations that stop short of the exact optimum (by ~1e-6). So first the QP with
        them fixed at their lower bounds (slack 0) is solved, strictly convex, to DAQP's
        exact active-set optimum; it is the optimum of the whole QP when the reduced costs
        of the fixed variables, ``fc + Ac' lambda`` (their Hessian rows are zero), are >= 0
        (KKT with the bounds' multipliers; for the soft bounds of eq. 18: the exact L1
        penalty exceeds the multipliers). Otherwise the whole QP is solved (proximal). The
        arithmetic around ``daqp.solve`` is the kernel's (``controller/condense.c``).

        Parameters
        ----------
        **settings : float
            DAQP settings (``primal_tol``, ``iter_limit``, ...).

        Returns
        -------
        CondensedSolution
            With the solution and the cost when DAQP reports optimal (flag 1).
        """
        self._condense()
        elapsed = 0.0
        if self._fixed_slacks:
            t0 = time.perf_counter()
            k, _, flag, info = daqp.solve(self._hq, self._fq, self._aq, self._bu, self._bl,
                                          **settings)
            elapsed = time.perf_counter() - t0
            if flag == 1:
                self._k[:] = k
                self._lam[:] = info["lam"]
                if self._accept():
                    return self._solution(1, elapsed)
        self._whole()
        t0 = time.perf_counter()
        k, _, flag, _ = daqp.solve(self._hc, self._fc, self._ac, self._buw, self._blw,
                                   **settings)
        elapsed += time.perf_counter() - t0
        if flag == 1:
            self._kw[:] = k
            self._whole_back()
        return self._solution(int(flag), elapsed)

    def _solution(self, flag: int, seconds: float) -> CondensedSolution:
        """The kernel's result ``w`` as the variables' values, with the cost."""
        if flag != 1:
            return CondensedSolution(flag=flag, solve_ms=seconds * 1e3)
        return CondensedSolution(flag=1, solve_ms=seconds * 1e3, w=self._w.copy(),
                                 cost=float(self._out[0]), finite=bool(self._out[1]),
                                 max_slack=float(self._out[2]), layout=self._layout)
