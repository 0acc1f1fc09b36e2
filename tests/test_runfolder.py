"""A run's folder is one unit: locked, cleared of an earlier run, complete or saying why."""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mwmr.cli import main
from mwmr.master import LOG_COLUMNS, float_fields

SHORT = ["--set", "simulation.duration=3", "--quiet"]


def cli(*args: str, env_extra: str = "") -> subprocess.Popen:
    code = f"import sys{env_extra}\nfrom mwmr.cli import main\nsys.exit(main({list(args)!r}))"
    return subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def test_second_run_into_a_busy_folder_exits_2_naming_the_holder(tmp_path, fmu_path):
    out = tmp_path / "R"
    first = cli("run", "lemniscate", "--controller", "mpc", "--out", str(out), "--quiet",
                "--no-plots")
    lock = out / ".mwmr.lock"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and not (out / "log.csv").exists():
        time.sleep(0.05)
    second = cli("run", "lemniscate", "--controller", "hetmpc", "--out", str(out), "--quiet")
    _, err = second.communicate(timeout=60)
    assert second.returncode == 2
    assert f"in use by another run (pid {first.pid}" in err and err.count("\n") == 1
    first.communicate(timeout=120)
    assert first.returncode == 0
    log = pd.read_csv(out / "log.csv")          # the first run's results, whole and unmixed
    assert len(log) == 1600 and list(log.columns) == LOG_COLUMNS
    assert json.loads((out / "metrics.json").read_text())["controller"] == "mpc"
    assert lock.exists()


def test_earlier_results_never_stand_beside_new_ones(tmp_path, capsys):
    out = tmp_path / "R"
    assert main(["run", "lemniscate", "--controller", "smo-hetmpc", "--out", str(out),
                 *SHORT]) == 0
    assert (out / "fig5_disturbance.png").exists()
    # another controller, complete: no Fig. 5 of the old run is left
    assert main(["run", "lemniscate", "--controller", "mpc", "--out", str(out), *SHORT]) == 0
    assert not (out / "fig5_disturbance.png").exists()
    assert json.loads((out / "metrics.json").read_text())["controller"] == "mpc"
    # a run that fails part-way: its own metrics say so, nothing of the earlier run remains
    assert main(["run", "lemniscate", "--controller", "etmpc", "--out", str(out), *SHORT,
                 "--set", "plant.D_theta=1000", "--set", "plant.h_max=0.1",
                 "--set", "plant.rel_tol=0"]) == 1
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["controller"] == "etmpc" and metrics["complete"] is False
    assert not list(out.glob("fig*.png"))
    assert len(pd.read_csv(out / "log.csv")) == metrics["steps"] < 30


def test_out_an_existing_file_is_one_line_exit_2(tmp_path, capsys):
    target = tmp_path / "file"
    target.write_text("keep me")
    assert main(["run", "lemniscate", "--out", str(target), *SHORT]) == 2
    err = capsys.readouterr().err
    assert "exists and is not a folder" in err and err.count("\n") == 1
    assert target.read_text() == "keep me"


def test_log_fields_read_back_as_the_same_floats():
    """The fast row formatter writes every float so that it reads back bit for bit (the
    shortest round-trip form, as repr), non-finite values included (as repr writes them)."""
    rng = np.random.default_rng(3)
    values = (rng.standard_normal(20000) * 10.0 ** rng.integers(-320, 300, 20000)).tolist()
    values += [0.0, -0.0, 5e-324, 1.7976931348623157e308, 0.1 + 0.2, 1e16, 1e-7]
    text = float_fields(values).split(",")
    assert len(text) == len(values)
    back = np.array([float(f) for f in text])
    assert np.array_equal(back.view(np.int64), np.array(values).view(np.int64))
    row = [1.5, float("nan"), -float("inf"), float("inf")]
    assert float_fields(row) == "1.5,nan,-inf,inf"
    assert pd.read_csv(io.StringIO("a,b,c,d\n" + float_fields(row))).iloc[0].tolist()[2] \
        == -np.inf


def test_write_error_ends_the_run_with_whole_rows(tmp_path, fmu_path):
    """A real refused write: the file-size limit (RLIMIT_FSIZE) makes the log's write fail
    with EFBIG part-way through the run (the FMU's extracted library, ~150 kB, fits under it)."""
    out = tmp_path / "R"
    limit = ("\nimport resource, signal\nsignal.signal(signal.SIGXFSZ, signal.SIG_IGN)\n"
             "resource.setrlimit(resource.RLIMIT_FSIZE, (300000, 300000))")
    run = cli("run", "lemniscate", "--controller", "mpc", "--out", str(out), "--quiet",
              "--no-plots", env_extra=limit)
    _, err = run.communicate(timeout=120)
    assert run.returncode == 1 and err.count("\n") == 1
    assert "cannot write" in err and "log.csv" in err
    text = (out / "log.csv").read_text()
    assert os.path.getsize(out / "log.csv") <= 300000 and text.endswith("\n")
    log = pd.read_csv(out / "log.csv")
    assert 10 < len(log) < 1600 and not log.drop(columns="solve_ms").isna().any().any()
    assert all(line.count(",") == len(LOG_COLUMNS) - 1 for line in text.splitlines())
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["complete"] is False and "cannot write" in metrics["reason"]


def test_metrics_are_standard_json_when_a_value_overflows(tmp_path, capsys):
    out = tmp_path / "R"
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        main(["run", "lemniscate", "--controller", "mpc", "--out", str(out), "--no-plots",
              "--set", "simulation.duration=1", "--set", "plant.x0=1e300", "--quiet"])
    # the overflow is reported in metrics.json, not as numpy's warning on the console
    assert not [w for w in caught if issubclass(w.category, RuntimeWarning)], caught

    def refuse(name):
        raise AssertionError(f"non-standard JSON constant {name}")

    metrics = json.loads((out / "metrics.json").read_text(), parse_constant=refuse)
    assert metrics["ise"]["x"] is None and "ise.x" in metrics["non_finite"]


