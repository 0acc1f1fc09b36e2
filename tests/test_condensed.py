"""The fast MPC solve path (``controller.solver = "DAQP"``, docs/design.md §4.2a) against the
CVXPY + Clarabel reference: the compiled QP condensed onto inputs and slacks, solved by DAQP.

Real solvers and the real FMU. Tolerances named: Clarabel's defaults stop at a duality gap of
1e-8 (``tol_gap_abs``, ``tol_gap_rel``) and residuals of 1e-8 (``tol_feas``), which moves the
first input by up to ~1e-5 N m on these QPs; the per-QP comparison therefore solves the
reference at 1e-12 (:data:`TIGHT`). DAQP is an active-set method: its solution is exact for
its active set, with primal feasibility to 1e-6 (``primal_tol``, default) on constraints
outside it.
"""

from __future__ import annotations

import functools
import pickle
import subprocess

import daqp
import numpy as np
import pandas as pd
import pytest
from threadpoolctl import threadpool_limits

from controller.kernel import SOURCES, load_kernel
from controller.model import disturbance_offset
from controller.mpc import MPC
from controller.names import PAPER_CONTROLLERS
from controller.settings import MPCSettings
from mwmr.master import run_scenario
from plant_fmu.build import BuildError, find_compiler
from plant_fmu.reference import RobotParams
from scenarios.loader import load_scenario, scenario_path

TIGHT = dict(tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12, tol_ktratio=1e-10)
"""Clarabel settings of the tight reference solves."""
EXACT_ACTIVE = 1e-9
"""DAQP's solution is on a bound when within this of it (active-set method: exact)."""
AGREE = 1e-6
"""Inputs agree within this [N m]; the reference then is within this of DAQP's bounds."""
IAE_TOLERANCE = 1e-6


@pytest.fixture(autouse=True, scope="module")
def one_blas_thread():
    """One BLAS thread, as in a run (mwmr/master.py): on 6 x 6 matrices more threads only
    add synchronization (on a busy machine a 10 x 10 expm then takes milliseconds)."""
    with threadpool_limits(limits=1, user_api="blas"):
        yield


def tight_reference(settings: MPCSettings | None = None) -> MPC:
    """The reference MPC (CVXPY + Clarabel) solving at :data:`TIGHT` tolerances."""
    mpc = MPC(RobotParams(), settings or MPCSettings(solver="CLARABEL"))
    mpc.problem.solve = functools.partial(mpc.problem.solve, **TIGHT)
    return mpc


@pytest.fixture(scope="module")
def fast_runs(fmu_path) -> tuple[dict[str, pd.DataFrame], list[tuple]]:
    """The paper comparison's six controllers on the 160 s lemniscate with the fast path:
    their logs and the inputs of every MPC solve (closed-loop QPs)."""
    scenario = load_scenario(scenario_path("lemniscate"), ["controller.solver=DAQP"])
    inputs: list[tuple] = []
    solve = MPC.solve

    def recording(self, x0, reference, u_prev, f_hat=None):
        inputs.append((np.array(x0), np.array(reference), np.array(u_prev),
                       None if f_hat is None else np.array(f_hat)))
        return solve(self, x0, reference, u_prev, f_hat)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(MPC, "solve", recording)
        logs = {name: run_scenario(scenario, name, progress=False, fmu=fmu_path).log
                for name in PAPER_CONTROLLERS}
    return logs, inputs


def active_set(mpc: MPC, u: np.ndarray, u_prev: np.ndarray, x_pred: np.ndarray,
               slack: float, tol: float) -> set:
    """The bounds of eq. (18) the solution sits on (within ``tol``)."""
    s = mpc.settings
    du = np.diff(np.vstack([u_prev, u]), axis=0)
    v_max = np.array([s.v_max, s.v_max, s.vphi_max])
    out = {("u", j, i, np.sign(u[j, i])) for j, i in zip(*np.nonzero(
        np.abs(u) >= mpc.u_max - tol), strict=True)}
    out |= {("du", j, i, np.sign(du[j, i])) for j, i in zip(*np.nonzero(
        np.abs(du) >= s.du_max - tol), strict=True)}
    out |= {("v", j, i) for j, i in zip(*np.nonzero(
        np.abs(x_pred[1:, 3:6]) >= v_max - tol), strict=True)}
    return out | ({"slack"} if slack > tol else set())


