"""The co-simulation master, the composed controllers and ``mwmr run`` (real FMU, real QPs)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest

from controller.compose import Measurement, build_controller
from mwmr.cli import main
from mwmr.master import LOG_COLUMNS, RunError, run_scenario
from plant_fmu.reference import RobotParams
from scenarios.loader import load_scenario, scenario_path


@pytest.fixture(scope="module")
def nodist(tmp_path_factory):
    out = tmp_path_factory.mktemp("nodist")
    scenario = load_scenario(scenario_path("lemniscate_nodist"))
    return run_scenario(scenario, "mpc", out, progress=False), out


def test_tracks_lemniscate_without_disturbance(nodist):
    result, out = nodist
    m = result.metrics
    log = result.log
    # The start is 0.5 m off the reference in x (2.5 vs 3.0). With 2 N m per wheel the
    # robot can accelerate at 4 tau / (r m_eff) = 5.7 m/s^2, so the offset is gone within
    # about 1 s: the transient adds at most 0.5 m * 1 s to IAE x. After it the tracking error
    # stays at millimetres: 160 s * 2 mm = 0.32 m s. Hence IAE x < 0.5 + 0.32, IAE y < 0.32.
    assert m["iae"]["x"] < 0.82
    assert m["iae"]["y"] < 0.32
    late = log[log.time >= 3.0]
    assert np.abs(late.x_true - late.x_ref).max() < 5e-3
    assert np.abs(late.y_true - late.y_ref).max() < 5e-3
    taus = log[["tau1", "tau2", "tau3", "tau4"]].to_numpy()
    assert np.all(np.abs(taus) <= 2.0 + 1e-12)
    assert m["triggers"] == m["steps"] == 1600
    assert m["qp_failures"] == 0
    # files: a log with the documented columns and the metrics of docs/design.md §5
    assert list(pd.read_csv(out / "log.csv").columns) == LOG_COLUMNS
    saved = json.loads((out / "metrics.json").read_text())
    for key in ("controller", "steps", "triggers", "iae", "ise", "mpc_solve_ms",
                "controller_cpu_s", "wall_s", "qp_failures"):
        assert key in saved
    assert set(saved["mpc_solve_ms"]) == {"median", "p95", "max"}


def test_disturbed_lemniscate_trigger_ordering(paper_comparison):
    m = paper_comparison
    # Periodic MPC solves at every step: exactly the 160 s / 0.1 s = 1600 steps of the run.
    assert m["mpc"]["triggers"] == m["mpc"]["steps"] == 1600
    # ETMPC skips the steps where the plant stays within etmpc_epsilon of its last
    # prediction, so it solves strictly fewer times; HETMPC also waits while the error is
    # small or settled (C and F of eq. 20): strictly fewer again (the paper's ordering
    # MPC > ETMPC > HETMPC).
    assert m["etmpc"]["triggers"] < m["mpc"]["triggers"]
    assert m["hetmpc"]["triggers"] < m["etmpc"]["triggers"]
    for name in m:
        assert m[name]["qp_failures"] == 0


def test_no_interval_longer_than_horizon(paper_comparison_logs):
    for name, log in paper_comparison_logs.items():
        instants = np.flatnonzero(log["triggered"].to_numpy())
        assert instants[0] == 0
        assert np.diff(instants).max() <= 5, name


def test_sensor_noise_is_seeded(tmp_path):
    scenario = load_scenario(scenario_path("lemniscate"),
                             ["simulation.duration=3", "sensors.pose_noise=[0.001,0.001,0.002]",
                              "sensors.encoder_counts=4096"])
    a = run_scenario(scenario, "smo-hetmpc", progress=False).log
    b = run_scenario(scenario, "smo-hetmpc", progress=False).log
    pd.testing.assert_frame_equal(a.drop(columns="solve_ms"), b.drop(columns="solve_ms"))
    noise = (a.x - a.x_true).to_numpy()
    assert 0.0005 < noise.std() < 0.002
    quantum = 2 * np.pi / 4096
    theta = a[["theta1", "theta2", "theta3", "theta4"]].to_numpy()
    assert np.allclose(theta / quantum, np.round(theta / quantum), atol=1e-9)


def test_qp_failure_continues_with_stored_sequence(monkeypatch):
    """A solver failure (injected: Clarabel does not fail on this QP by itself) is counted;
    the controller applies the rest of its stored sequence, then holds."""
    import cvxpy

    scenario = load_scenario(scenario_path("lemniscate"))
    ctrl = build_controller("mpc", scenario, RobotParams())
    meas = Measurement(pose=np.array([2.5, 0.0, 0.0]), theta=np.zeros(4),
                       wheel_speed=np.zeros(4), wheel_speed_avg=np.zeros(4))
    ctrl.reset(meas)
    first = ctrl.step(0, meas)
    assert first.triggered and not first.qp_failed
    stored = ctrl._sequence.copy()

    def fail(*_a, **_k):
        raise cvxpy.error.SolverError("injected")

    monkeypatch.setattr(ctrl.mpc.problem, "solve", fail)  # the MPC is shared: undone after
    for k in range(1, 8):
        res = ctrl.step(k, meas)
        assert res.triggered and res.qp_failed
        expected = stored[min(k, 4)]  # the stored sequence, then hold its last input
        assert np.allclose(res.tau, expected)  # wheels at rest: no friction feed-forward
    assert ctrl.qp_failures == 7


def test_fmu_error_flushes_log_and_exits_1(tmp_path, capsys):
    # A viscous coefficient of 1000 N m s/rad with 0.1 s fixed RK4 sub-steps (rel_tol = 0) is a
    # real numerical blow-up inside the FMU: it reports a non-finite state and doStep returns
    # fmi2Error.
    out = tmp_path / "run"
    rc = main(["run", "lemniscate", "--controller", "mpc", "--out", str(out), "--quiet",
               "--set", "plant.D_theta=1000", "--set", "plant.h_max=0.1",
               "--set", "plant.rel_tol=0"])
    assert rc == 1
    err = capsys.readouterr().err
    assert "FMU error at t =" in err and "non-finite" in err
    log = pd.read_csv(out / "log.csv")
    assert len(log) >= 1 and list(log.columns) == LOG_COLUMNS
    metrics = json.loads((out / "metrics.json").read_text())  # written last, says why
    assert metrics["complete"] is False and "FMU error at t =" in metrics["reason"]
    assert metrics["steps"] == len(log) and metrics["controller"] == "mpc"
    assert not list(out.glob("fig*.png"))  # no figures of an incomplete run


def test_run_error_from_api():
    scenario = load_scenario(scenario_path("lemniscate"),
                             ["plant.D_theta=1000", "plant.h_max=0.1", "plant.rel_tol=0"])
    with pytest.raises(RunError, match="non-finite"):
        run_scenario(scenario, "mpc", progress=False)


def test_killed_run_leaves_readable_log(tmp_path):
    out = tmp_path / "killed"
    proc = subprocess.Popen(
        [sys.executable, "-m", "mwmr.cli", "run", "lemniscate", "--controller", "mpc",
         "--out", str(out), "--quiet"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    log_file = out / "log.csv"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if log_file.exists() and log_file.read_text().count("\n") > 200:
            break
        time.sleep(0.1)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    log = pd.read_csv(log_file)
    assert 200 <= len(log) < 1600
    assert not log.isna().drop(columns="solve_ms").any().any()
    assert np.allclose(np.diff(log.time), 0.1)


@pytest.mark.parametrize("args, key", [
    (["--set", "simulation.durration=5"], "simulation.durration"),
    (["--set", "simulation.duration=fast"], "simulation.duration"),
    (["--set", "simulation.step=-0.1"], "simulation.step"),
    (["--set", "reference.x=__import__('os').system('true')"], "reference.x"),
    (["--set", "disturbance.fx=foo(t)"], "disturbance.fx"),
])
def test_bad_scenario_exits_2(args, key, capsys):
    rc = main(["run", "lemniscate", "--controller", "mpc", "--out", "/nonexistent", *args])
    assert rc == 2
    err = capsys.readouterr().err
    assert "lemniscate.toml" in err and key in err
    assert err.count("\n") == 1


def test_bad_scenario_file_exits_2(tmp_path, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text('[reference]\nx = "0"\ny = "0"\nphi = "0"\n[simulation]\nspeed = 3\n')
    assert main(["run", str(bad), "--controller", "mpc", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "bad.toml" in err and "simulation.speed" in err


def test_params_file(tmp_path, capsys):
    params = tmp_path / "p.toml"
    params.write_text("m = 22.0\nmass = 3\n")
    assert main(["run", "lemniscate", "--controller", "mpc", "--out", str(tmp_path / "o"),
                 "--params", str(params)]) == 2
    assert "p.toml" in capsys.readouterr().err


def test_cli_help_lists_commands(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    text = capsys.readouterr().out
    for command in ("build-fmu", "info", "run", "compare", "montecarlo", "identify",
                    "estimators"):
        assert command in text


def test_controller_names(capsys, tmp_path):
    with pytest.raises(SystemExit) as exc:
        main(["run", "lemniscate", "--controller", "foo-mpc", "--out", str(tmp_path)])
    assert exc.value.code == 2
    assert "unknown controller 'foo-mpc'" in capsys.readouterr().err
    # any OBSERVER-TRIGGER composes, e.g. the ESO inside HETMPC
    assert main(["run", "lemniscate", "--controller", "eso-hetmpc", "--quiet",
                 "--set", "simulation.duration=5", "--out", str(tmp_path / "eh")]) == 0
    saved = json.loads((tmp_path / "eh" / "metrics.json").read_text())
    assert saved["controller"] == "eso-hetmpc" and saved["steps"] == 50


@pytest.mark.parametrize("solver", ["DAQP", "CLARABEL"])
def test_a_shared_mpc_gives_the_runs_of_a_fresh_one(solver):
    """A process shares one MPC per settings where that changes no result
    (controller.compose.shared_mpc): a run after other runs on it logs exactly what a run on
    a freshly built MPC logs. Through CVXPY only without warm start."""
    import controller.compose as compose

    scenario = load_scenario(scenario_path("lemniscate"), [
        "simulation.duration=12", f"controller.solver={solver}",
        f"controller.warm_start={'false' if solver == 'CLARABEL' else 'true'}"])
    compose._cached_mpc.cache_clear()
    fresh = run_scenario(scenario, "hetmpc", progress=False).log
    run_scenario(scenario.with_overrides(**{"plant.x0": 2.7}), "mpc", progress=False)
    again = run_scenario(scenario, "hetmpc", progress=False).log
    assert compose._cached_mpc.cache_info().hits == 2
    pd.testing.assert_frame_equal(fresh.drop(columns="solve_ms"),
                                  again.drop(columns="solve_ms"), check_exact=True)
    params, c = scenario.controller_model(), scenario.controller
    warm = c.model_copy(update={"solver": "CLARABEL", "warm_start": True})
    assert compose.shared_mpc(params, warm, 0.1) is not compose.shared_mpc(params, warm, 0.1)
