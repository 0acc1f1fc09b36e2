"""Tests of the prediction model (eq. 12-16) and the CVXPY/Clarabel MPC (eq. 17-18).

Real CVXPY and Clarabel; the closed loops run on the numpy reference plant
(:mod:`plant_fmu.reference`), not on the FMU.
"""

from __future__ import annotations

from dataclasses import replace

import cvxpy as cp
import numpy as np
import pytest
import scipy.linalg
from scipy.integrate import solve_ivp

from controller.model import (
    DiscreteModel,
    discretize,
    disturbance_offset,
    linearize,
    model_derivative,
    viscous_matrix,
)
from controller.mpc import MPC, U_MAX_FLOOR, MPCSolution
from controller.settings import MPCSettings
from plant_fmu.reference import (
    RobotParams,
    rotation,
    state_derivative,
    velocity_derivative,
    wheel_matrix,
)
from scenarios.loader import load_scenario, scenario_path

T = 0.1
NP = 5
TAU_MAX = 2.0  # the plant's torque limit (docs/design.md §2)

# A state with nonzero phi and velocities and an input that also turns the robot.
X_TEST = np.array([0.4, -0.3, 0.8, 0.3, -0.2, 0.5])
U_TEST = np.array([0.5, -0.3, 0.8, 0.2])


def frictionless(variant: int = 0) -> RobotParams:
    return replace(RobotParams(model_variant=variant), fc=(0.0, 0.0, 0.0, 0.0))


#: eq. (34) and its time derivative, rows [x, y, phi, vx, vy, vphi], from the scenario file
lemniscate = load_scenario(scenario_path("lemniscate")).reference.state


def assert_prediction_consistent(sol: MPCSolution, mpc: MPC, x0: np.ndarray,
                                 f_hat: np.ndarray | None = None) -> None:
    """x_pred follows x_{j+1} = G x_j + H u_j + d with the (G, H, d) of this trigger."""
    s = mpc.settings
    G, H = discretize(*linearize(x0, mpc.params), mpc.step, s.discretization)
    d = disturbance_offset(x0[2], f_hat, mpc.step)
    assert sol.x_pred is not None and sol.u is not None
    np.testing.assert_allclose(sol.x_pred[0], x0, atol=1e-9)
    for j in range(s.horizon):
        expected = G @ sol.x_pred[j] + H @ sol.u[j] + d
        np.testing.assert_allclose(sol.x_pred[j + 1], expected, atol=1e-7)


# ---------------------------------------------------------------- prediction model


@pytest.mark.parametrize("variant", [0, 1])
def test_frozen_linearization_is_exact_at_the_trigger_state(variant: int) -> None:
    # The paper's frozen-vphi form: A x0 + B u reproduces the nonlinear x_dot at x0.
    p = frictionless(variant)
    A, B = linearize(X_TEST, p)
    np.testing.assert_allclose(A @ X_TEST + B @ U_TEST, model_derivative(X_TEST, U_TEST, p),
                               atol=1e-12)
    assert A.shape == (6, 6) and B.shape == (6, 4)
    np.testing.assert_array_equal(A[:, 0:3], 0.0)  # the pose does not feed back
    np.testing.assert_array_equal(A[0:3, 3:6], np.eye(3))
    np.testing.assert_array_equal(B[0:3], 0.0)


def test_viscous_block_is_constant() -> None:
    # F^T F = diag(4, 4, 4 a^2) for every phi, so the viscous block of A does not change.
    p = RobotParams()
    for phi in (0.0, 0.3, -2.0, 7.5):
        F = wheel_matrix(phi, p.a)
        np.testing.assert_allclose(F.T @ F, np.diag([4.0, 4.0, 4.0 * p.a**2]), atol=1e-12)
        A, _ = linearize(np.array([0.0, 0.0, phi, 0.1, 0.2, 0.0]), p)
        np.testing.assert_allclose(A[3:6, 3:6], -viscous_matrix(p), atol=1e-15)


def test_zoh_matches_expm_of_augmented_matrix() -> None:
    A, B = linearize(X_TEST, RobotParams())
    G, H = discretize(A, B, T, "zoh")
    M = np.zeros((10, 10))
    M[:6, :6], M[:6, 6:] = A * T, B * T
    E = scipy.linalg.expm(M)
    np.testing.assert_allclose(G, E[:6, :6], atol=1e-12)
    np.testing.assert_allclose(H, E[:6, 6:], atol=1e-12)
    Ge, He = discretize(A, B, T, "euler")  # eq. (16)
    np.testing.assert_allclose(Ge, np.eye(6) + T * A)
    np.testing.assert_allclose(He, T * B)
    with pytest.raises(ValueError, match="unknown method"):
        discretize(A, B, T, "tustin")


