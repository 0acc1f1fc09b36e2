"""Scenario files (TOML) with their validated loader and the safe expression parser.

Typical use::

    from scenarios import load_scenario
    sc = load_scenario("lemniscate", overrides=["simulation.duration=20"])
    sc.reference.evaluate(sc.simulation.times())   # (N, 3) reference poses
"""

from .expressions import ALLOWED_NAMES, Expression, ExpressionError, parse_expression
from .loader import (
    SCENARIO_DIR,
    SECTIONS,
    DisturbanceSettings,
    ExcitationSettings,
    PlantSettings,
    ReferenceSettings,
    Scenario,
    ScenarioError,
    SensorsSettings,
    SimulationSettings,
    available_scenarios,
    load_scenario,
    parse_override,
    scenario_path,
)

__all__ = [
    "ALLOWED_NAMES",
    "SCENARIO_DIR",
    "SECTIONS",
    "DisturbanceSettings",
    "ExcitationSettings",
    "Expression",
    "ExpressionError",
    "PlantSettings",
    "ReferenceSettings",
    "Scenario",
    "ScenarioError",
    "SensorsSettings",
    "SimulationSettings",
    "available_scenarios",
    "load_scenario",
    "parse_expression",
    "parse_override",
    "scenario_path",
]
