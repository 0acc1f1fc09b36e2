"""The LTV MPC of eq. (15)-(18): one CVXPY problem (DPP, compiled once), solved by Clarabel
through CVXPY (the reference) or, with ``solver = "DAQP"``, condensed from CVXPY's compiled
problem and solved by DAQP without CVXPY work per solve (docs/design.md §4.2a).

At each trigger instant ``t_k`` the prediction model of :mod:`controller.model` is linearized
at the measured state and discretized, and the quadratic program

    min   sum_{j=1..Np} ||x_j - r_j||_Q^2 + ||x_Np - r_Np||_P^2
          + sum_{j=0..Np-1} ||Delta u_j||_R^2 + slack_weight * sum(s)             (17)
    s.t.  x_0 = x(t_k),  x_{j+1} = G x_j + H u_j + d                              (15)
          |u_j| <= u_max,  |Delta u_j| <= du_max,  Delta u_0 = u_0 - u_prev      (18)
          |vx_j|, |vy_j| <= v_max + s,  |vphi_j| <= vphi_max + s,  s >= 0  (j = 1..Np)

is solved for ``u_0..u_{Np-1}``. ``G``, ``H``, ``d``, ``x(t_k)``, the reference and
``u_prev`` are ``cvxpy.Parameter`` s entering only as ``parameter @ variable`` or additively,
so the problem is DPP: CVXPY canonicalizes it once (in the constructor) and every later solve
only maps the new parameter values into the cached problem data.

Choices the paper leaves open (docs/design.md §4.2 and §7):

* ``P``: the paper lists ``P = diag(1,...)`` but its cost (17) does not use it; here it is a
  terminal weight added to the stage weight at ``j = Np``.
* ``u_max_i = torque_limit - fc_i`` (floored at :data:`U_MAX_FLOOR`): room for the Coulomb
  friction the feed-forward ``tau = u + Fc_hat(w)`` adds.
* The state bounds of (18) act on the velocities only (the pose is what is tracked) and are
  soft with an exact L1 penalty, so the QP is feasible for any measured state.
* The disturbance estimate enters as the known offset ``d = [T R(phi) f_hat, 0, 0, 0]``
  on the pose (docs/design.md §4.2). The velocity in the state is the *wheel-driven*
  velocity, so the velocity reference is shifted by ``-R(phi) f_hat`` as well (setting
  ``shift_velocity_reference``): otherwise the velocity weights of Q pull against the pose
  weights and leave an offset (tests/test_mpc.py measures both).
"""

from __future__ import annotations

import ctypes
import functools
import math
import time
from dataclasses import dataclass

import cvxpy as cp
import numpy as np

from controller.condensed import DAQP_EXIT_FLAGS, CondensedQP
from controller.kernel import Parameters, load_kernel
from controller.model import N_U, N_X, DiscreteModel, disturbance_offset
from controller.settings import FAST_SOLVER, MPCSettings
from plant_fmu.reference import RobotParams

U_MAX_FLOOR = 1e-6
"""Smallest input bound [N m], for a wheel whose Coulomb friction uses up the torque limit."""

DAQP_PRIMAL_TOL = 1e-9
"""DAQP's primal feasibility tolerance [N m, m/s] on the fast path (its default 1e-6 lets a
constraint outside its active set be violated by that much, moving the inputs by ~1e-6)."""

OK_STATUSES = (cp.OPTIMAL, cp.OPTIMAL_INACCURATE)
"""CVXPY statuses accepted as a usable solution."""


@dataclass
class MPCSolution:
    """Result of one MPC solve.

    ok: a usable optimum was found (status optimal or optimal_inaccurate, all finite);
    status: the CVXPY status (``optimal`` for DAQP's exit flag 1), or the reason of a failure;
    solve_ms: wall time of ``problem.solve``, or of the ``daqp.solve`` calls [ms] (0.0 when
    the solver was not called, e.g. invalid input);
    u: (Np, 4) optimal inputs ``u*(t_k + j | t_k)``, j = 0..Np-1 (``tau = u + Fc_hat``);
    x_pred: (Np + 1, 6) predicted states, ``x_pred[0] = x(t_k)``; cost: optimal value of (17);
    max_slack: largest slack of the soft velocity bounds (0 when they hold); G, H, d: the
    model of this solve, ``x_{j+1} = G x_j + H u_j + d`` (eq. 15), for a continuation law.
    """

    ok: bool
    status: str
    solve_ms: float
    u: np.ndarray | None
    x_pred: np.ndarray | None
    cost: float | None = None
    max_slack: float | None = None
    G: np.ndarray | None = None
    H: np.ndarray | None = None
    d: np.ndarray | None = None


