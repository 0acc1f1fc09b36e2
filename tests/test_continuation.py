"""Intervals longer than the horizon: the continuation laws (docs/design.md §4.6)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from controller.continuation import CONTINUATIONS, TerminalLQR
from controller.model import discretize, disturbance_offset, linearize
from controller.mpc import MPC
from controller.settings import MPCSettings
from mwmr.cli import main
from mwmr.master import run_scenario
from plant_fmu.reference import RobotParams
from scenarios import load_scenario

PARAMS = RobotParams()
T = 0.1


def solved(phi: float = 0.4, f_hat=(0.1, -0.05, 0.02)):
    mpc = MPC(PARAMS, MPCSettings(), T)
    x0 = np.array([1.0, 0.5, phi, 0.2, 0.1, 0.05])
    ref = np.tile(x0, (5, 1))
    ref[:, 0] += 0.02 * np.arange(1, 6)
    sol = mpc.solve(x0, ref, np.zeros(4), np.asarray(f_hat))
    assert sol.ok, sol.status
    return mpc, sol, x0


def test_terminal_gain_is_the_dare_solution_and_stabilizes_the_model():
    mpc, sol, _ = solved()
    law = TerminalLQR(mpc)
    law.begin(sol, np.tile(sol.x_pred[-1], (12, 1)))
    Q, R = np.diag(mpc.settings.Q), np.diag(mpc.settings.R)
    P = scipy.linalg.solve_discrete_are(sol.G, sol.H, Q, R)
    K = np.linalg.solve(R + sol.H.T @ P @ sol.H, sol.H.T @ P @ sol.G)
    np.testing.assert_allclose(law.K, K, rtol=1e-7, atol=1e-9)
    # under the law alone (no re-solve) the linear model's closed loop is stable
    assert np.max(np.abs(np.linalg.eigvals(sol.G - sol.H @ law.K))) < 1.0


def test_gain_carried_to_another_heading_is_that_headings_lqr():
    """The model is isotropic in the plane, so K T^T is the LQR gain of the model
    linearized at the turned heading (what the law applies between solves)."""
    mpc, sol, x0 = solved(phi=0.4)
    law = TerminalLQR(mpc)
    law.begin(sol, np.tile(sol.x_pred[-1], (12, 1)))
    turned = x0.copy()
    turned[2] = 0.4 + 0.3
    G, H = discretize(*linearize(turned, PARAMS), T, "zoh")
    Q, R = np.diag(mpc.settings.Q), np.diag(mpc.settings.R)
    P = scipy.linalg.solve_discrete_are(G, H, Q, R)
    K = np.linalg.solve(R + H.T @ P @ H, H.T @ P @ G)
    np.testing.assert_allclose(law.K @ law.turn(0.7).T, K, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(G, sol.G, atol=1e-12)
    np.testing.assert_allclose(law.turn(0.7) @ sol.d, disturbance_offset(0.7, [0.1, -0.05, 0.02],
                                                                        T), atol=1e-15)


def test_law_keeps_the_reference_and_respects_the_bounds():
    mpc, sol, _ = solved()
    law = TerminalLQR(mpc)
    # a reference moving at constant velocity, on the QP's predicted path
    start = sol.x_pred[-1].copy()
    start[3:6] = [0.2, 0.1, 0.0]
    refs = np.array([start + j * T * np.r_[start[3:6], 0, 0, 0] for j in range(1, 13)])
    refs[:, 3:6] = start[3:6]
    law.begin(sol, refs)
    # on the reference (velocity shifted by the estimate), the law applies its feed-forward
    x = law.tracked(7, float(refs[6, 2]))
    np.testing.assert_allclose(law.law(7, x, np.zeros(4)), law.feedforward(7, float(x[2])))
    far = x + np.r_[5.0, -5.0, 1.0, 0, 0, 0]
    u = law.input(7, far, np.zeros(4))
    assert np.all(np.abs(u) <= mpc.settings.du_max + 1e-12)
    assert np.all(np.abs(u) <= mpc.u_max + 1e-12)
    assert set(CONTINUATIONS) == {"hold", "terminal-lqr"}


def short(controller: str, *overrides: str):
    sc = load_scenario("lemniscate", ["simulation.duration=20", *overrides])
    return run_scenario(sc, controller, progress=False)


@pytest.mark.parametrize("controller", ["etmpc", "smo-hetmpc"])
def test_max_interval_equal_to_the_horizon_changes_nothing(controller):
    base = short(controller).log
    same = short(controller, "trigger.max_interval=5",
                 "trigger.continuation='terminal-lqr'").log
    cols = [c for c in base.columns if c != "solve_ms"]
    assert base[cols].equals(same[cols])


def test_the_law_is_set_up_only_for_intervals_that_run_past_the_horizon(monkeypatch):
    """The DARE of the terminal LQR (about 1 ms) is solved for the intervals that reach a step
    past Np = 5 alone, not at every solve: of ESO-ETMPC's 23 intervals in 20 s, 7 (its
    prediction-error trigger ends most of them within the horizon)."""
    starts = []
    original = TerminalLQR._start

    def counted(self, solution):
        starts.append(solution)
        original(self, solution)

    monkeypatch.setattr(TerminalLQR, "_start", counted)
    log = short("eso-etmpc", "trigger.max_interval=25",
                "trigger.continuation='terminal-lqr'").log
    solves = np.flatnonzero(log.triggered.to_numpy())
    intervals = np.diff(np.r_[solves, len(log)])
    past = np.count_nonzero(intervals > 5)
    assert 0 < past < len(solves) and len(starts) == past


def test_terminal_lqr_beyond_the_horizon_on_the_paper_lemniscate():
    """Np = 5: SMO-HETMPC with intervals up to 20 steps under the terminal LQR solves at most
    160 times and tracks within IAE 1.3 / 1.0 (lengthening the horizon to 10 instead: 169
    solves at 1.29 / 1.01, the stored sequence run open loop)."""
    sc = load_scenario("lemniscate", ["trigger.max_interval=20",
                                      "trigger.continuation='terminal-lqr'"])
    m = run_scenario(sc, "smo-hetmpc", progress=False).metrics
    assert m["triggers"] <= 160 and m["qp_failures"] == 0
    assert m["iae"]["x"] <= 1.3 and m["iae"]["y"] <= 1.0
    held = run_scenario(sc.with_overrides(**{"trigger.continuation": "hold"}), "smo-hetmpc",
                        progress=False).metrics
    # holding the last input for as long tracks far worse: the law is what carries it
    assert held["iae"]["x"] > 2 * m["iae"]["x"]


@pytest.mark.parametrize(("setting", "fragment"), [
    ("trigger.max_interval=0", "integer >= 1"),
    ("trigger.max_interval=3", "at least controller.horizon = 5"),
    ("trigger.continuation=coast", "one of 'hold', 'terminal-lqr'"),
])
def test_bad_continuation_settings_exit_2(tmp_path, capsys, setting, fragment):
    code = main(["run", "lemniscate", "--set", setting, "--out", str(tmp_path / "r")])
    err = capsys.readouterr().err
    assert code == 2 and setting.split("=")[0] in err and fragment in err
    assert err.count("\n") == 1


# ------------------------------------------------------------------ conditions and costs


def test_realistic_scenario_controller_model_is_not_the_plant():
    sc = load_scenario("lemniscate_realistic")
    nominal = RobotParams()
    assert sc.controller_model() == nominal  # same geometry, nominal physics
    assert sc.controller_model().m == nominal.m and sc.plant.m == pytest.approx(1.1 * nominal.m)
    assert sc.plant.Jz == pytest.approx(0.9 * nominal.Jz)
    assert sc.plant.robot().fc == pytest.approx(tuple(1.5 * f for f in nominal.fc))
    assert sc.sensors.pose_noise == (0.001, 0.001, 0.002) and sc.sensors.encoder_counts == 4096
    # without [model] the controller knows the plant
    assert load_scenario("lemniscate").controller_model() == load_scenario(
        "lemniscate").plant.robot()


def test_computation_delay_applies_the_torques_a_step_later():
    sc = load_scenario("excitation", ["simulation.duration=2"])
    now = run_scenario(sc, "open-loop", progress=False).log
    later = run_scenario(sc.with_overrides(**{"controller.delay_steps": 2}), "open-loop",
                         progress=False).log
    taus = [f"tau{i}" for i in range(1, 5)]
    np.testing.assert_array_equal(later[taus].to_numpy()[:2], 0.0)
    np.testing.assert_array_equal(later[taus].to_numpy()[2:], now[taus].to_numpy()[:-2])
    assert not np.allclose(later["theta1"], now["theta1"])  # the plant felt the delay


def test_metrics_report_costs_and_intervals():
    result = short("smo-hetmpc", "trigger.max_interval=12", "trigger.continuation='terminal-lqr'")
    m, log = result.metrics, result.log
    fired = np.flatnonzero(log["triggered"].to_numpy())
    gaps = np.diff(fired)
    assert m["min_interval_steps"] == gaps.min() >= 1
    assert m["mean_interval_steps"] == pytest.approx(gaps.mean())
    assert gaps.max() <= 12 and gaps.max() > 5  # intervals past the horizon happen
    assert 0 < m["solve_cpu_s"] < m["controller_cpu_s"]
    assert 0 < m["observer_cpu_s"] < m["controller_cpu_s"]
