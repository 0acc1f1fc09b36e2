"""The LTV MPC of eq. (15)-(18): one CVXPY problem (DPP, compiled once), solved by Clarabel.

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

Choices the paper leaves open (DESIGN.md section 4):

* ``P``: the paper lists ``P = diag(1,...)`` but its cost (17) does not use it; here it is a
  terminal weight added to the stage weight at ``j = Np``.
* ``R = 0.1``, ``du_max = 1 N m`` per step, ``u_max = 1.9 N m`` (the 2 N m torque limit minus
  the Coulomb friction the feed-forward ``tau = u + Fc_hat(w)`` adds; use
  :meth:`MPCSettings.for_torque_limit` to take the limit per wheel from the parameters).
* The state bounds of (18) act on the velocities only (the pose is what is tracked) and are
  soft with an exact L1 penalty, so the QP is feasible for any measured state.
* The disturbance estimate enters as the known offset ``d = [T R(phi) f_hat, 0, 0, 0]``
  on the pose (DESIGN.md section 4). The velocity in the state is the *wheel-driven*
  velocity, so the velocity reference is shifted by ``-R(phi) f_hat`` as well (setting
  ``shift_velocity_reference``): otherwise the velocity weights of Q pull against the pose
  weights and leave an offset (closed loop with a constant f and a perfect estimate: 50 mm
  without the shift, 3 mm with it, tests/test_mpc.py).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, replace

import cvxpy as cp
import numpy as np

from controller.model import (
    DISCRETIZATIONS,
    N_U,
    N_X,
    discretize,
    disturbance_offset,
    linearize,
)
from plant_fmu.reference import RobotParams

OK_STATUSES = (cp.OPTIMAL, cp.OPTIMAL_INACCURATE)
"""CVXPY statuses accepted as a usable solution."""


@dataclass(frozen=True)
class MPCSettings:
    """Tuning and bounds of the MPC (eq. 17-18); validated on construction.

    horizon: prediction horizon Np (paper: 5); step: sampling time T [s] (paper: 0.1);
    Q: stage weights on ``x_j - r_j``, j = 1..Np (paper: diag(300,300,300,50,50,50));
    P: terminal weights added at j = Np (the paper lists P = diag(1,...) without using it);
    R: weights on ``Delta u_j`` [1/(N m)^2]; u_max: |u_i| bound per wheel [N m];
    du_max: |Delta u| bound per step [N m]; v_max: soft bound on |vx|, |vy| [m/s];
    vphi_max: soft bound on |vphi| [rad/s]; slack_weight: L1 penalty on the slack of the soft
    bounds (large enough to be an exact penalty); discretization: "zoh" or "euler" (eq. 16);
    solver: CVXPY solver name; warm_start: passed to ``problem.solve`` (for Clarabel it lets
    CVXPY update the cached solver's data instead of allocating a new solver);
    shift_velocity_reference: with a disturbance estimate, track the wheel-driven velocity
    ``v_ref - R(phi0) f_hat`` instead of ``v_ref`` (see :meth:`MPC.solve`).
    """

    horizon: int = 5
    step: float = 0.1
    Q: tuple[float, ...] = (300.0, 300.0, 300.0, 50.0, 50.0, 50.0)
    P: tuple[float, ...] = (1.0,) * 6
    R: tuple[float, ...] = (0.1,) * 4
    u_max: tuple[float, float, float, float] = (1.9,) * 4
    du_max: float = 1.0
    v_max: float = 2.0
    vphi_max: float = 3.0
    slack_weight: float = 1e4
    discretization: str = "zoh"
    solver: str = "CLARABEL"
    warm_start: bool = True
    shift_velocity_reference: bool = True

    def __post_init__(self) -> None:
        def fail(name: str, allowed: str) -> None:
            raise ValueError(f"MPCSettings.{name} = {getattr(self, name)!r}: {allowed}")

        if not isinstance(self.horizon, int) or isinstance(self.horizon, bool) or self.horizon < 1:
            fail("horizon", "an integer >= 1")
        if not (math.isfinite(self.step) and self.step > 0.0):
            fail("step", "a finite number > 0")
        for name, n, strict in (("Q", N_X, False), ("P", N_X, False), ("R", N_U, True),
                                ("u_max", N_U, True)):
            values = getattr(self, name)
            if len(values) != n or not all(math.isfinite(v) for v in values):
                fail(name, f"{n} finite numbers")
            if any(v < 0.0 or (strict and v == 0.0) for v in values):
                fail(name, "all > 0" if strict else "all >= 0")
        for name in ("du_max", "v_max", "vphi_max", "slack_weight"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                fail(name, "a finite number > 0")
        if self.discretization not in DISCRETIZATIONS:
            fail("discretization", f"one of {DISCRETIZATIONS}")
        if not isinstance(self.solver, str) or not self.solver:
            fail("solver", "a CVXPY solver name")

    @classmethod
    def for_torque_limit(
        cls, params: RobotParams, tau_max: float = 2.0, **kwargs: object
    ) -> MPCSettings:
        """Settings with ``u_max_i = tau_max - fc_i``, so ``tau = u + Fc(w)`` stays in the limit."""
        u_max = tuple(float(tau_max - fc) for fc in params.fc)
        return replace(cls(**kwargs), u_max=u_max)  # type: ignore[arg-type]


@dataclass
class MPCSolution:
    """Result of one MPC solve.

    ok: a usable optimum was found (status optimal or optimal_inaccurate, all finite);
    status: the CVXPY status, or the reason of a failure; solve_ms: wall time of
    ``problem.solve`` [ms] (0.0 when the solver was not called, e.g. invalid input);
    u: (Np, 4) optimal inputs ``u*(t_k + j | t_k)``, j = 0..Np-1 (``tau = u + Fc_hat``);
    x_pred: (Np + 1, 6) predicted states, ``x_pred[0] = x(t_k)``; cost: optimal value of (17);
    max_slack: largest slack of the soft velocity bounds (0 when they hold).
    """

    ok: bool
    status: str
    solve_ms: float
    u: np.ndarray | None
    x_pred: np.ndarray | None
    cost: float | None = None
    max_slack: float | None = None


class MPC:
    """LTV tracking MPC of eq. (15)-(18) for the Mecanum robot (one QP per trigger).

    The CVXPY problem (attribute ``problem``) is built and canonicalized once; :meth:`solve`
    only sets parameter values. Parameters: ``G`` (6x6), ``H`` (6x4) of eq. (15), ``x0`` (6),
    the reference ``ref`` (6 x Np, column j-1 is r(t_k + j)), ``u_prev`` (4x1) and the
    disturbance offset ``d`` (6 x Np, one column per step).
    """

    def __init__(self, params: RobotParams, settings: MPCSettings | None = None) -> None:
        self.params = params
        self.settings = settings if settings is not None else MPCSettings()
        s = self.settings
        n = s.horizon

        self._G = cp.Parameter((N_X, N_X), name="G")
        self._H = cp.Parameter((N_X, N_U), name="H")
        self._x0 = cp.Parameter(N_X, name="x0")
        self._ref = cp.Parameter((N_X, n), name="reference")
        self._u_prev = cp.Parameter((N_U, 1), name="u_prev")
        self._d = cp.Parameter((N_X, n), name="disturbance_offset")

        self._X = cp.Variable((N_X, n + 1), name="x")
        self._U = cp.Variable((N_U, n), name="u")
        self._S = cp.Variable((3, n), nonneg=True, name="slack")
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
        u_max = np.tile(np.asarray(s.u_max, dtype=float)[:, None], (1, n))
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
        ]
        self.problem = cp.Problem(cp.Minimize(cost), constraints)
        if not self.problem.is_dpp():
            raise RuntimeError("MPC problem is not DPP; it would be re-canonicalized per solve")
        self._compile()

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
        try:
            self.problem.get_problem_data(self.settings.solver, enforce_dpp=True)
        except cp.error.SolverError:
            pass

    def _fail(self, status: str, solve_ms: float = 0.0) -> MPCSolution:
        return MPCSolution(ok=False, status=status, solve_ms=solve_ms, u=None, x_pred=None)

    def _check_inputs(
        self,
        x0: np.ndarray,
        reference: np.ndarray,
        u_prev: np.ndarray,
        f_hat: np.ndarray | None,
    ) -> str | None:
        """Return the reason why the inputs are unusable, or None."""
        n = self.settings.horizon
        for name, value, shape in (("x0", x0, (N_X,)), ("reference", reference, (n, N_X)),
                                   ("u_prev", u_prev, (N_U,)), ("f_hat", f_hat, (3,))):
            if value is None:
                continue
            if value.shape != shape:
                return f"invalid input: {name} has shape {value.shape}, expected {shape}"
            if not np.all(np.isfinite(value)):
                return f"invalid input: {name} has non-finite entries"
        return None

    def solve(
        self,
        x0: np.ndarray,
        reference: np.ndarray,
        u_prev: np.ndarray,
        f_hat: np.ndarray | None = None,
    ) -> MPCSolution:
        """Solve the QP (17)-(18) at the trigger instant t_k; never raises.

        x0: (6,) measured state ``x(t_k)``; reference: (Np, 6) ``r(t_k + j)``, j = 1..Np
        (pose and velocity; phi is not wrapped, neither here nor in the plant); u_prev: (4,)
        the input ``u`` applied in the previous step (for ``Delta u_0``); f_hat: (3,)
        body-frame disturbance estimate held over the horizon, or None for zero.

        The reference velocity is the desired pose rate ``d r_pose / dt``. With
        ``shift_velocity_reference`` (default) the QP tracks the wheel-driven velocity that
        produces it, ``v_ref - R(phi0) f_hat``; pass False if the caller shifts it itself.

        Any failure (invalid input, solver error, a status other than optimal /
        optimal_inaccurate, a non-finite solution, any exception) gives ``ok=False`` with the
        reason in ``status``.
        """
        solve_ms = 0.0
        try:
            x0 = np.asarray(x0, dtype=float)
            reference = np.asarray(reference, dtype=float)
            u_prev = np.asarray(u_prev, dtype=float)
            f = None if f_hat is None else np.asarray(f_hat, dtype=float)
            reason = self._check_inputs(x0, reference, u_prev, f)
            if reason is not None:
                return self._fail(reason)

            s = self.settings
            A, B = linearize(x0, self.params)
            G, H = discretize(A, B, s.step, s.discretization)
            d = disturbance_offset(float(x0[2]), f, s.step)
            self._G.value = G
            self._H.value = H
            self._x0.value = x0
            ref = reference.T.copy()
            if s.shift_velocity_reference:
                ref[3:6, :] -= (d[0:3] / s.step)[:, None]
            self._ref.value = ref
            self._u_prev.value = u_prev[:, None]
            self._d.value = np.tile(d[:, None], (1, s.horizon))

            t0 = time.perf_counter()
            try:
                self.problem.solve(solver=s.solver, warm_start=s.warm_start)
            finally:
                solve_ms = (time.perf_counter() - t0) * 1e3
        except cp.error.SolverError as exc:
            return self._fail(f"solver error: {exc}", solve_ms)
        except Exception as exc:  # noqa: BLE001 - the controller must never raise
            return self._fail(f"exception: {type(exc).__name__}: {exc}", solve_ms)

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
        )