KERNEL_MODELS = {"zoh-closed": 1, "euler": 2}
"""The discretizations the kernel evaluates itself (``model`` in controller/parameters.c)."""


class FastParameters:
    """The MPC's parameter values from its inputs, written into a condensed QP's parameter
    vector by the kernel (``controller/parameters.c``, docs/design.md §4.2a): the inputs are
    copied into buffers, the kernel checks them (all finite), evaluates the model (its
    copies of ``"zoh-closed"`` and ``"euler"``; ``"zoh"``'s ``G``, ``H`` are given by
    :class:`DiscreteModel`), the disturbance offset and the reference shift, and writes
    every parameter into ``theta``.

    Parameters
    ----------
    condensed : CondensedQP
        The QP; its parameters in the order ``G, H, x0, reference, u_prev, d``.
    model : DiscreteModel
        The prediction model of the MPC.
    settings : MPCSettings
        Horizon and ``shift_velocity_reference``.

    Attributes
    ----------
    G, H, d : numpy.ndarray
        (6, 6), (6, 4), (6,): the model and the disturbance offset of the last
        :meth:`write` (buffers, overwritten by the next).
    """

    def __init__(self, condensed: CondensedQP, model: DiscreteModel,
                 settings: MPCSettings) -> None:
        self._args = (condensed, model, settings)
        n = settings.horizon
        self._model = model
        kernel_model = KERNEL_MODELS.get(model.method, 0)
        self._given = kernel_model == 0
        v_xy, gyro, g0, h0, z0 = model.closed_form_constants()
        if model.method == "euler":  # the entries that do not depend on phi0, vphi0
            g0, h0 = model(0.0, 0.0)
        self._x0, self._reference = np.zeros(N_X), np.zeros((n, N_X))
        self._u_prev, self._f_hat = np.zeros(N_U), np.zeros(3)
        self.G, self.H, self.d = np.zeros((N_X, N_X)), np.zeros((N_X, N_U)), np.zeros(N_X)
        self._keep = (np.ascontiguousarray(g0), np.ascontiguousarray(h0),
                      np.ascontiguousarray(z0).view(float), condensed.theta)
        theta = condensed.theta.ctypes.data
        shapes = [(N_X, N_X), (N_X, N_U), (N_X,), (N_X, n), (N_U, 1), (N_X, n)]
        if [view.shape for view in condensed.views] != shapes or not all(
                view.flags.f_contiguous for view in condensed.views):
            raise ValueError(f"FastParameters: expected column-major parameters of shapes "
                             f"{shapes} (G, H, x0, reference, u_prev, d)")
        offsets = [(view.ctypes.data - theta) // view.itemsize for view in condensed.views]
        self._struct = Parameters(
            horizon=n, model=kernel_model, shift=int(settings.shift_velocity_reference),
            has_f=0, T=model.T, v_xy=v_xy, gyro=gyro,
            **{name: a.ctypes.data for name, a in zip(("g0", "h0", "z0", "theta"), self._keep,
                                                      strict=True)},
            **{name: a.ctypes.data for name, a in (
                ("x0", self._x0), ("reference", self._reference), ("u_prev", self._u_prev),
                ("f_hat", self._f_hat), ("G", self.G), ("H", self.H), ("d", self.d))},
            **dict(zip(("off_g", "off_h", "off_x0", "off_ref", "off_u", "off_d"), offsets,
                       strict=True)))
        self._write = functools.partial(load_kernel().mwmr_parameters,
                                        ctypes.addressof(self._struct))

    def __reduce__(self) -> tuple:
        """Pickled as its construction (the kernel's struct holds addresses)."""
        return (FastParameters, self._args)

    def write(self, x0: np.ndarray, reference: np.ndarray, u_prev: np.ndarray,
              f_hat: np.ndarray | None) -> bool:
        """Write the parameters of the QP at these inputs (shapes as :meth:`MPC.solve`).

        Returns
        -------
        bool
            False (nothing written) when an input has a non-finite entry.
        """
        np.copyto(self._x0, x0)
        np.copyto(self._reference, reference)
        np.copyto(self._u_prev, u_prev)
        self._struct.has_f = f_hat is not None
        if f_hat is not None:
            np.copyto(self._f_hat, f_hat)
        if self._given:
            phi, vphi = float(x0[2]), float(x0[5])
            if not (math.isfinite(phi) and math.isfinite(vphi)):
                return False
            G, H = self._model(phi, vphi)
            np.copyto(self.G, G)
            np.copyto(self.H, H)
        return self._write() == 0


class MPC:
    """LTV tracking MPC of eq. (15)-(18) for the Mecanum robot (one QP per trigger).

    The CVXPY problem (attribute ``problem``) is built and canonicalized once; :meth:`solve`
    only sets parameter values. Its CVXPY parameters: ``G`` (6x6), ``H`` (6x4) of eq. (15),
    ``x0`` (6), the reference ``ref`` (6 x Np, column j-1 is r(t_k + j)), ``u_prev`` (4x1)
    and the disturbance offset ``d`` (6 x Np, one column per step).

    Parameters
    ----------
    params : RobotParams
        The controller's model of the robot (prediction model and input bounds).
    settings : MPCSettings, optional
        Horizon, weights, bounds, discretization and solver (the scenario's
        ``[controller]``); the defaults when omitted.
    step : float
        Sampling time T [s] of the discretization.

    Attributes
    ----------
    u_max : numpy.ndarray
        (4,) input bound ``torque_limit - fc_i`` per wheel [N m], floored at
        :data:`U_MAX_FLOOR`.
    problem : cvxpy.Problem
        The compiled QP.
    condensed : CondensedQP or None
        With ``solver = "DAQP"``: the compiled QP condensed onto inputs and slacks
        (:mod:`controller.condensed`); ``solve`` then uses it instead of ``problem.solve``.
    """

    def __init__(self, params: RobotParams, settings: MPCSettings | None = None,
                 step: float = 0.1) -> None:
        self.params = params
        self.settings = settings if settings is not None else MPCSettings()
        self.step = float(step)
        s = self.settings
        n = s.horizon
        #: |u_i| bound per wheel [N m]: the torque limit minus the feed-forward's room
        self.u_max = np.maximum(s.torque_limit - np.asarray(params.fc, dtype=float),
                                U_MAX_FLOOR)

        self._G = cp.Parameter((N_X, N_X), name="G")
        self._H = cp.Parameter((N_X, N_U), name="H")
        self._x0 = cp.Parameter(N_X, name="x0")
        self._ref = cp.Parameter((N_X, n), name="reference")
        self._u_prev = cp.Parameter((N_U, 1), name="u_prev")
        self._d = cp.Parameter((N_X, n), name="disturbance_offset")

        self._X = cp.Variable((N_X, n + 1), name="x")
        self._U = cp.Variable((N_U, n), name="u")
        # s >= 0 as a constraint, not a variable attribute: CVXPY keeps the variable itself
        # in its compiled problem then, which the condensed QP reads (docs/design.md §4.2a)
        self._S = cp.Variable((3, n), name="slack")
        X, U, S = self._X, self._U, self._S

        # Delta u_j = u_j - u_{j-1}, j = 0..Np-1, with u_{-1} = u_prev (eq. 17)
        previous = self._u_prev if n == 1 else cp.hstack([self._u_prev, U[:, :-1]])
        du = U - previous
        sqrt_q = np.tile(np.sqrt(np.asarray(s.Q, dtype=float))[:, None], (1, n))
        sqrt_p = np.sqrt(np.asarray(s.P, dtype=float))
        sqrt_r = np.tile(np.sqrt(np.asarray(s.R, dtype=float))[:, None], (1, n))
        cost = (
            cp.sum_squares(cp.multiply(sqrt_q, X[:, 1:] - self._ref))
            + cp.sum_squares(cp.multiply(sqrt_p, X[:, n] - self._ref[:, n - 1]))
            + cp.sum_squares(cp.multiply(sqrt_r, du))
            + s.slack_weight * cp.sum(S)
        )
        u_max = np.tile(self.u_max[:, None], (1, n))
        v_bound = np.array([[s.v_max], [s.v_max], [s.vphi_max]]) + S
        constraints = [
            X[:, 0] == self._x0,
            X[:, 1:] == self._G @ X[:, :-1] + self._H @ U + self._d,
            U <= u_max,
            U >= -u_max,
            du <= s.du_max,
            du >= -s.du_max,
            X[3:6, 1:] <= v_bound,
            X[3:6, 1:] >= -v_bound,
            S >= 0,
        ]
        self.problem = cp.Problem(cp.Minimize(cost), constraints)
        if not self.problem.is_dpp():
            raise RuntimeError("MPC problem is not DPP; it would be re-canonicalized per solve")
        self._model = DiscreteModel(params, self.step, s.discretization)
        self._params = [self._G, self._H, self._x0, self._ref, self._u_prev, self._d]
        self._compile()
        #: the compiled QP condensed for DAQP, with ``solver = "DAQP"`` (else None)
        self.condensed = (CondensedQP(self.problem, self._params, self._X, [self._U, self._S])
                          if s.solver == FAST_SOLVER else None)
        if self.condensed is not None:
            self._fast = FastParameters(self.condensed, self._model, s)
            self._fast_slices = [self.condensed.slice_of(v) for v in (self._U, self._X)]

    @property
    def horizon(self) -> int:
        """Prediction horizon Np."""
        return self.settings.horizon

    def _compile(self) -> None:
        """Canonicalize once now, so the first trigger does not pay for it.

        Placeholder parameter values are set (a nonzero pattern everywhere). If the solver
        is unknown this is skipped and :meth:`solve` reports the failure instead.
        """
        n = self.settings.horizon
        self._G.value = np.ones((N_X, N_X))
        self._H.value = np.ones((N_X, N_U))
        self._x0.value = np.zeros(N_X)
        self._ref.value = np.zeros((N_X, n))
        self._u_prev.value = np.zeros((N_U, 1))
        self._d.value = np.zeros((N_X, n))
        solver = cp.CLARABEL if self.settings.solver == FAST_SOLVER else self.settings.solver
        try:
            self.problem.get_problem_data(solver, enforce_dpp=True)
        except cp.error.SolverError:
            pass

    @staticmethod
    def _fail(status: str, solve_ms: float = 0.0) -> MPCSolution:
        return MPCSolution(ok=False, status=status, solve_ms=solve_ms, u=None, x_pred=None)

    def _check_shapes(self, x0: np.ndarray, reference: np.ndarray, u_prev: np.ndarray,
                      f_hat: np.ndarray | None) -> None:
        """Raise ``ValueError`` (a programming error) for an input of the wrong shape."""
        n = self.settings.horizon
        if (x0.shape == (N_X,) and reference.shape == (n, N_X) and u_prev.shape == (N_U,)
                and (f_hat is None or f_hat.shape == (3,))):
            return
        for name, value, shape in (("x0", x0, (N_X,)), ("reference", reference, (n, N_X)),
                                   ("u_prev", u_prev, (N_U,)), ("f_hat", f_hat, (3,))):
            if value is not None and value.shape != shape:
                raise ValueError(f"MPC.solve: {name} has shape {value.shape}, expected {shape}")

    def _check_inputs(
        self,
        x0: np.ndarray,
        reference: np.ndarray,
        u_prev: np.ndarray,
        f_hat: np.ndarray | None,
    ) -> str | None:
        """The reason why the inputs are unusable (non-finite), or None; a wrong shape is a
        programming error and raises ``ValueError``. One sum of squares per input when all
        are finite (finite unless an entry is not, or it overflows: then each is checked)."""
        self._check_shapes(x0, reference, u_prev, f_hat)
        total = np.vdot(x0, x0) + np.vdot(reference, reference) + np.vdot(u_prev, u_prev)
        if f_hat is not None:
            total += np.vdot(f_hat, f_hat)
        if math.isfinite(total):
            return None
        for name, value in (("x0", x0), ("reference", reference), ("u_prev", u_prev),
                            ("f_hat", f_hat)):
            if value is not None and not np.isfinite(value).all():
                return f"invalid input: {name} has non-finite entries"
        return None

    def solve(
        self,
        x0: np.ndarray,
        reference: np.ndarray,
        u_prev: np.ndarray,
        f_hat: np.ndarray | None = None,
    ) -> MPCSolution:
        """Solve the QP (17)-(18) at the trigger instant t_k.

        Parameters
        ----------
        x0 : numpy.ndarray
            (6,) measured state ``x(t_k)``.
        reference : numpy.ndarray
            (Np, 6) ``r(t_k + j)``, j = 1..Np (pose and velocity; phi is not wrapped,
            neither here nor in the plant).
        u_prev : numpy.ndarray
            (4,) the input ``u`` applied in the previous step (for ``Delta u_0``).
        f_hat : numpy.ndarray, optional
            (3,) body-frame disturbance estimate held over the horizon; None for zero.

        Returns
        -------
        MPCSolution
            ``ok=False`` with the reason in ``status`` when no usable optimum was found.

        Raises
        ------
        ValueError
            An input of the wrong shape (a programming error).

        Notes
        -----
        The reference velocity is the desired pose rate ``d r_pose / dt``. With
        ``shift_velocity_reference`` (default) the QP tracks the wheel-driven velocity that
        produces it, ``v_ref - R(phi0) f_hat``; pass False if the caller shifts it itself.

        Non-finite inputs, a solver error, a status other
        than optimal / optimal_inaccurate or a non-finite solution gives ``ok=False`` with
        the reason in ``status`` (the controller counts it and falls back, docs/design.md
        §4.5). Anything else is a programming error and raises.
        """
        x0 = np.asarray(x0, dtype=float)
        reference = np.asarray(reference, dtype=float)
        u_prev = np.asarray(u_prev, dtype=float)
        f = None if f_hat is None else np.asarray(f_hat, dtype=float)
        if self.condensed is not None:
            return self._solve_condensed(x0, reference, u_prev, f)
        reason = self._check_inputs(x0, reference, u_prev, f)
        if reason is not None:
            return self._fail(reason)

        s = self.settings
        G, H = self._model(float(x0[2]), float(x0[5]))
        d = disturbance_offset(float(x0[2]), f, self.step)
        # the parameters' values, d broadcast over the horizon
        values = [G, H, x0, self.tracked_reference(reference, d).T, u_prev[:, None],
                  d[:, None]]
        for parameter, value in zip(self._params, values, strict=True):
            parameter.value = np.broadcast_to(value, parameter.shape)

        t0 = time.perf_counter()
        try:
            self.problem.solve(solver=s.solver, warm_start=s.warm_start)
        except cp.error.SolverError as exc:
            return self._fail(f"solver error: {exc}", (time.perf_counter() - t0) * 1e3)
        solve_ms = (time.perf_counter() - t0) * 1e3

        status = str(self.problem.status)
        if status not in OK_STATUSES:
            return self._fail(f"solver status: {status}", solve_ms)
        u = self._U.value
        x_pred = self._X.value
        if u is None or x_pred is None or not (np.all(np.isfinite(u))
                                               and np.all(np.isfinite(x_pred))):
            return self._fail(f"non-finite solution (status {status})", solve_ms)
        slack = self._S.value
        return MPCSolution(
            ok=True,
            status=status,
            solve_ms=solve_ms,
            u=np.array(u.T),
            x_pred=np.array(x_pred.T),
            cost=float(self.problem.value),
            max_slack=float(np.max(slack)) if slack is not None else None,
            G=G, H=H, d=d,
        )

    def _solve_condensed(self, x0: np.ndarray, reference: np.ndarray, u_prev: np.ndarray,
                         f: np.ndarray | None) -> MPCSolution:
        """The same QP through :class:`controller.condensed.CondensedQP` and DAQP, its
        parameters written by :class:`FastParameters`."""
        assert self.condensed is not None
        self._check_shapes(x0, reference, u_prev, f)
        fast = self._fast
        if not fast.write(x0, reference, u_prev, f):
            return self._fail(self._check_inputs(x0, reference, u_prev, f)
                              or "invalid input: non-finite entries")
        out = self.condensed.solve_written(primal_tol=DAQP_PRIMAL_TOL)
        if out.w is None:
            reason = DAQP_EXIT_FLAGS.get(out.flag, "unknown")
            return self._fail(f"solver status: DAQP exit flag {out.flag} ({reason})",
                              out.solve_ms)
        if not out.finite:
            return self._fail("non-finite solution (DAQP exit flag 1)", out.solve_ms)
        # the variables are stored column-major: read row-major they are their transposes
        n = self.settings.horizon
        w, (su, sx) = out.w, self._fast_slices
        return MPCSolution(ok=True, status=cp.OPTIMAL, solve_ms=out.solve_ms,
                           u=w[su].reshape(n, N_U), x_pred=w[sx].reshape(n + 1, N_X),
                           cost=out.cost, max_slack=out.max_slack,
                           G=fast.G.copy(), H=fast.H.copy(), d=fast.d.copy())

    def tracked_reference(self, reference: np.ndarray, d: np.ndarray) -> np.ndarray:
        """The reference the QP tracks: with ``shift_velocity_reference``, the wheel-driven
        velocity that produces the reference pose rate, ``v_ref - R(phi0) f_hat``.

        Parameters
        ----------
        reference : numpy.ndarray
            (N, 6) reference states ``r(t_k + j)``.
        d : numpy.ndarray
            (6,) disturbance offset of the solve (:func:`controller.model.disturbance_offset`).

        Returns
        -------
        numpy.ndarray
            (N, 6), a new array.
        """
        ref = np.array(reference, dtype=float)
        if self.settings.shift_velocity_reference:
            ref[:, 3:6] -= d[0:3] / self.step
        return ref
