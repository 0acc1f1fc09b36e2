"""Studies keep finished work (docs/design.md §5.5): trials.csv grows as trials arrive, an
interrupted study resumes, worker deaths are bounded per trial, a controller whose every trial
fails still gets its place in the summary and the figure, an unreachable scheduler is one
line."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import cloudpickle
import dask
import distributed  # noqa: F401 - loads its config defaults before dask.config.set below
import pandas as pd
import pytest

from mwmr.cli import main
from mwmr.montecarlo import montecarlo
from mwmr.parallel import MAX_CHUNK, Job, chunks, run_job, run_many
from scenarios import load_scenario

cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the workers get kill_mpc itself


def test_interrupted_study_keeps_its_trials_and_resume_finishes_it(tmp_path):
    out = tmp_path / "mc"
    argv = [sys.executable, "-m", "mwmr.cli", "montecarlo", "lemniscate", "--trials", "6",
            "--controllers", "smo-hetmpc", "--workers", "1", "--quiet", "--out", str(out),
            "--set", "simulation.duration=20"]
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        trials = out / "trials.csv"
        if trials.exists() and len(trials.read_text().splitlines()) >= 3:  # header + 2 trials
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    out_text, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, (proc.returncode, out_text, err)
    kept = pd.read_csv(out / "trials.csv")
    assert 2 <= len(kept) < 6 and kept["error"].isna().all()
    assert not (out / "summary.json").exists()

    resume = subprocess.run([*argv, "--resume"], capture_output=True, text=True, timeout=180)
    assert resume.returncode == 0, resume.stderr
    assert f"kept {len(kept)} finished trial(s)" in resume.stdout
    final = pd.read_csv(out / "trials.csv")
    assert final["trial"].tolist() == [1, 2, 3, 4, 5, 6]
    pd.testing.assert_frame_equal(final.drop(columns="wall_s").iloc[:len(kept)],
                                  kept.drop(columns="wall_s"))
    fresh = montecarlo(load_scenario("lemniscate", ["simulation.duration=20"]),
                       tmp_path / "fresh", trials=6, controllers=["smo-hetmpc"], workers=1,
                       progress=False)
    assert json.loads((out / "summary.json").read_text()) == json.loads(json.dumps(fresh))


def test_interrupted_study_on_two_workers_ends_with_one_line(tmp_path):
    # the workers get the interrupt too and their tasks are cancelled under them: no
    # traceback from a worker, no log line per cancelled task
    out = tmp_path / "mc"
    argv = [sys.executable, "-m", "mwmr.cli", "montecarlo", "lemniscate", "--trials", "40",
            "--controllers", "hetmpc", "--workers", "2", "--quiet", "--out", str(out),
            "--set", "simulation.duration=60"]
    # its own process group, signalled whole: what Ctrl-C in a terminal does
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        trials = out / "trials.csv"
        if trials.exists() and len(trials.read_text().splitlines()) >= 5:
            break
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert err.splitlines() == ["mwmr: interrupted; logs written so far are on disk"], err
    assert 4 <= len(pd.read_csv(out / "trials.csv")) < 40


def test_resume_refuses_a_folder_of_another_study(tmp_path, capsys):
    args = ["montecarlo", "lemniscate", "--trials", "1", "--controllers", "mpc", "--workers",
            "1", "--quiet", "--out", str(tmp_path), "--set", "simulation.duration=0.5"]
    assert main(args) == 0
    capsys.readouterr()
    assert main([*args, "--set", "simulation.seed=3", "--resume"]) == 2
    err = capsys.readouterr().err
    assert "holds a study with another scenario" in err and len(err.splitlines()) == 1


def kill_mpc(scenario_data, controller, out_dir, params, fmu, keep_log):
    """A job that kills its worker process whenever it runs the periodic MPC."""
    if controller == "mpc":
        os._exit(1)
    return run_job(scenario_data, controller, out_dir, params, fmu, keep_log)


def test_a_job_that_keeps_killing_its_worker_fails_alone(tmp_path):
    scenario = load_scenario("lemniscate", ["simulation.duration=1"])
    seen = []
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        results = run_many([Job(scenario, "smo-hetmpc"), Job(scenario, "mpc"),
                            Job(scenario, "hetmpc")], workers=2, progress=False,
                           on_result=lambda i, r: seen.append(i), task=kill_mpc)
    assert sorted(seen) == [0, 1, 2]
    assert results[1]["metrics"] is None
    assert "its worker died 1 time(s)" in results[1]["error"]
    assert "allowed-failures" in results[1]["error"]
    for good in (results[0], results[2]):
        assert good["error"] is None and good["metrics"]["steps"] == 10


def test_a_task_of_several_jobs_that_kills_its_worker_is_split_into_single_jobs(tmp_path):
    # 16 jobs on 2 workers: the first Dask task runs jobs 0 and 1 (chunks). When job 1 has
    # killed its worker, the task is split into one task per job, run one at a time: job 0
    # runs again on its own and succeeds; job 1 fails alone. With allowed-failures 0 a job
    # of another task that Dask had queued on the dying worker fails with it (Dask's own
    # rule, also for single jobs).
    scenario = load_scenario("lemniscate", ["simulation.duration=1"])
    jobs = [Job(scenario, "smo-hetmpc"), Job(scenario, "mpc"),
            *[Job(scenario, "hetmpc")] * 14]
    assert chunks(len(jobs), 2)[0] == range(2)
    seen = []
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        results = run_many(jobs, workers=2, progress=False,
                           on_result=lambda i, r: seen.append(i), task=kill_mpc)
    assert sorted(seen) == list(range(16))
    assert results[1]["metrics"] is None and "its worker died 1 time(s)" in results[1]["error"]
    assert results[0]["error"] is None and results[0]["metrics"]["steps"] == 10
    for other in results[2:]:
        assert (other["error"] is None and other["metrics"]["steps"] == 10
                or "its worker died 1 time(s)" in other["error"])


def test_chunks_cover_the_jobs_and_shrink_to_single_jobs():
    for n, workers in ((1, 2), (16, 2), (180, 2), (180, 1), (1000, 8)):
        parts = chunks(n, workers)
        assert [i for part in parts for i in part] == list(range(n))
        sizes = [len(part) for part in parts]
        assert sizes == sorted(sizes, reverse=True) and sizes[-1] == 1
        assert max(sizes) <= MAX_CHUNK
    assert len(chunks(180, 2)) == 42  # Dask's cost per task paid 42 times, not 180
    with pytest.raises(ValueError, match="workers must be >= 1"):
        chunks(10, 0)
    assert run_many([], workers=2, progress=False) == []  # no cluster for no jobs


def test_every_trial_failing_still_gives_a_summary_and_a_figure(tmp_path, capsys):
    out = tmp_path / "mc"
    assert main(["montecarlo", "lemniscate", "--trials", "2", "--controllers", "mpc",
                 "--workers", "1", "--quiet", "--out", str(out), "--set",
                 "simulation.duration=0.5", "--set", "controller.solver=CLARABEL", "--set",
                 "controller.Q=[1e300,1e300,1e300,1,1,1]"]) == 0
    text = capsys.readouterr().out
    assert "every one of its 2 trials failed" in text
    summary = json.loads((out / "summary.json").read_text())
    assert summary == {"mpc": {"trials_ok": 0, "trials_failed": 2, "triggers": None,
                               "iae": None, "ise": None}}
    rows = pd.read_csv(out / "trials.csv")
    assert rows["error"].str.contains("MPC solves failed").all()
    assert (out / "fig7_montecarlo.png").stat().st_size > 1000


def test_unreachable_scheduler_is_one_line(tmp_path, capsys):
    assert main(["montecarlo", "lemniscate", "--trials", "1", "--quiet", "--out",
                 str(tmp_path), "--scheduler", "tcp://127.0.0.1:9"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("mwmr: error: --scheduler tcp://127.0.0.1:9: cannot connect")
    assert len(err.splitlines()) == 1


@pytest.mark.parametrize("study", [["compare"], ["montecarlo", "--trials", "1"]])
def test_a_second_study_into_a_busy_folder_is_refused(tmp_path, study):
    from mwmr.runfolder import run_folder

    with run_folder(tmp_path, ()):
        out = subprocess.run([sys.executable, "-m", "mwmr.cli", *study, "lemniscate",
                              "--quiet", "--out", str(tmp_path)], capture_output=True,
                             text=True, timeout=60)
    assert out.returncode == 2 and "in use by another run" in out.stderr


def _imported() -> bool:
    return "cvxpy" in sys.modules and "mwmr.master" in sys.modules


@pytest.mark.skipif(sys.platform != "linux", reason="workers are forked on Linux only")
def test_local_workers_start_with_the_simulation_imported():
    """Local workers are forked after the simulation's modules are imported (a spawned one
    imports them first, seconds per worker): before any task they have them, also when
    their nannies have restarted them (as after a worker's death)."""
    from dask.distributed import Client

    from mwmr.parallel import LOCAL_CLUSTER_INTERVALS, _local_cluster

    def intervals() -> dict:
        return {key: dask.config.get(key) for key in LOCAL_CLUSTER_INTERVALS}

    with _local_cluster(2) as cluster, Client(cluster) as client:
        assert all(client.run(_imported).values())
        client.restart()
        assert all(client.run(_imported).values())
        # the workers run their periodic checks at the cluster's intervals
        assert list(client.run(intervals).values()) == [LOCAL_CLUSTER_INTERVALS] * 2


def test_a_forked_process_does_not_hold_the_run_folders_lock(tmp_path):
    """A process forked while a run holds its folder (a local worker) closes its copy of
    the lock: once the run ends, the folder is free although the child still lives."""
    from mwmr.runfolder import FolderBusy, run_folder

    read, write = os.pipe()
    started_r, started_w = os.pipe()
    with run_folder(tmp_path / "R", []):
        pid = os.fork()
        if pid == 0:  # the child: say it runs, wait until the parent released the folder
            os.write(started_w, b"s")
            os.read(read, 1)
            os._exit(0)
        os.read(started_r, 1)   # the child's at-fork handlers have run
        with pytest.raises(FolderBusy):   # the parent itself still holds it, as before
            with run_folder(tmp_path / "R", []):
                pass
    try:
        with run_folder(tmp_path / "R", []):
            pass
    finally:
        os.write(write, b"x")
        os.waitpid(pid, 0)


@pytest.mark.parametrize("workers", ["1", "2"])
def test_a_missing_compiler_ends_the_study_with_one_line(tmp_path, fmu_path, workers):
    """The DAQP path's kernel cannot be built where the jobs run (no C compiler, the plant
    FMU already built): the study ends at once with the build's line and exit 1, serially or
    on Dask, with no traceback (a Dask worker would log one for a raised error)."""
    cache = tmp_path / "cache"
    cache.mkdir()
    (cache / fmu_path.name).write_bytes(fmu_path.read_bytes())
    env = {**os.environ, "MWMR_CACHE": str(cache), "PATH": os.path.dirname(sys.executable),
           "PYTHONPATH": os.pathsep.join(sys.path)}
    env.pop("CC", None)
    proc = subprocess.run(
        [sys.executable, "-m", "mwmr.cli", "montecarlo", "lemniscate", "--trials", "2",
         "--controllers", "etmpc", "--workers", workers, "--quiet", "--out",
         str(tmp_path / "mc"), "--set", "simulation.duration=1",
         "--set", "controller.solver=DAQP"],
        capture_output=True, text=True, env=env, timeout=120)
    assert proc.returncode == 1, proc.stderr
    assert proc.stderr.strip().splitlines() == [
        "mwmr: no C compiler found (looked for $CC, cc, gcc, clang): install gcc, e.g. "
        "`apt install gcc`"]


FORK_DURING_A_LOG_WRITE = """
import logging, multiprocessing, threading, time
from mwmr.parallel import guard_forks

class SlowStream:  # a stream with its own lock, held through a slow write
    def __init__(self):
        self.lock = threading.Lock()
    def write(self, text):
        with self.lock:
            time.sleep(0.5)
    def flush(self):
        with self.lock:
            pass

log = logging.getLogger("slow")
log.addHandler(logging.StreamHandler(SlowStream()))
log.propagate = False
guard_forks()
threading.Thread(target=log.warning, args=("thread",)).start()
time.sleep(0.1)  # that thread is inside the write now
child = multiprocessing.get_context("fork").Process(target=log.warning, args=("child",))
child.start()
child.join(10)
print("hung" if child.is_alive() else f"exit {child.exitcode}")
if child.is_alive():
    child.kill()
"""


def test_a_worker_forked_during_another_threads_log_write_does_not_hang():
    """A local Dask worker is forked while the client's event loop may be logging from its
    own thread; the child would inherit the stream's lock taken and hang on its first log
    line (it did once in CI, under pytest's log capture). guard_forks makes the fork wait
    for the write; without it this child hangs."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    proc = subprocess.run([sys.executable, "-c", FORK_DURING_A_LOG_WRITE], capture_output=True,
                          text=True, env=env, timeout=60)
    assert proc.stdout.split() == ["exit", "0"], proc.stdout + proc.stderr
