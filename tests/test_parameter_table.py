"""The parameter table of plant_fmu/reference.py is the one source of the robot's parameters:
model.c's start values, modelDescription.xml's units, starts and descriptions, RobotParams,
the scenario's [plant] section and identification's parameter list all agree with it."""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET
from dataclasses import fields
from pathlib import Path

import pytest

from identification.regression import PARAM_NAMES
from plant_fmu.reference import IDENTIFIED, PARAMETER, PARAMETERS, Friction, RobotParams
from scenarios import PlantSettings

SRC = Path(__file__).resolve().parents[1] / "plant_fmu"


def model_c_parameters() -> dict[str, float]:
    """``{name: start}`` of every KIND_PARAMETER entry in model.c's variable tables."""
    text = (SRC / "src" / "model.c").read_text()
    found = re.findall(r'\[VR_\w+\]\s*=\s*\{"(\w+)",\s*KIND_PARAMETER,\s*([-+0-9.eE]+)\}', text)
    return {name: float(start) for name, start in found}


def xml_parameters() -> dict[str, dict[str, str]]:
    root = ET.parse(SRC / "modelDescription.xml").getroot()
    out = {}
    for var in root.iter("ScalarVariable"):
        if var.get("causality") != "parameter":
            continue
        typ = next(iter(var))
        out[var.get("name")] = {"description": var.get("description", ""),
                                "unit": typ.get("unit", ""), "start": typ.get("start"),
                                "type": typ.tag}
    return out


def test_model_c_start_values_follow_the_table():
    c = model_c_parameters()
    assert list(c) == [p.name for p in PARAMETERS]
    for p in PARAMETERS:
        assert c[p.name] == p.default, p.name


def test_model_description_follows_the_table():
    xml = xml_parameters()
    assert list(xml) == [p.name for p in PARAMETERS]
    for p in PARAMETERS:
        entry = xml[p.name]
        assert entry["unit"] == p.unit, p.name
        assert float(entry["start"]) == p.default, p.name
        assert entry["description"] == p.description, p.name
        assert entry["type"] == ("Integer" if p.bound == "choice" else "Real"), p.name


def test_robot_params_and_scenario_section_follow_the_table():
    robot = RobotParams()
    values = robot.values()
    physical = [n for n in PARAMETER if n in values]
    assert list(values) == physical  # same names, table order, fc expanded to fc1..fc4
    for name in physical:
        assert values[name] == PARAMETER[name].default, name
    assert {f.name for f in fields(RobotParams)} == {
        "fc" if n.startswith("fc") else n for n in physical}
    plant = PlantSettings()
    assert list(plant.fmu_start_values()) == [p.name for p in PARAMETERS]
    assert plant.robot() == robot
    for p in PARAMETERS:
        assert p.description in PlantSettings.model_fields[p.name].description


def test_bounds_of_the_table_are_the_scenario_rules():
    for p in PARAMETERS:
        if p.bound == "positive":
            with pytest.raises(ValueError):
                PlantSettings(**{p.name: 0.0})
        elif p.bound == "nonnegative":
            assert PlantSettings(**{p.name: 0.0}).fmu_start_values()[p.name] == 0.0
            with pytest.raises(ValueError):
                PlantSettings(**{p.name: -1e-9})
        elif p.bound == "finite":
            with pytest.raises(ValueError):
                PlantSettings(**{p.name: float("inf")})


def test_identified_parameters_are_inertias_then_friction():
    assert PARAM_NAMES == IDENTIFIED
    assert IDENTIFIED == ("m", "Jz", "Jw", "D_theta", *Friction.FEEDFORWARD_PARAMETERS)