def violation(mpc: MPC, u: np.ndarray, u_prev: np.ndarray, x_pred: np.ndarray,
              slack: float) -> float:
    """Largest violation of the bounds of eq. (18) by a solution (0 when feasible)."""
    s = mpc.settings
    du = np.diff(np.vstack([u_prev, u]), axis=0)
    v_max = np.array([s.v_max, s.v_max, s.vphi_max]) + slack
    return max(0.0, (np.abs(u) - mpc.u_max).max(), (np.abs(du) - s.du_max).max(),
               (np.abs(x_pred[1:, 3:6]) - v_max).max())


def test_500_closed_loop_qps_agree_with_clarabel(fast_runs):
    """The inputs (the first one and the rest) within 1e-6 N m and the same active bounds,
    or else the fast solution is
    the better one: feasible (1e-9) with a lower cost than Clarabel's. That happens where
    the optimum is weakly determined (nearly active bounds): Clarabel at 1e-12 stays up to
    4.5e-6 N m inside a bound that DAQP's exact active-set solution sits on (measured 4 of
    500 QPs, its cost higher by 1e-9..4e-8)."""
    _, inputs = fast_runs
    assert len(inputs) > 4000  # 1600 + 1503 + 727 + 325 + 330 + 330 solves
    picked = [inputs[i] for i in np.linspace(0, len(inputs) - 1, 500).astype(int)]
    fast = MPC(RobotParams(), MPCSettings(solver="DAQP"))
    ref = tight_reference()
    agree = n_active = 0
    for x0, reference, u_prev, f_hat in picked:
        a = ref.solve(x0, reference, u_prev, f_hat)
        b = fast.solve(x0, reference, u_prev, f_hat)
        assert a.ok and b.ok, (a.status, b.status)
        assert b.status == "optimal" and b.max_slack is not None
        np.testing.assert_array_equal(b.G, a.G)  # one model for both paths
        assert violation(fast, b.u, u_prev, b.x_pred, b.max_slack) <= 1e-9
        active = active_set(fast, b.u, u_prev, b.x_pred, b.max_slack, EXACT_ACTIVE)
        if np.abs(a.u - b.u).max() <= AGREE:  # the first input and the rest of the plan
            agree += 1
            n_active += bool(active)
            assert active == active_set(ref, a.u, u_prev, a.x_pred, a.max_slack, AGREE)
            np.testing.assert_allclose(b.x_pred, a.x_pred, rtol=0, atol=1e-6)
            assert b.cost == pytest.approx(a.cost, rel=1e-8, abs=1e-8)
        else:
            assert b.cost < a.cost, (a.u[0] - b.u[0], a.cost - b.cost)
    assert agree >= 490, agree
    assert n_active >= 10  # measured 18: the runs' starts saturate the inputs


def test_fast_path_follows_the_compiled_problem() -> None:
    # Other weights, bounds, horizon and discretization: the condensed QP is read from CVXPY's
    # compiled problem, so it follows any settings, including an active soft velocity bound.
    settings = dict(horizon=8, Q=(10.0, 20.0, 5.0, 1.0, 2.0, 3.0), R=(0.5, 0.1, 0.2, 0.3),
                    du_max=0.4, v_max=0.3, vphi_max=0.2, discretization="euler")
    fast = MPC(RobotParams(), MPCSettings(solver="DAQP", **settings))
    ref = tight_reference(MPCSettings(**settings))
    x0 = np.array([0.5, -0.2, 0.4, 0.6, 0.1, 0.3])  # above v_max: the slack is positive
    reference = np.tile(np.array([1.0, 0.5, 0.0, 0.0, 0.0, 0.0]), (8, 1))
    u_prev = np.array([0.3, -0.2, 0.1, 0.0])
    a = ref.solve(x0, reference, u_prev, np.array([0.05, -0.02, 0.01]))
    b = fast.solve(x0, reference, u_prev, np.array([0.05, -0.02, 0.01]))
    assert a.ok and b.ok
    assert a.max_slack > 0.1
    np.testing.assert_allclose(b.u, a.u, atol=1e-6)
    np.testing.assert_allclose(b.x_pred, a.x_pred, atol=1e-6)
    assert b.max_slack == pytest.approx(a.max_slack, abs=1e-6)
    assert b.cost == pytest.approx(a.cost, rel=1e-8)