def test_zoh_model_is_expm_also_with_scaling_and_squaring() -> None:
    # DiscreteModel's "zoh" calls scipy's Pade steps itself (controller/model.py); at long
    # sampling times expm scales and squares (3 squarings at T = 7 s) and at c vphi = 0 the
    # augmented matrix is triangular (expm's own branch): all bit for bit as discretize.
    rng = np.random.default_rng(7)
    for T_long in (0.5, 2.0, 7.0):
        model = DiscreteModel(RobotParams(), T_long, "zoh")
        for k, x in enumerate(rng.normal(size=(30, 6)) * [1.0, 1.0, 5.0, 1.0, 1.0, 4.0]):
            x[5] = (0.0, -0.0, 1e3 * x[5])[k % 3] if k % 2 else x[5]
            G, H = model(x[2], x[5])
            G2, H2 = discretize(*linearize(x, RobotParams()), T_long, "zoh")
            assert np.array_equal(G, G2) and np.array_equal(H, H2)


@pytest.mark.parametrize("variant", [0, 1])
def test_discrete_model_is_the_reference_discretization(variant: int) -> None:
    # What MPC.solve uses: "euler" and "zoh" are linearize + discretize bit for bit, and
    # "zoh" (scipy expm of the augmented matrix) is python-control's c2d bit for bit, so the
    # cheaper path changes no result; "zoh-closed" equals them to rounding, also at
    # D_theta = 0 (mu = 0 at vphi = 0: its series branch).
    import control

    rng = np.random.default_rng(variant)
    for p in (RobotParams(model_variant=variant), replace(RobotParams(), D_theta=0.0)):
        models = {m: DiscreteModel(p, T, m) for m in ("euler", "zoh", "zoh-closed")}
        for x in rng.normal(size=(20, 6)) * [1.0, 1.0, 3.0, 0.5, 0.5, 2.0]:
            x[5] = 0.0 if x[0] > 1.0 else x[5]
            A, B = linearize(x, p)
            for method in ("euler", "zoh"):
                G, H = models[method](x[2], x[5])
                G2, H2 = discretize(A, B, T, method)
                assert np.array_equal(G, G2) and np.array_equal(H, H2)
            c2d = control.c2d(control.ss(A, B, np.eye(6), np.zeros((6, 4))), T, method="zoh")
            G, H = models["zoh"](x[2], x[5])
            assert np.array_equal(G, c2d.A) and np.array_equal(H, c2d.B)
            Gc, Hc = models["zoh-closed"](x[2], x[5])
            np.testing.assert_allclose(Gc, G, rtol=0, atol=1e-14)
            np.testing.assert_allclose(Hc, H, rtol=0, atol=1e-14)
    with pytest.raises(ValueError, match="unknown method"):
        DiscreteModel(RobotParams(), T, "tustin")


@pytest.mark.parametrize("variant", [0, 1])
def test_one_step_prediction_against_nonlinear_model(variant: int) -> None:
    p = frictionless(variant)

    def rhs(_t: float, x: np.ndarray) -> np.ndarray:
        return np.concatenate([x[3:6], velocity_derivative(x[2], x[3:6], U_TEST, p)])

    x_true = solve_ivp(rhs, (0.0, T), X_TEST, method="DOP853", rtol=1e-12, atol=1e-13).y[:, -1]
    A, B = linearize(X_TEST, p)
    err = {}
    for method in ("euler", "zoh"):
        G, H = discretize(A, B, T, method)
        err[method] = G @ X_TEST + H @ U_TEST - x_true

    # Euler (eq. 16) has a local error T^2/2 x_ddot: here vphi_dot = -5 rad/s^2 gives
    # 0.025 rad on phi (measured 0.023) and the translational acceleration ~0.9 m/s^2 gives
    # ~4 mm on x, y; the velocity rows are off by T^2/2 d(vdot)/dt (measured 0.06).
    assert np.abs(err["euler"][0:3]).max() < 0.03
    assert np.abs(err["euler"][3:6]).max() < 0.08
    # ZOH is exact for the frozen model. The yaw channel (phi, vphi) is linear and
    # decoupled (row 3 of F^T is [-a, a, -a, a], no gyro term), so it is exact; the
    # translational error comes only from freezing phi in B (phi turns by ~0.05 rad in the
    # step: |a_xy| * dphi/2 * T ~ 2e-3 m/s) and vphi in the gyro term. Measured: 7e-5 m and
    # 1.8e-3 m/s (Newton-Euler), 2e-4 m and 6.2e-3 m/s (eq. 10, c = 1).
    assert np.abs(err["zoh"][[2, 5]]).max() < 1e-9
    assert np.abs(err["zoh"][0:3]).max() < 5e-4
    assert np.abs(err["zoh"][3:6]).max() < 1e-2
    # ZOH is better than Euler by more than an order of magnitude on pose and velocity.
    assert np.linalg.norm(err["zoh"][0:3]) < 0.1 * np.linalg.norm(err["euler"][0:3])
    assert np.linalg.norm(err["zoh"][3:6]) < 0.2 * np.linalg.norm(err["euler"][3:6])


