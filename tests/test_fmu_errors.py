"""Bad calls answer fmi2Error with a message through the logger callback, and the process
(and, where it makes sense, the instance) carries on (docs/design.md §3)."""

from __future__ import annotations

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException  # fmpy.fmi2 raises the class defined in fmi1
from fmpy.fmi2 import FMU2Slave

from plant_fmu.reference import TOLERANCE_RANGE

FMI2_ERROR = 3
T = 0.1


def _rejected(plant, call, *args, match: str) -> None:
    """call(*args) raises fmi2Error and the last error message contains match."""
    n_before = len(plant.errors())
    with pytest.raises(FMICallException) as err:
        call(*args)
    assert err.value.status == FMI2_ERROR
    errors = plant.errors()
    assert len(errors) == n_before + 1, errors
    assert match in errors[-1], errors[-1]
    status, category, _ = [m for m in plant.messages if m[0] >= FMI2_ERROR][-1]
    assert (status, category) == (FMI2_ERROR, "logStatusError")


def _still_steps(plant) -> None:
    plant.step([0.5] * 4 + [0.0] * 3, T)
    assert np.all(np.isfinite(plant.get()))


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("name", ["tau1", "fy"])
def test_non_finite_input(make_plant, name: str, value: float) -> None:
    plant = make_plant()
    plant.initialize()
    before = plant.get(plant.INPUT_NAMES)
    vr = plant.vrs(["tau2", name])
    _rejected(plant, plant.fmu.setReal, vr, [1.0, value], match=f"value of {name} is not finite")
    assert np.array_equal(plant.get(plant.INPUT_NAMES), before)  # nothing was set
    _still_steps(plant)


@pytest.mark.parametrize(("name", "value", "match"), [
    ("m", -1.0, "mass m = -1 kg must be positive"),
    ("m", 0.0, "mass m = 0 kg must be positive"),
    ("Jz", -0.5, "yaw inertia Jz = -0.5"),
    ("Jz", 0.0, "yaw inertia Jz = 0"),
    ("Jw", -1e-3, "wheel inertia Jw = -0.001"),
    ("h_max", 0.0, "h_max = 0 s must be positive"),
    ("rel_tol", -1e-6, "rel_tol = -1e-06 must be 0 (fixed-step RK4) or in [1e-13, 0.01]"),
    ("rel_tol", 1e-14, "rel_tol = 1e-14 must be 0 (fixed-step RK4) or in [1e-13, 0.01]"),
    ("rel_tol", 0.5, "rel_tol = 0.5 must be 0 (fixed-step RK4) or in [1e-13, 0.01]"),
])
def test_invalid_parameter_at_initialization(make_plant, name, value, match) -> None:
    plant = make_plant()
    plant.fmu.setupExperiment(startTime=0.0)
    plant.fmu.enterInitializationMode()
    plant.fmu.setReal(plant.vrs([name]), [value])
    _rejected(plant, plant.fmu.exitInitializationMode, match=match)
    assert "fmi2ExitInitializationMode: invalid parameter" in plant.errors()[-1]
    # still in initialization mode: fix the value and carry on
    plant.fmu.setReal(plant.vrs([name]), [{"h_max": 0.01, "rel_tol": 1e-8}.get(name, 2.0)])
    plant.fmu.exitInitializationMode()
    _still_steps(plant)


@pytest.mark.parametrize("rel_tol", TOLERANCE_RANGE)
def test_rel_tol_range_ends_are_accepted(make_plant, rel_tol: float) -> None:
    """model.c's REL_TOL_MIN and REL_TOL_MAX are the parameter table's TOLERANCE_RANGE."""
    plant = make_plant()
    plant.initialize({"rel_tol": rel_tol})
    _still_steps(plant)


def test_adaptive_step_count_is_capped(make_plant) -> None:
    """A spin of 1e7 rad/s turns the velocity at ~3e6 rad/s (the gyroscopic term): an
    oscillation that rel_tol = 1e-11 resolves only in millions of steps per 0.1 s, explicit
    or implicit. doStep gives up after 1e6 with a message, unchanged. (The former case here,
    D_theta = 1e9 N m s/rad, is stiff but not oscillating: the Rosenbrock method of §3.3
    steps through it, tests/test_fmu_stiff.py.)"""
    plant = make_plant()
    plant.initialize({"vphi0": 1e7, "vx0": 0.1})
    before = plant.get()
    _rejected(plant, plant.fmu.doStep, 0.0, T, match="needs more than 1e+06 sub-steps at "
              "rel_tol = 1e-11")
    assert np.array_equal(plant.get(), before)