def test_condensed_qp_on_arbitrary_parameters() -> None:
    # CondensedQP.solve reads the QP from CVXPY's map, not from the model: on dense random
    # G, H (every entry of the state equalities moving), a disturbance offset differing per
    # step and random references it solves what CVXPY + Clarabel solves; a value may also be
    # given broadcastable to its parameter's shape (MPC.solve passes d as (6, 1)).
    rng = np.random.default_rng(7)
    fast = MPC(RobotParams(), MPCSettings(solver="DAQP", v_max=0.3))
    ref = tight_reference(MPCSettings(v_max=0.3))
    for trial in range(10):
        d = 0.01 * rng.standard_normal((6, 1 if trial % 2 else 5))
        values = [np.eye(6) + 0.1 * rng.standard_normal((6, 6)), 0.1 * rng.standard_normal((6, 4)),
                  rng.standard_normal(6) * [1, 1, 1, 0.2, 0.2, 0.2], rng.standard_normal((6, 5)),
                  0.3 * rng.standard_normal((4, 1)), d]
        out = fast.condensed.solve(values, primal_tol=1e-9)
        for parameter, value in zip(ref._params, values, strict=True):
            parameter.value = np.broadcast_to(value, parameter.shape)
        ref.problem.solve(solver="CLARABEL")
        assert out.flag == 1 and out.finite and ref.problem.status == "optimal"
        for mine, theirs in zip((fast._U, fast._X, fast._S), (ref._U, ref._X, ref._S),
                                strict=True):
            np.testing.assert_allclose(out.values[mine.id], theirs.value, rtol=0, atol=1e-6)
        assert out.cost == pytest.approx(ref.problem.value, rel=1e-7)


def test_fast_path_survives_pickle() -> None:
    # The kernel's structs hold the addresses of the condensed QP's buffers (pickled as
    # bytes they would point nowhere); a pickled MPC (sent to a Dask worker) must solve the
    # same.
    fast = MPC(RobotParams(), MPCSettings(solver="DAQP"))
    x0 = np.array([1.0, 0.5, 0.3, 0.1, 0.0, 0.05])
    fast.solve(x0, np.tile(x0, (5, 1)), np.zeros(4))
    copied = pickle.loads(pickle.dumps(fast))
    reference = np.tile(x0 + 0.1, (5, 1))
    expected = fast.solve(x0, reference, np.zeros(4))
    sol = copied.solve(x0, reference, np.zeros(4))
    assert sol.ok
    np.testing.assert_array_equal(sol.u, expected.u)
    np.testing.assert_array_equal(sol.x_pred, expected.x_pred)


@pytest.mark.parametrize("solver", ["CLARABEL", "DAQP"])
def test_large_finite_inputs_are_not_reported_non_finite(solver: str) -> None:
    # The input check (Python's for CVXPY: sums of squares; the kernel's for DAQP: entry by
    # entry) must not call finite inputs non-finite where their sum of squares overflows.
    fast = MPC(RobotParams(), MPCSettings(solver=solver))
    x0 = np.array([1.0, 0.5, 0.3, 0.1, 0.0, 0.05])
    reference = np.tile(x0, (5, 1))
    reference[:, 0] = 1e308
    with np.errstate(all="ignore"):  # the sums and then the QP overflow
        sol = fast.solve(x0, reference, np.zeros(4))
        assert "non-finite entries" not in sol.status
        reference[2, 1] = np.inf
        assert fast.solve(x0, reference, np.zeros(4)).status == (
            "invalid input: reference has non-finite entries")


def test_failures_are_reported_not_raised(monkeypatch: pytest.MonkeyPatch) -> None:
    fast = MPC(RobotParams(), MPCSettings(solver="DAQP"))
    x0 = np.array([1.0, 0.5, 0.3, 0.1, 0.0, 0.05])
    reference = np.tile(x0, (5, 1))
    # Infeasible: |u_prev| = 5 N m is more than u_max + du_max away from any allowed u_0.
    sol = fast.solve(x0, reference, np.full(4, 5.0))
    assert not sol.ok and sol.u is None
    assert sol.status == "solver status: DAQP exit flag -1 (infeasible)"
    # Non-finite input: caught before any solver work.
    bad = x0.copy()
    bad[5] = np.nan
    sol = fast.solve(bad, reference, np.zeros(4))
    assert not sol.ok and "x0 has non-finite entries" in sol.status and sol.solve_ms == 0.0
    # A non-finite result with an "optimal" flag (injected: DAQP does not produce one here).
    monkeypatch.setattr(daqp, "solve", lambda H, f, A, bu, bl, **k: (
        np.full(len(f), np.nan), 0.0, 1, {"lam": np.zeros(len(bu))}))
    sol = fast.solve(x0, reference, np.zeros(4))
    assert not sol.ok and sol.status == "non-finite solution (DAQP exit flag 1)"
    monkeypatch.undo()
    assert fast.solve(x0, reference, np.zeros(4)).ok