def test_disturbance_offset_is_pose_only() -> None:
    f = np.array([0.2, -0.1, 0.05])
    d = disturbance_offset(0.7, f, T)
    np.testing.assert_allclose(d[0:3], T * rotation(0.7) @ f)
    np.testing.assert_array_equal(d[3:6], 0.0)
    np.testing.assert_array_equal(disturbance_offset(0.7, None, T), 0.0)


# ---------------------------------------------------------------- the QP


@pytest.fixture(scope="module")
def mpc() -> MPC:
    return MPC(RobotParams(), MPCSettings())


def near_reference(x0: np.ndarray) -> np.ndarray:
    """A reference moving along x at 0.2 m/s from a point 1 cm away from x0."""
    ref = np.tile(x0, (NP, 1))
    ref[:, 0] += 0.01 + 0.02 * np.arange(1, NP + 1)
    ref[:, 3] = 0.2
    return ref


def test_problem_is_dpp_and_compiled_once(mpc: MPC, monkeypatch: pytest.MonkeyPatch) -> None:
    problem = mpc.problem
    assert problem.is_dpp()
    # Compiled in the constructor: the parametrized program is already cached.
    param_prog = problem._cache.param_prog
    assert param_prog is not None
    # Any further call of the full reduction chain would be a re-canonicalization.
    chain = problem._cache.solving_chain
    calls = []
    original = chain.apply
    monkeypatch.setattr(chain, "apply", lambda *a, **k: calls.append(1) or original(*a, **k))
    x0 = np.array([1.0, 0.5, 0.3, 0.1, 0.0, 0.05])
    for phi in (0.3, 1.2):
        x0[2] = phi
        sol = mpc.solve(x0, near_reference(x0), np.zeros(4))
        assert sol.ok, sol.status
    assert mpc.problem is problem
    assert problem._cache.param_prog is param_prog
    assert problem._cache.solving_chain is chain
    assert calls == []


def test_solve_near_reference_respects_bounds(mpc: MPC) -> None:
    x0 = np.array([1.0, 0.5, 0.3, 0.1, 0.0, 0.05])
    u_prev = np.array([0.2, -0.1, 0.1, 0.0])
    sol = mpc.solve(x0, near_reference(x0), u_prev)
    assert sol.ok and sol.status == "optimal"
    assert sol.u is not None and sol.u.shape == (NP, 4)
    assert sol.x_pred is not None and sol.x_pred.shape == (NP + 1, 6)
    assert sol.solve_ms > 0.0 and sol.cost is not None and sol.cost >= 0.0
    s = mpc.settings
    tol = 1e-6  # interior-point tolerance
    assert np.all(np.abs(sol.u) <= mpc.u_max + tol)
    du = np.diff(np.vstack([u_prev, sol.u]), axis=0)
    assert np.all(np.abs(du) <= s.du_max + tol)
    assert sol.max_slack is not None and sol.max_slack < 1e-6
    assert_prediction_consistent(sol, mpc, x0)
    # It moves towards the reference: the predicted x error shrinks along the horizon.
    ref = near_reference(x0)
    assert abs(sol.x_pred[-1, 0] - ref[-1, 0]) < abs(x0[0] - ref[-1, 0])


def test_bounds_are_active_for_a_far_reference(mpc: MPC) -> None:
    x0 = np.zeros(6)
    ref = np.tile(np.array([5.0, -5.0, 3.0, 0.0, 0.0, 0.0]), (NP, 1))
    u_prev = np.zeros(4)
    sol = mpc.solve(x0, ref, u_prev)
    assert sol.ok, sol.status
    s = mpc.settings
    assert np.all(np.abs(sol.u) <= mpc.u_max + 1e-6)
    du = np.diff(np.vstack([u_prev, sol.u]), axis=0)
    assert np.all(np.abs(du) <= s.du_max + 1e-6)
    assert np.isclose(np.abs(du).max(), s.du_max, atol=1e-5)  # the rate bound binds


