"""The loop as standard FMI components (docs/design.md §8): the controller FMU (pythonfmu),
the SSP archive, and libcosim as an independent master, each against ``mwmr run``."""

from __future__ import annotations

import json
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave
from fmpy.validation import validate_fmu

from fmi_system.export import controller_fmu, disturbance_fmu, system_archive
from fmi_system.runtime import CONTROLLER_INPUTS
from mwmr.cli import main
from mwmr.master import run_scenario
from plant_fmu.instance import PlantInstance, recording_callbacks
from scenarios import load_scenario

CONTROLLER = "smo-hetmpc"
DELAYED = ["controller.delay_steps=1"]
STATUS_ERROR = 3


@pytest.fixture(scope="module")
def scenario():
    return load_scenario("lemniscate", DELAYED)


@pytest.fixture(scope="module")
def ctrl_fmu(scenario, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("ctrl") / "controller.fmu"
    path.write_bytes(controller_fmu(scenario, CONTROLLER, scenario.controller_model()))
    return path


@pytest.fixture(scope="module")
def ssp(scenario, fmu_path, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("ssp") / "loop.ssp"
    path.write_bytes(system_archive(scenario, CONTROLLER, scenario.controller_model(),
                                    fmu_path, duration=40.0))
    return path


class ControllerSlave:
    """The controller FMU through FMPy, with its log messages."""

    def __init__(self, fmu: Path, unzip_dir: str | None = None) -> None:
        self.md = read_model_description(str(fmu))
        self.refs = {v.name: v.valueReference for v in self.md.modelVariables}
        self.messages: list[tuple[int, str, str]] = []
        self._callbacks = recording_callbacks(self.messages)
        self.slave = FMU2Slave(guid=self.md.guid, unzipDirectory=unzip_dir or extract(str(fmu)),
                               modelIdentifier=self.md.coSimulation.modelIdentifier,
                               instanceName="controller")
        self.slave.instantiate(callbacks=self._callbacks, loggingOn=True)

    def start(self, **parameters: float) -> None:
        self.slave.setupExperiment(startTime=0.0)
        self.slave.enterInitializationMode()
        if parameters:
            self.slave.setReal([self.refs[k] for k in parameters], list(parameters.values()))
        self.slave.exitInitializationMode()

    def set_inputs(self, values) -> None:
        self.slave.setReal([self.refs[n] for n in CONTROLLER_INPUTS], list(values))

    def get(self, *names: str) -> list[float]:
        return self.slave.getReal([self.refs[n] for n in names])

    def errors(self) -> list[str]:
        return [m for s, _c, m in self.messages if s >= STATUS_ERROR]

    def close(self) -> None:
        self.slave.terminate()
        self.slave.freeInstance()


def measured(outputs) -> list[float]:
    """Plant outputs (OUTPUTS order) as the controller FMU's inputs."""
    y = np.asarray(outputs)
    return [*y[0:3], *y[10:14], *y[6:10]]


def test_controller_fmu_validates_with_units_and_descriptions(ctrl_fmu, scenario):
    assert validate_fmu(str(ctrl_fmu)) == []
    md = read_model_description(str(ctrl_fmu))
    by_name = {v.name: v for v in md.modelVariables}
    assert {n for n, v in by_name.items() if v.causality == "input"} == set(CONTROLLER_INPUTS)
    outputs = {n for n, v in by_name.items() if v.causality == "output"}
    assert {"tau1", "tau4", "triggered", "qp_failed", "fx_hat", "fy_hat", "fw_hat"} <= outputs
    assert by_name["m"].causality == "parameter" and by_name["m"].unit == "kg"
    assert float(by_name["m"].start) == scenario.controller_model().m
    assert by_name["Jz"].unit == "kg.m2" and by_name["tau1"].unit == "N.m"
    assert all(v.description for v in md.modelVariables)
    assert "Python" in md.description and "mwmr" in md.description
    with zipfile.ZipFile(ctrl_fmu) as z:
        config = json.loads(z.read("resources/mwmr_system.json"))
    assert config["controller"] == CONTROLLER
    assert config["scenario"]["controller"]["delay_steps"] == 1


def test_disturbance_fmu_validates(scenario, tmp_path):
    path = tmp_path / "disturbance.fmu"
    path.write_bytes(disturbance_fmu(scenario))
    assert validate_fmu(str(path)) == []


def test_fmpy_loop_of_plant_and_controller_fmus_matches_mwmr_run(ctrl_fmu, scenario, fmu_path):
    """Plant FMU + controller FMU in a plain FMPy loop (the controller's output reaches the
    plant one step later) against ``mwmr run`` with ``delay_steps = 1``, 3 s."""
    steps = 30
    short = scenario.with_overrides(**{"simulation.duration": steps * 0.1})
    reference = run_scenario(short, CONTROLLER, progress=False).log
    disturbance = short.disturbance.evaluate(short.simulation.times())
    ctrl = ControllerSlave(ctrl_fmu)
    ctrl.start()
    plant = PlantInstance(fmu_path, short.plant.fmu_start_values())
    poses, triggered = [], []
    try:
        for k in range(steps):
            y = plant.outputs()
            poses.append(y[0:3])
            ctrl.set_inputs(measured(y))
            tau = ctrl.get("tau1", "tau2", "tau3", "tau4")  # computed in the step before
            ctrl.slave.doStep(k * 0.1, 0.1)
            triggered.append(ctrl.slave.getInteger([ctrl.refs["triggered"]])[0])
            plant.step([*tau, *disturbance[k]], k * 0.1, 0.1)
    finally:
        plant.close()
        ctrl.close()
    assert triggered == reference["triggered"].tolist()
    assert sum(triggered) >= 10
    np.testing.assert_allclose(poses, reference[["x_true", "y_true", "phi_true"]], atol=1e-9,
                               rtol=0)


def test_controller_fmu_refuses_bad_inputs_with_a_message_and_stays_usable(ctrl_fmu, fmu_path,
                                                                          scenario):
    """pythonfmu has no fmi2Error from Python: a refused step is fmi2Discard with the
    reason logged at status error (docs/design.md §8.1); the next good step works."""
    ctrl = ControllerSlave(ctrl_fmu)
    ctrl.start()
    plant = PlantInstance(fmu_path, scenario.plant.fmu_start_values())
    try:
        good = measured(plant.outputs())
        bad = list(good)
        bad[1] = float("nan")
        ctrl.set_inputs(bad)
        with pytest.raises(FMICallException, match="discard"):
            ctrl.slave.doStep(0.0, 0.1)
        assert any("input y = nan" in m for m in ctrl.errors()), ctrl.messages
        with pytest.raises(FMICallException, match="discard"):
            ctrl.set_inputs(good)
            ctrl.slave.doStep(0.0, 0.05)
        assert any("expected T = 0.1 s" in m for m in ctrl.errors())
        ctrl.slave.doStep(0.0, 0.1)
        assert ctrl.slave.getInteger([ctrl.refs["triggered"]]) == [1]
        assert np.all(np.isfinite(ctrl.get("tau1", "tau2", "tau3", "tau4")))
    finally:
        plant.close()
        ctrl.close()


def test_controller_fmu_refuses_a_bad_parameter_naming_it(ctrl_fmu):
    ctrl = ControllerSlave(ctrl_fmu)
    try:
        ctrl.start(m=-1.0)
        ctrl.set_inputs([2.5, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0])
        with pytest.raises(FMICallException, match="discard"):
            ctrl.slave.doStep(0.0, 0.1)
        assert any("parameter m: expected" in m for m in ctrl.errors()), ctrl.messages
    finally:
        ctrl.close()


IMPORT_PROBE = """
import os
import sys
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from plant_fmu.instance import recording_callbacks
sys.modules["fmi_system"] = None  # this Python cannot import the mwmr package's FMI part
md = read_model_description({fmu!r})
messages = []
callbacks = recording_callbacks(messages)
slave = FMU2Slave(guid=md.guid, unzipDirectory=extract({fmu!r}),
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName="c")
try:
    slave.instantiate(callbacks=callbacks, loggingOn=True)
    print("INSTANTIATED")
except Exception as exc:
    print("REFUSED", type(exc).__name__)
for status, _category, text in messages:
    print("LOG", status, text.replace("\\n", " "))
sys.stdout.flush()
os._exit(0)  # not pythonfmu's teardown, which can abort at exit (docs/design.md §8.1)
"""


def test_controller_fmu_without_the_project_fails_at_instantiation_with_the_reason(ctrl_fmu):
    out = subprocess.run([sys.executable, "-c", IMPORT_PROBE.format(fmu=str(ctrl_fmu))],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "REFUSED" in out.stdout and "INSTANTIATED" not in out.stdout
    log = [line for line in out.stdout.splitlines() if line.startswith("LOG")]
    assert any("needs the mwmr Python package" in line and "pip install mwmr" in line
               for line in log), out.stdout


def test_libcosim_runs_the_ssp_like_mwmr_run_with_one_step_delay(ssp, scenario, tmp_path):
    """40 s of the lemniscate: same trigger instants, pose within 1e-9 m."""
    assert main(["cosim", str(ssp), "--out", str(tmp_path / "cosim"), "--quiet"]) == 0
    cosim = pd.read_csv(tmp_path / "cosim" / "log.csv")
    metrics = json.loads((tmp_path / "cosim" / "metrics.json").read_text())
    reference = run_scenario(scenario.with_overrides(**{"simulation.duration": 40.0}),
                             CONTROLLER, progress=False).log
    assert list(cosim.columns) == list(reference.columns)
    assert len(cosim) == len(reference) == 400
    assert metrics["complete"] and metrics["master"] == "libcosim"
    assert metrics["triggers"] == int(reference["triggered"].sum()) > 40
    np.testing.assert_array_equal(cosim["triggered"], reference["triggered"])
    for axis in ("x", "y", "phi"):
        np.testing.assert_allclose(cosim[f"{axis}_true"], reference[f"{axis}_true"],
                                   atol=1e-9, rtol=0)
    np.testing.assert_allclose(cosim[["fx", "fy", "fw"]], reference[["fx", "fy", "fw"]],
                               atol=1e-12, rtol=0)


def test_without_the_delay_mwmr_run_differs_from_libcosim(ssp, scenario, tmp_path):
    """The like-for-like comparison above needs delay_steps = 1: without it the poses part
    by far more than the tolerance."""
    assert main(["cosim", str(ssp), "--out", str(tmp_path / "c"), "--quiet",
                 "--duration", "5"]) == 0
    cosim = pd.read_csv(tmp_path / "c" / "log.csv")
    undelayed = run_scenario(scenario.with_overrides(**{"simulation.duration": 5.0,
                                                        "controller.delay_steps": 0}),
                             CONTROLLER, progress=False).log
    assert np.max(np.abs(cosim["x_true"] - undelayed["x_true"])) > 1e-3


def _rewrite(ssp: Path, out: Path, change) -> Path:
    """A copy of ``ssp`` with ``change(name, data) -> data or None (drop)`` applied."""
    with zipfile.ZipFile(ssp) as src, zipfile.ZipFile(out, "w") as dst:
        for name in src.namelist():
            data = change(name, src.read(name))
            if data is not None:
                dst.writestr(name, data)
    return out


def _cosim_error(ssp: Path, tmp_path: Path, capsys) -> str:
    assert main(["cosim", str(ssp), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    return err


def test_cosim_refuses_an_ssp_naming_a_missing_fmu(ssp, tmp_path, capsys):
    broken = _rewrite(ssp, tmp_path / "b.ssp",
                      lambda n, d: None if n == "resources/disturbance.fmu" else d)
    err = _cosim_error(broken, tmp_path, capsys)
    assert "component 'disturbance'" in err and "resources/disturbance.fmu" in err


def test_cosim_refuses_an_ssp_naming_a_wrong_variable(ssp, tmp_path, capsys):
    def change(name, data):
        if name == "SystemStructure.ssd":
            return data.replace(b'endConnector="tau3"', b'endConnector="torque3"')
        return data

    err = _cosim_error(_rewrite(ssp, tmp_path / "b.ssp", change), tmp_path, capsys)
    assert "'torque3'" in err and "plant.fmu" in err


def test_cosim_refuses_a_controller_fmu_whose_scenario_does_not_load(ssp, tmp_path, capsys):
    def bad_controller(fmu: bytes) -> bytes:
        src_path, dst_path = tmp_path / "c_in.fmu", tmp_path / "c_out.fmu"
        src_path.write_bytes(fmu)

        def change(name, data):
            if name == "resources/mwmr_system.json":
                config = json.loads(data)
                config["scenario"]["controller"]["horizon"] = -3
                return json.dumps(config).encode()
            return data

        return _rewrite(src_path, dst_path, change).read_bytes()

    broken = _rewrite(ssp, tmp_path / "b.ssp", lambda n, d: bad_controller(d)
                      if n == "resources/controller.fmu" else d)
    err = _cosim_error(broken, tmp_path, capsys)
    assert "controller.fmu: its scenario does not load" in err and "horizon" in err


def test_export_commands_write_whole_files_and_refuse_bad_out(tmp_path, capsys):
    out = tmp_path / "ctrl.fmu"
    assert main(["export-controller", "lemniscate", "--controller", "eso-etmpc",
                 "--out", str(out)]) == 0
    assert validate_fmu(str(out)) == []
    assert main(["export-controller", "lemniscate", "--out", str(tmp_path / "ctrl.zip")]) == 2
    assert "expected a file name ending in .fmu" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exit_:
        main(["export-system", "lemniscate", "--controller", "open-loop",
              "--out", str(tmp_path / "x.ssp")])
    assert exit_.value.code == 2
    assert "needs a closed-loop controller" in capsys.readouterr().err
    assert main(["export-system", "lemniscate", "--out", str(tmp_path / "x.ssp"),
                 "--set", "controller.horizon=0"]) == 2
    assert "controller.horizon" in capsys.readouterr().err
    assert not (tmp_path / "x.ssp").exists()


def test_cosim_real_time_paces_the_run_to_the_wall_clock(ssp, tmp_path):
    """Free-running, the loop runs about 20x faster than real time on this machine; paced,
    1 s of simulated time takes about 1 s."""
    assert main(["cosim", str(ssp), "--out", str(tmp_path / "rt"), "--quiet", "--real-time",
                 "--duration", "1"]) == 0
    metrics = json.loads((tmp_path / "rt" / "metrics.json").read_text())
    assert metrics["real_time"] is True and metrics["steps"] == 10
    assert 0.3 < metrics["real_time_factor"] < 1.5


def test_cosim_refuses_an_ssp_binding_an_invalid_controller_parameter(ssp, tmp_path, capsys):
    def change(name, data):
        if name != "SystemStructure.ssd":
            return data
        at = data.index(b'<ssv:Parameter name="Jz">', data.index(b'name="controller"'))
        start = data.index(b'value="', at) + len(b'value="')
        return data[:start] + b"-1.6" + data[data.index(b'"', start):]

    err = _cosim_error(_rewrite(ssp, tmp_path / "b.ssp", change), tmp_path, capsys)
    assert "component 'controller': parameter Jz: expected a number > 0, got -1.6" in err