def test_solver_setting_lists_the_accepted_values() -> None:
    assert MPCSettings(solver="daqp").solver == "DAQP"
    with pytest.raises(ValueError, match=r"expected DAQP \(the condensed QP\) or a solver "
                       r"CVXPY has installed: CLARABEL, .*OSQP"):
        MPCSettings(solver="qpoases")


@pytest.mark.parametrize("name", PAPER_CONTROLLERS)
def test_table1_fast_path_same_triggers(fast_runs, paper_comparison_logs, name):
    fast, ref = fast_runs[0][name], paper_comparison_logs[name]
    np.testing.assert_array_equal(fast.triggered.to_numpy(), ref.triggered.to_numpy())


def iae_difference(a: pd.DataFrame, b: pd.DataFrame, step: float = 0.1) -> float:
    return max(abs(np.abs(a[f"{ax}_true"] - a[f"{ax}_ref"]).sum()
                   - np.abs(b[f"{ax}_true"] - b[f"{ax}_ref"]).sum()) * step
               for ax in ("x", "y", "phi"))


NOT_WITHIN = {
    "hetmpc": "IAE differs by 1.9e-6 / 3.4e-6 / 4.6e-6 (x / y / phi)",
}


@pytest.mark.parametrize("name", [
    pytest.param(n, marks=pytest.mark.xfail(strict=True, reason=(
        f"Not reached: {NOT_WITHIN[n]} from the reference at Clarabel's default tolerances "
        "(1e-8), which is itself that far from Clarabel at 1e-12; the fast path agrees with "
        "the tight reference (test_fast_path_equals_tight_reference, bench/bench_e2e.py)")))
    if n in NOT_WITHIN else n for n in PAPER_CONTROLLERS])
def test_table1_fast_path_iae_within_1e6(fast_runs, paper_comparison_logs, name):
    assert iae_difference(fast_runs[0][name], paper_comparison_logs[name]) <= IAE_TOLERANCE


@pytest.mark.parametrize("name", ["hetmpc", "smo-hetmpc"])
def test_fast_path_equals_tight_reference(fast_runs, fmu_path, monkeypatch, name):
    """The two controllers outside 1e-6 above, over the first 30 s (where SMO-HETMPC's run
    separates: at the first steps K3 sgn(s_phi) of eq. 28 sees s_phi ~ 1e-10, whose sign
    follows the first solve's rounding), against Clarabel at 1e-12."""
    init = MPC.__init__

    def tight(self, *args, **kwargs):
        init(self, *args, **kwargs)
        self.problem.solve = functools.partial(self.problem.solve, **TIGHT)

    monkeypatch.setattr(MPC, "__init__", tight)
    scenario = load_scenario(scenario_path("lemniscate"), ["simulation.duration=30"])
    ref = run_scenario(scenario, name, progress=False, fmu=fmu_path).log
    fast = fast_runs[0][name].iloc[:len(ref)]
    np.testing.assert_array_equal(fast.triggered.to_numpy(), ref.triggered.to_numpy())
    assert iae_difference(fast, ref) <= IAE_TOLERANCE  # measured 1e-13 (smo), 1e-8 (het)


@pytest.mark.parametrize("settings", [
    MPCSettings(solver="DAQP"),
    MPCSettings(solver="DAQP", horizon=8, v_max=0.3, du_max=0.4, discretization="euler")])
def test_kernel_condensing_matches_cvxpy_data(settings: MPCSettings) -> None:
    # The C kernel's condensed QPs (slacks fixed, and whole) against CVXPY's own data
    # (apply_parameters) at random parameter values (dense G, H; every entry moving): the
    # dynamics at the mapped-back point, the cost, the Hessian and gradient, the general
    # rows and the bounds, relative to their magnitudes.
    qp = MPC(RobotParams(), settings).condensed
    rng = np.random.default_rng(11)
    for _ in range(5):
        errors = qp.kernel_errors([rng.standard_normal(view.shape) for view in qp.views])
        assert max(errors.values()) <= 1e-12, errors