def test_soft_velocity_bound_keeps_the_qp_feasible(mpc: MPC) -> None:
    # Start far above v_max: no input can bring |vx| under the bound in one step, the hard
    # version would be infeasible; the soft one is solved with a positive slack.
    x0 = np.array([0.0, 0.0, 0.0, 3.0, 0.0, 0.0])
    sol = mpc.solve(x0, np.tile(x0, (NP, 1)), np.zeros(4))
    assert sol.ok, sol.status
    assert sol.max_slack is not None and sol.max_slack > 0.1
    assert_prediction_consistent(sol, mpc, x0)


def test_disturbance_moves_the_predicted_pose(mpc: MPC) -> None:
    x0 = np.array([1.0, 0.5, 0.9, 0.1, 0.05, 0.1])
    f_hat = np.array([0.2, -0.1, 0.05])
    sol = mpc.solve(x0, near_reference(x0), np.zeros(4), f_hat)
    assert sol.ok, sol.status
    s = mpc.settings
    G, H = discretize(*linearize(x0, mpc.params), mpc.step, s.discretization)
    assert sol.x_pred is not None and sol.u is not None
    shift = T * rotation(x0[2]) @ f_hat
    for j in range(NP):
        free = G @ sol.x_pred[j] + H @ sol.u[j]
        np.testing.assert_allclose(sol.x_pred[j + 1][0:3] - free[0:3], shift, atol=1e-7)
        np.testing.assert_allclose(sol.x_pred[j + 1][3:6], free[3:6], atol=1e-7)


@pytest.mark.parametrize("discretization", ["zoh", "euler"])
def test_phi_exactly_zero(discretization: str) -> None:
    # phi = 0 puts exact zeros into H (sin 0); with warm_start CVXPY tries to update the
    # cached Clarabel solver in place, which needs the same sparsity. Alternate phi = 0 and
    # phi != 0 so both the pattern change and a cold start are exercised.
    mpc = MPC(RobotParams(), MPCSettings(discretization=discretization))
    for phi, v in ((0.0, 0.0), (0.3, 0.1), (0.0, 0.0), (0.0, 0.2), (-0.0, 0.0)):
        x0 = np.array([0.0, 0.0, phi, v, 0.0, 0.0])
        sol = mpc.solve(x0, near_reference(x0), np.zeros(4), np.zeros(3))
        assert sol.ok, sol.status
        assert_prediction_consistent(sol, mpc, x0)


def test_failures_are_reported_not_raised(mpc: MPC, monkeypatch: pytest.MonkeyPatch) -> None:
    x0 = np.array([1.0, 0.5, 0.3, 0.1, 0.0, 0.05])
    ref = near_reference(x0)
    bad_x0 = x0.copy()
    bad_x0[2] = np.nan
    sol = mpc.solve(bad_x0, ref, np.zeros(4))
    assert not sol.ok and "x0" in sol.status and "non-finite" in sol.status
    assert sol.u is None and sol.x_pred is None and sol.solve_ms == 0.0

    sol = mpc.solve(x0, ref, np.zeros(4), np.array([np.inf, 0.0, 0.0]))
    assert not sol.ok and "f_hat" in sol.status

    # A wrong shape is a programming error: it raises instead of becoming a counted failure.
    with pytest.raises(ValueError, match="reference has shape"):
        mpc.solve(x0, ref[:3], np.zeros(4))

    # A solver that fails (injected: Clarabel does not fail on this QP) is a failed solve...
    def solver_fails(*_a: object, **_k: object) -> None:
        raise cp.error.SolverError("Solver 'CLARABEL' failed")

    monkeypatch.setattr(mpc.problem, "solve", solver_fails)
    sol = mpc.solve(x0, ref, np.zeros(4))
    assert not sol.ok and "solver error" in sol.status and "CLARABEL" in sol.status

    # ... but any other exception is a bug and propagates.
    def bug(*_a: object, **_k: object) -> None:
        raise ArithmeticError("boom")

    monkeypatch.setattr(mpc.problem, "solve", bug)
    with pytest.raises(ArithmeticError, match="boom"):
        mpc.solve(x0, ref, np.zeros(4))
    monkeypatch.undo()
    # The MPC is still usable after failures, without recompiling.
    assert mpc.solve(x0, ref, np.zeros(4)).ok