def test_invalid_model_variant(make_plant) -> None:
    plant = make_plant()
    plant.fmu.enterInitializationMode()
    plant.fmu.setInteger(plant.vrs(["model_variant"]), [2])
    _rejected(plant, plant.fmu.exitInitializationMode, match="model_variant = 2")


@pytest.mark.parametrize("step", [0.0, -0.1, np.nan])
def test_non_positive_communication_step(make_plant, step: float) -> None:
    plant = make_plant()
    plant.initialize()
    _rejected(plant, plant.fmu.doStep, 0.0, step, match="communicationStepSize")
    _still_steps(plant)


def test_do_step_at_the_wrong_time(make_plant) -> None:
    plant = make_plant()
    plant.initialize()
    _rejected(plant, plant.fmu.doStep, 0.3, T, match="differs from the FMU time 0 s")
    plant.step(np.zeros(7), T)                  # 0 -> 0.1
    _rejected(plant, plant.fmu.doStep, 0.0, T, match="currentCommunicationPoint = 0 s")
    plant.fmu.doStep(0.1 + 1e-12, T)           # rounding-level differences are accepted
    plant.time = 0.2 + 1e-12
    _still_steps(plant)


def test_calls_in_the_wrong_state(make_plant) -> None:
    plant = make_plant()
    _rejected(plant, plant.fmu.doStep, 0.0, T, match="not allowed in state Instantiated")
    plant.initialize()
    _rejected(plant, plant.fmu.setReal, plant.vrs(["m"]), [30.0],
              match="m (fixed parameter) cannot be set in state StepComplete")
    _rejected(plant, plant.fmu.setInteger, plant.vrs(["model_variant"]), [1],
              match="model_variant (fixed parameter) cannot be set")
    _rejected(plant, plant.fmu.getReal, [999], match="unknown Real value reference 999")
    _rejected(plant, plant.fmu.deSerializeFMUstate, b"not a state", match="a state has")
    _still_steps(plant)
    plant.fmu.terminate()
    _rejected(plant, plant.fmu.doStep, plant.time, T, match="not allowed in state Terminated")


def test_wrong_guid_is_refused_with_a_message(make_plant, fmu_info) -> None:
    plant = make_plant()  # only for its logger callbacks
    fmu = FMU2Slave(guid="{wrong}", unzipDirectory=fmu_info.unzip_dir, modelIdentifier="MWMR",
                    instanceName="bad")
    with pytest.raises(Exception, match="Failed to instantiate"):
        fmu.instantiate(callbacks=plant.callbacks)
    assert "GUID {wrong} does not match" in plant.errors()[-1]
    fmu.freeLibrary()
    plant.initialize()  # the process and the other instance live on
    _still_steps(plant)


def test_debug_logging_reports_calls_only_when_enabled(make_plant) -> None:
    plant = make_plant()
    plant.initialize()
    plant.step(np.zeros(7), T)
    assert plant.messages == []                 # quiet by default
    plant.fmu.setDebugLogging(True, ["logCalls"])
    plant.step(np.zeros(7), T)
    assert any(m == "fmi2DoStep" for _, _, m in plant.messages)
    _rejected(plant, plant.fmu.setDebugLogging, True, ["logNonsense"],
              match="unknown log category 'logNonsense'")


FREE_TWICE = """
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from plant_fmu.instance import recording_callbacks
md = read_model_description({fmu!r})
messages = []
callbacks = recording_callbacks(messages)
unzip = extract({fmu!r})
slaves = [FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier="MWMR",
                    instanceName=name) for name in ("first", "second")]
for slave in slaves:
    slave.instantiate(callbacks=callbacks)
first, second = slaves
first.freeInstance()
first.fmi2FreeInstance(first.component)   # the same instance again
second.setupExperiment(startTime=0.0)      # the other instance is untouched
second.freeInstance()
print("ALIVE")
for status, category, text in messages:
    print(status, category, text)
"""


def test_a_second_free_of_an_instance_is_refused_with_a_message(fmu_path) -> None:
    """fmi2FreeInstance twice on one instance: a message, not a double free (a subprocess,
    so that a crash could not take the test run with it)."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", FREE_TWICE.format(fmu=str(fmu_path))],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()
    assert lines[0] == "ALIVE"
    assert lines[1:] == [f"{FMI2_ERROR} logStatusError fmi2FreeInstance: instance first was "
                         "freed already; this call is ignored"]