@pytest.mark.parametrize(("discretization", "step"), [
    ("zoh-closed", 0.1), ("zoh-closed", 0.02), ("zoh", 0.1), ("euler", 0.1)])
def test_kernel_parameters_match_the_python_equations(discretization: str, step: float) -> None:
    # The parameter values the kernel writes (controller/parameters.c) against the Python
    # equations: DiscreteModel (zoh-closed and euler: the kernel's copies, to 1e-12,
    # zoh-closed on both branches of phi1, phi2: |z| >= 0.1 at T = 0.1, the series at
    # T = 0.02, and bit for bit: the same complex arithmetic, no fused multiply-adds; zoh:
    # computed in Python, bit for bit), disturbance_offset and tracked_reference; a
    # non-finite input writes nothing and is reported.
    mpc = MPC(RobotParams(), MPCSettings(solver="DAQP", discretization=discretization), step)
    v_xy, gyro = mpc._model.closed_form_constants()[:2]
    rng = np.random.default_rng(3)
    for trial in range(20):
        x0 = rng.standard_normal(6) * [1.0, 1.0, 3.0, 0.5, 0.5, 120.0 * step]
        reference = rng.standard_normal((5, 6))
        u_prev = rng.standard_normal(4)
        f_hat = None if trial % 2 else 0.1 * rng.standard_normal(3)
        assert mpc._fast.write(x0, reference, u_prev, f_hat)
        G, H = mpc._model(float(x0[2]), float(x0[5]))
        d = disturbance_offset(float(x0[2]), f_hat, mpc.step)
        expected = [G, H, x0, mpc.tracked_reference(reference, d).T, u_prev[:, None],
                    np.tile(d[:, None], (1, 5))]
        # the closed form's branch: the series below |z| = 0.1 (T = 0.02), else not
        assert (abs(complex(-v_xy * step, gyro * x0[5] * step)) < 0.1) == (step != 0.1)
        for view, value in zip(mpc.condensed.views, expected, strict=True):
            np.testing.assert_allclose(view, value, rtol=1e-12, atol=1e-12)
        if discretization != "euler":
            np.testing.assert_array_equal(mpc.condensed.views[0], G)
            np.testing.assert_array_equal(mpc.condensed.views[1], H)
    before = mpc.condensed.theta.copy()
    for bad in range(4):
        inputs = [x0.copy(), reference.copy(), u_prev.copy(), np.zeros(3)]
        inputs[bad].flat[-1] = np.nan
        assert not mpc._fast.write(*inputs)
        np.testing.assert_array_equal(mpc.condensed.theta, before)


def test_kernel_sources_compile_without_warnings() -> None:
    """The kernel is built without -Werror on users' machines; here every warning fails."""
    cmd = [*find_compiler(), "-std=c11", "-O2", "-fsyntax-only", "-Wall", "-Wextra", "-Werror",
           "-Wpedantic", *map(str, SOURCES)]
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stderr


def test_kernel_build_errors_are_one_line(tmp_path, monkeypatch) -> None:
    # Built into an empty cache: a failing compiler and a missing one are one-line
    # BuildErrors (the command line reports them as such, exit 1); a built kernel is taken
    # from the cache without a compiler.
    monkeypatch.setenv("MWMR_CACHE", str(tmp_path))
    monkeypatch.setenv("CC", "cc --no-such-option")
    with pytest.raises(BuildError, match="compiling the MPC kernel failed") as failed:
        load_kernel()
    assert "\n" not in str(failed.value) and "no-such-option" in str(failed.value)
    monkeypatch.delenv("CC")
    monkeypatch.setenv("PATH", str(tmp_path))
    with pytest.raises(BuildError, match=r"^no C compiler found") as missing:
        load_kernel()
    assert "\n" not in str(missing.value)
    monkeypatch.undo()
    monkeypatch.setenv("MWMR_CACHE", str(tmp_path))
    load_kernel()
    monkeypatch.setenv("PATH", str(tmp_path))
    assert load_kernel().mwmr_condense is not None
