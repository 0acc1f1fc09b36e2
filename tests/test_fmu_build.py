"""Build, packaging and model description of the plant FMU (docs/design.md §3)."""

from __future__ import annotations

import csv
import ctypes
import shutil
import subprocess
import sys
import time
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmpy.model_description import read_build_description
from fmpy.validation import validate_fmu

import plant_fmu.build as build
from plant_fmu.build import BuildError, build_fmu, fmi_platform
from plant_fmu.info import format_table, variables_table

PARAMETERS = ["m", "Jz", "Jw", "D_theta", "fc1", "fc2", "fc3", "fc4", "fs", "w_s", "r", "L", "l",
              "w_eps", "model_variant", "h_max", "rel_tol", "x0", "y0", "phi0", "vx0", "vy0",
              "vphi0"]
INPUTS = {"tau1": "N.m", "tau2": "N.m", "tau3": "N.m", "tau4": "N.m",
          "fx": "m/s", "fy": "m/s", "fw": "rad/s"}
OUTPUTS = {"x": "m", "y": "m", "phi": "rad", "vx": "m/s", "vy": "m/s", "vphi": "rad/s",
           **{f"w{i}": "rad/s" for i in range(1, 5)}, **{f"theta{i}": "rad" for i in range(1, 5)}}


def test_validate_fmu_reports_nothing(fmu_path: Path) -> None:
    assert validate_fmu(str(fmu_path)) == []


