"""Runs on a real Dask cluster (a `dask scheduler` and a `dask worker` process) whose worker
has its own cache folder: the plant FMU travels with the work."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mwmr.montecarlo import montecarlo
from scenarios import load_scenario


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def cluster(tmp_path):
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    worker_cache = tmp_path / "worker-cache"
    env = {**os.environ, "MWMR_CACHE": str(worker_cache)}
    scheduler = subprocess.Popen(
        [sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
         "--port", str(port), "--no-dashboard"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    worker = subprocess.Popen(
        [sys.executable, "-m", "distributed.cli.dask_worker", address, "--nworkers", "1",
         "--nthreads", "1", "--no-dashboard"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, cwd=tmp_path)
    try:
        from dask.distributed import Client

        deadline = time.monotonic() + 60
        while True:
            try:
                with Client(address, timeout=5) as client:
                    client.wait_for_workers(1, timeout=60)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.5)
        yield address, worker_cache
    finally:
        for proc in (worker, scheduler):
            proc.terminate()
        for proc in (worker, scheduler):
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()


def test_worker_with_its_own_cache_gets_the_fmu_and_matches_serial(cluster, tmp_path,
                                                                   fmu_path: Path):
    address, worker_cache = cluster
    scenario = load_scenario("lemniscate", ["simulation.duration=4"])
    remote = montecarlo(scenario, tmp_path / "remote", trials=2, controllers=["smo-hetmpc"],
                        scheduler=address, progress=False)
    serial = montecarlo(scenario, tmp_path / "serial", trials=2, controllers=["smo-hetmpc"],
                        workers=1, progress=False)
    assert remote == serial
    received = list((worker_cache / "received").glob("MWMR-*.fmu"))
    assert len(received) == 1 and received[0].read_bytes() == fmu_path.read_bytes()