@pytest.mark.parametrize("horizon", [1, 2, 12])
def test_other_horizons(horizon: int) -> None:
    mpc = MPC(RobotParams(), MPCSettings(horizon=horizon))
    x0 = np.array([1.0, 0.5, 0.3, 0.1, 0.0, 0.05])
    ref = np.tile(x0, (horizon, 1))
    ref[:, 0] += 0.05
    u_prev = np.full(4, 0.3)
    sol = mpc.solve(x0, ref, u_prev)
    assert sol.ok, sol.status
    assert sol.u is not None and sol.u.shape == (horizon, 4)
    assert np.all(np.abs(np.diff(np.vstack([u_prev, sol.u]), axis=0)) <= 1.0 + 1e-6)
    assert_prediction_consistent(sol, mpc, x0)


def test_settings_are_validated() -> None:
    with pytest.raises(ValueError, match="horizon"):
        MPCSettings(horizon=0)
    with pytest.raises(ValueError, match="Q"):
        MPCSettings(Q=(1.0, 2.0))
    with pytest.raises(ValueError, match="discretization"):
        MPCSettings(discretization="rk4")
    with pytest.raises(ValueError, match="a solver CVXPY has installed"):
        MPCSettings(solver="NO_SUCH_SOLVER")
    assert MPCSettings(solver="clarabel").solver == "CLARABEL"
    assert MPCSettings(R=0.5).R == (0.5,) * 4
    # the input bound leaves room for each wheel's Coulomb feed-forward, floored above 0
    mpc = MPC(RobotParams(), MPCSettings(torque_limit=TAU_MAX, horizon=1))
    np.testing.assert_allclose(mpc.u_max, [1.90, 1.88, 1.91, 1.89])
    tight = MPC(RobotParams(), MPCSettings(torque_limit=0.1, horizon=1))
    np.testing.assert_allclose(tight.u_max, [U_MAX_FLOOR, U_MAX_FLOOR, 0.01, U_MAX_FLOOR])


# ---------------------------------------------------------------- closed loop


def closed_loop(settings: MPCSettings, duration: float, f_body: np.ndarray,
                f_hat: np.ndarray | None) -> np.ndarray:
    """MPC on the reference plant; returns the pose errors |p - r| after each step.

    Friction feed-forward tau = u + Fc(w) (w at the sampling instant), torques clipped to
    the plant limit, plant integrated with LSODA over each step with tau held (ZOH).
    """
    p = RobotParams()
    mpc = MPC(p, settings)
    state = np.zeros(10)
    state[0] = 2.5  # the paper's start (2.5, 0, 0), at rest
    u_prev = np.zeros(4)
    errors = []
    for k in range(int(round(duration / T))):
        t = k * T
        sol = mpc.solve(state[:6], lemniscate(t + T * np.arange(1, NP + 1)), u_prev, f_hat)
        assert sol.ok and sol.u is not None, sol.status
        u = sol.u[0]
        w = wheel_matrix(state[2], p.a) @ state[3:6] / p.r
        tau = np.clip(u + p.friction.feedforward(w), -TAU_MAX, TAU_MAX)
        step = solve_ivp(lambda _t, s, tau=tau: state_derivative(s, tau, f_body, p), (t, t + T),
                         state, method="LSODA", rtol=1e-8, atol=1e-10)
        state = step.y[:, -1]
        u_prev = u
        errors.append(np.abs(state[:3] - lemniscate(t + T)[:3]))
    return np.array(errors)


@pytest.mark.parametrize("discretization", ["zoh", "euler"])
def test_closed_loop_tracks_lemniscate(discretization: str) -> None:
    errors = closed_loop(MPCSettings(discretization=discretization), 30.0, np.zeros(3), None)
    # Nominal case: the controller's model is the plant except for phi and vphi frozen over
    # the 0.1 s step, the Coulomb feed-forward evaluated at the sampling instant and, for
    # euler, eq. (16)'s O(T^2) error. The lemniscate's accelerations are below 0.04 m/s^2,
    # so the remaining error is sub-millimetre (measured max after 10 s: 0.11 mm zoh,
    # 0.63 mm euler). 5 mm is a tenth of a "tracking works" 0.05 m and leaves margin for
    # solver tolerance and platform differences.
    assert errors[:5].max() > 0.3  # it starts 0.5 m off the reference
    assert errors[100:].max() < 5e-3


def test_closed_loop_with_known_disturbance_is_offset_free() -> None:
    f = np.array([0.2, 0.1, 0.05])  # body-frame velocity disturbance, magnitude of eq. (35)
    with_estimate = closed_loop(MPCSettings(), 20.0, f, f)
    without = closed_loop(MPCSettings(), 20.0, f, None)
    # Without the estimate the MPC has no integral action: ~0.1 m offset (measured 0.14 m).
    # With a perfect estimate only the frozen R(phi) over a step is left (measured 2.7 mm).
    assert without[100:].max() > 0.05
    assert with_estimate[100:].max() < 1e-2
