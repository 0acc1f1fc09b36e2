"""The master's plant instance (plant_fmu/instance.py): a process unpacks an FMU once and
reuses the loaded library for its next instances, with the results of a fresh one
(docs/design.md §3.5)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from plant_fmu.instance import PlantError, PlantInstance
from plant_fmu.reference import sinusoidal_inputs


def _run(fmu_path, start: dict[str, float], steps: int = 30) -> np.ndarray:
    plant = PlantInstance(fmu_path, start)
    try:
        rows = []
        for k, inputs in enumerate(sinusoidal_inputs(steps, 0.1)):
            rows.append(plant.outputs())
            plant.step(inputs, k * 0.1, 0.1)
        return np.array(rows)
    finally:
        plant.close()


def test_a_second_instance_reuses_the_slave_and_repeats_the_first_bit_for_bit(fmu_path):
    first = _run(fmu_path, {"m": 18.0})
    plant = PlantInstance(fmu_path, {"m": 18.0})
    slave = plant.slave
    plant.close()
    plant.close()  # a second close does nothing
    again = PlantInstance(fmu_path, {"m": 18.0})
    try:
        assert again.slave is slave
        # the closed instance cannot drive the slave it gave away
        with pytest.raises(PlantError, match="closed"):
            plant.step([0.0] * 7, 0.0, 0.1)
        with pytest.raises(PlantError, match="closed"):
            plant.outputs()
        assert again.outputs()[0] == 0.0
    finally:
        again.close()
    np.testing.assert_array_equal(_run(fmu_path, {"m": 18.0}), first)
    # the reused instance starts from its own start values, not the last run's
    assert not np.array_equal(_run(fmu_path, {"m": 25.0}), first)


def test_an_instance_refused_at_initialization_leaves_the_next_one_working(fmu_path):
    try:
        PlantInstance(fmu_path, {"m": -1.0})
    except PlantError as exc:
        assert "mass m" in str(exc)
    else:
        raise AssertionError("a negative mass was accepted")
    assert np.isfinite(_run(fmu_path, {}, steps=3)).all()


def test_two_live_instances_are_independent(fmu_path):
    a, b = PlantInstance(fmu_path, {}), PlantInstance(fmu_path, {"x0": 1.0})
    try:
        assert a.slave is not b.slave
        a.step(sinusoidal_inputs(1, 0.1)[0], 0.0, 0.1)
        assert b.outputs()[0] == 1.0
    finally:
        a.close()
        b.close()


def test_the_extracted_folder_is_removed_at_exit_and_a_forked_child_unpacks_its_own(
        fmu_path):
    """The parent's folder outlives its child, forked by multiprocessing as a local Dask
    worker is (such a child ends without running atexit), which uses and removes its own."""
    script = textwrap.dedent(f"""
        import multiprocessing, os
        from plant_fmu.instance import PlantInstance, _LOADED

        def child(queue):
            PlantInstance({str(fmu_path)!r}, {{}}).close()
            queue.put([e.unzipdir for e in _LOADED.values() if e.pid == os.getpid()][0])

        if __name__ == "__main__":
            PlantInstance({str(fmu_path)!r}, {{}}).close()
            (parent,) = [e.unzipdir for e in _LOADED.values()]
            ctx = multiprocessing.get_context("fork")
            queue = ctx.Queue()
            proc = ctx.Process(target=child, args=(queue,))
            proc.start()
            mine = queue.get(timeout=30)
            proc.join(30)
            print(mine, os.path.exists(mine), parent, os.path.isdir(parent), flush=True)
    """)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         env=env, timeout=60, check=True).stdout.split()
    child, child_left, parent, parent_kept = out
    assert child != parent
    assert child_left == "False"  # the child removed its folder when it ended
    assert parent_kept == "True"  # and left its parent's alone
    assert not os.path.exists(parent)  # removed when the parent exited