def test_a_run_whose_every_qp_fails_exits_1(tmp_path, capsys):
    # Q = 1e300 makes every QP numerically unusable: the robot would only ever hold its input
    out = tmp_path / "R"
    code = main(["run", "lemniscate", "--controller", "mpc", "--out", str(out), "--no-plots",
                 "--quiet", "--set", "simulation.duration=2",
                 "--set", "controller.Q=[1e300, 1e300, 1e300, 1e300, 1e300, 1e300]"])
    err = capsys.readouterr().err
    assert code == 1 and "20 of 20 MPC solves failed" in err and err.count("\n") == 1
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["complete"] is False and metrics["qp_failures"] == 20


def test_max_qp_failures_sets_the_bar(tmp_path, capsys):
    args = ["run", "lemniscate", "--controller", "mpc", "--no-plots", "--quiet",
            "--set", "simulation.duration=2"]
    assert main([*args, "--out", str(tmp_path / "a"), "--max-qp-failures", "0"]) == 0
    assert json.loads((tmp_path / "a" / "metrics.json").read_text())["complete"] is True
    failing = [*args, "--set", "controller.Q=[1e300, 1e300, 1e300, 1e300, 1e300, 1e300]"]
    # the user accepts up to 100 failures: the run ends complete, its failures counted
    assert main([*failing, "--out", str(tmp_path / "b"), "--max-qp-failures", "100"]) == 0
    metrics = json.loads((tmp_path / "b" / "metrics.json").read_text())
    assert metrics["complete"] is True and metrics["qp_failures"] == 20


def test_identify_out_toml_would_overwrite_itself(tmp_path, capsys):
    log = tmp_path / "log.csv"
    log.write_text("time\n0\n")
    assert main(["identify", str(log), "--out", str(tmp_path / "fit.toml")]) == 2
    err = capsys.readouterr().err
    assert "expected the JSON report's name (e.g. fit.json)" in err
    assert not (tmp_path / "fit.toml").exists()


@pytest.mark.parametrize(("setting", "fragment"), [
    ("plant.h_max=1e-9", "fmu_substeps_per_step = 1e+08 > 1e+05 (simulation.step / plant.h_max)"),
    ("observer.smo.substeps=1000000000", "observer_substeps = 1e+09"),
    ("controller.horizon=10000", "horizon = 1e+04 > 200 (controller.horizon)"),
    ("simulation.duration=1e9", "steps = 1e+10 > 2e+06"),
])
def test_runs_that_cannot_finish_are_refused_with_the_numbers(tmp_path, capsys, setting,
                                                              fragment):
    out = tmp_path / "R"
    assert main(["run", "lemniscate", "--set", setting, "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert fragment in err and "--force" in err and err.count("\n") == 1
    assert not out.exists()


def test_force_runs_it_and_the_fmu_caps_a_step(tmp_path, capsys):
    """With --force the estimate is skipped; the FMU itself refuses a communication step of
    more than a million sub-steps, so a doStep always returns quickly."""
    out = tmp_path / "R"
    code = main(["run", "lemniscate", "--set", "plant.h_max=1e-9", "--set",
                 "simulation.duration=1", "--force", "--no-plots", "--quiet", "--out", str(out)])
    assert code == 1
    assert "more than 1e+06 sub-steps" in capsys.readouterr().err
    assert json.loads((out / "metrics.json").read_text())["steps"] == 1  # refused at once


@pytest.mark.parametrize("command", [["compare"], ["montecarlo", "--trials", "1"],
                                     ["pareto", "--points", "1"], ["estimators", "--quick"]])
def test_a_study_into_a_file_is_refused_before_it_runs(tmp_path, capsys, command):
    target = tmp_path / "file"
    target.write_text("keep me")
    code = main([command[0], "lemniscate", "--out", str(target), *command[1:], "--quiet",
                 "--workers", "1"])
    err = capsys.readouterr().err
    assert code == 2 and "exists and is not a folder" in err and err.count("\n") == 1
    assert target.read_text() == "keep me"


def test_mwmr_cache_that_is_a_file_is_one_line_exit_2(tmp_path):
    cache = tmp_path / "cache"
    cache.write_text("not a folder")
    out = subprocess.run([sys.executable, "-m", "mwmr.cli", "run", "lemniscate", "--out",
                          str(tmp_path / "r"), "--quiet"], capture_output=True, text=True,
                         env={**os.environ, "MWMR_CACHE": str(cache)}, timeout=120)
    assert out.returncode == 2
    assert out.stderr.strip() == (f"mwmr: error: MWMR_CACHE={cache}: the FMU cache must be a "
                                  "folder, and this is a file")


def test_ctrl_c_during_start_up_is_one_line(tmp_path):
    """SIGINT while the console command is still importing its numerical packages (before
    its first line runs, Python's own start-up answers). The signal goes as soon as numpy's
    extension is mapped into the process: the command has parsed its arguments and is
    importing, whatever the machine's load."""
    mwmr = Path(sys.executable).with_name("mwmr")
    proc = subprocess.Popen([str(mwmr), "run", "lemniscate", "--out", str(tmp_path / "r"),
                             "--quiet"], stderr=subprocess.PIPE, text=True)
    maps = Path(f"/proc/{proc.pid}/maps")
    deadline = time.monotonic() + 60
    while "_multiarray_umath" not in maps.read_text() and time.monotonic() < deadline:
        time.sleep(0.005)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130
    assert "Traceback" not in err and err.strip().startswith("mwmr: interrupted")