@pytest.mark.parametrize("interface", ["CoSimulation", "ModelExchange"])
def test_fmpy_command_line_simulates(fmu_path: Path, tmp_path: Path, interface: str) -> None:
    out = tmp_path / "result.csv"
    torques = [a for i in range(1, 5) for a in (f"tau{i}", "0.5")]  # equal torques: +x
    proc = subprocess.run(
        [sys.executable, "-m", "fmpy", "simulate", str(fmu_path), "--interface-type", interface,
         "--validate", "--start-values", "vx0", "0.3", *torques, "--output-file", str(out)],
        capture_output=True, text=True, timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    with out.open() as fh:
        rows = list(csv.DictReader(fh))
    assert float(rows[-1]["time"]) == pytest.approx(10.0)  # DefaultExperiment stopTime
    assert float(rows[0]["vx"]) == pytest.approx(0.3)
    assert float(rows[-1]["x"]) > 0.0


def test_contract_variables_and_capabilities(fmu_info) -> None:
    md = fmu_info.md
    assert md.fmiVersion == "2.0"
    assert md.coSimulation.modelIdentifier == "MWMR"
    assert md.modelExchange.modelIdentifier == "MWMR"
    for kind in (md.coSimulation, md.modelExchange):
        assert kind.canGetAndSetFMUstate and kind.canSerializeFMUstate
    assert md.coSimulation.canHandleVariableCommunicationStepSize
    assert md.numberOfContinuousStates == 10
    var = {v.name: v for v in md.modelVariables}
    for name in PARAMETERS:
        assert var[name].causality == "parameter", name
        assert var[name].start is not None, name
    for name, unit in INPUTS.items():
        assert (var[name].causality, var[name].unit) == ("input", unit), name
    for name, unit in OUTPUTS.items():
        assert (var[name].causality, var[name].unit) == ("output", unit), name
    # every Real has a declared unit and a description
    for v in md.modelVariables:
        assert v.description, v.name
        if v.type == "Real":
            assert v.unit in {u.name for u in md.unitDefinitions}, v.name
    states = [d.variable.derivative.name for d in md.derivatives]
    assert states == ["x", "y", "phi", "vx", "vy", "vphi", "theta1", "theta2", "theta3", "theta4"]
    assert md.defaultExperiment.stepSize == "0.1"


def test_archive_layout_and_cache(fmu_path: Path) -> None:
    t0 = time.perf_counter()
    again = build_fmu()
    assert again == fmu_path
    assert time.perf_counter() - t0 < 0.5  # cache hit, no compiler run
    plat, ext = fmi_platform()
    names = set(zipfile.ZipFile(fmu_path).namelist())
    assert {"modelDescription.xml", f"binaries/{plat}/MWMR{ext}", "sources/model.c",
            "sources/model.h", "sources/fmi2_layer.c", "sources/buildDescription.xml",
            "sources/fmi2/fmi2Functions.h", "sources/fmi2/fmi2FunctionTypes.h",
            "sources/fmi2/fmi2TypesPlatform.h"} <= names


def test_out_copies_the_fmu(tmp_path: Path, fmu_path: Path) -> None:
    into_dir = build_fmu(out=tmp_path)
    assert into_dir == tmp_path / "MWMR.fmu"
    named = build_fmu(out=tmp_path / "sub" / "plant.fmu")
    assert named.read_bytes() == fmu_path.read_bytes() == into_dir.read_bytes()


@pytest.fixture
def private_tree(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Path:
    """A copy of src/ and modelDescription.xml that build.py is pointed at, own cache."""
    root = tmp_path / "plant_fmu"
    shutil.copytree(build.SRC_DIR, root / "src")
    shutil.copy(build.MODEL_DESCRIPTION, root / "modelDescription.xml")
    monkeypatch.setattr(build, "PACKAGE_DIR", root)
    monkeypatch.setattr(build, "SRC_DIR", root / "src")
    monkeypatch.setattr(build, "MODEL_DESCRIPTION", root / "modelDescription.xml")
    monkeypatch.setenv("MWMR_CACHE", str(tmp_path / "cache"))
    return root


def test_source_change_triggers_rebuild(private_tree: Path) -> None:
    first = build_fmu()
    assert first.parent == private_tree.parent / "cache"
    model_c = private_tree / "src" / "model.c"
    model_c.write_text(model_c.read_text() + "\n/* edited */\n")
    second = build_fmu()
    assert second != first and first.is_file() and second.is_file()
    with zipfile.ZipFile(second) as zf:
        assert b"/* edited */" in zf.read("sources/model.c")
    header = private_tree / "src" / "fmi2" / "fmi2TypesPlatform.h"
    header.write_text(header.read_text() + "\n")
    assert build_fmu() not in {first, second}   # headers count too
    assert not list((private_tree.parent / "cache").glob(".tmp-*"))  # no leftovers


def test_compiler_failure_reports_stderr(private_tree: Path) -> None:
    model_c = private_tree / "src" / "model.c"
    model_c.write_text(model_c.read_text() + "\nthis is not C;\n")
    with pytest.raises(BuildError) as err:
        build_fmu()
    assert "compiling the plant FMU failed" in str(err.value)
    assert "model.c" in str(err.value) and "error" in str(err.value)


def test_guid_mismatch_is_a_build_error(private_tree: Path) -> None:
    xml = private_tree / "modelDescription.xml"
    xml.write_text(xml.read_text().replace("{6d9157db", "{00000000"))
    with pytest.raises(BuildError, match="GUID mismatch"):
        build_fmu()


def test_no_compiler_says_what_to_install(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.setenv("PATH", str(tmp_path))  # an empty directory
    with pytest.raises(BuildError) as err:
        build_fmu(force=True)
    message = str(err.value)
    assert "\n" not in message
    assert "no C compiler found" in message and "install gcc" in message


def test_sources_in_the_fmu_rebuild_it(fmu_path: Path, tmp_path: Path) -> None:
    """The sources/ folder is complete: compile it as buildDescription.xml says, load it."""
    with zipfile.ZipFile(fmu_path) as zf:
        zf.extractall(tmp_path)
    (config,) = read_build_description(str(tmp_path), validate=True)
    (fileset,) = config.sourceFileSets
    src = tmp_path / "sources"
    lib = tmp_path / "rebuilt.so"
    cmd = [*build.find_compiler(), "-shared", "-fPIC", "-O2", "-o", str(lib)]
    cmd += [f"-I{src / d}" for d in fileset.includeDirectories]
    cmd += [str(src / f) for f in fileset.sourceFiles] + ["-lm"]
    subprocess.run(cmd, check=True, capture_output=True)
    dll = ctypes.CDLL(str(lib))
    dll.fmi2GetVersion.restype = ctypes.c_char_p
    assert dll.fmi2GetVersion() == b"2.0"


def test_info_table(fmu_path: Path) -> None:
    rows = variables_table(fmu_path)
    by_name = {r["name"]: r for r in rows}
    assert set(PARAMETERS) | set(INPUTS) | set(OUTPUTS) <= set(by_name)
    assert by_name["tau1"]["unit"] == "N.m" and by_name["m"]["start"] == "20.0"
    assert by_name["x"]["start"] == ""  # calculated from x0
    text = format_table(rows)
    lines = text.splitlines()
    assert lines[0].split() == ["name", "causality", "variability", "unit", "start",
                                "description"]
    assert len(lines) == len(rows) + 2
    assert any(line.startswith("Jz ") and "kg.m2" in line for line in lines)


def test_start_values_match_the_model_description(make_plant, fmu_info) -> None:
    """The C variable table and modelDescription.xml agree on value references and starts."""
    plant = make_plant()
    for v in fmu_info.md.modelVariables:
        if v.start is None:
            continue
        if v.type == "Integer":
            assert plant.fmu.getInteger([v.valueReference]) == [int(v.start)], v.name
        else:
            assert plant.fmu.getReal([v.valueReference]) == [float(v.start)], v.name


def test_names_match_the_c_variable_table(make_plant, fmu_info) -> None:
    """Setting NaN through each settable Real's value reference names that variable."""
    plant = make_plant()
    settable = [v for v in fmu_info.md.modelVariables
                if v.type == "Real" and (v.causality in {"parameter", "input"}
                                         or v.initial == "exact")]
    assert len(settable) == 22 + 7 + 4
    for v in settable:
        with pytest.raises(FMICallException):
            plant.fmu.setReal([v.valueReference], [np.nan])
        assert f"value of {v.name} is not finite" in plant.errors()[-1], v.name
    # the calculated variables cannot be set at all
    for name in ("x", "w1", "der(vx)"):
        with pytest.raises(FMICallException):
            plant.fmu.setReal([fmu_info.vr[name]], [0.0])
        assert f"{name} (" in plant.errors()[-1]
