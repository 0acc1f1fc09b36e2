"""Scenario files (TOML) with their validated loader and the safe expression parser.

Typical use::

    from scenarios import load_scenario
    sc = load_scenario("lemniscate", overrides=["simulation.duration=20"])
    sc.reference.evaluate(sc.simulation.times())   # (N, 3) reference poses
"""

from .expressions import ALLOWED_NAMES, Expression, ExpressionError, parse_expression
from .loader import (
    SCENARIO_DIR,
    ControllerConfig,
    DisturbanceConfig,
    ObserverConfig,
    PlantConfig,
    ReferenceConfig,
    Scenario,
    ScenarioError,
    SensorsConfig,
    SimulationConfig,
    TriggerConfig,
    available_scenarios,
    load_scenario,
    parse_override,
    scenario_path,
)

__all__ = [
    "ALLOWED_NAMES",
    "SCENARIO_DIR",
    "ControllerConfig",
    "DisturbanceConfig",
    "Expression",
    "ExpressionError",
    "ObserverConfig",
    "PlantConfig",
    "ReferenceConfig",
    "Scenario",
    "ScenarioError",
    "SensorsConfig",
    "SimulationConfig",
    "TriggerConfig",
    "available_scenarios",
    "load_scenario",
    "parse_expression",
    "parse_override",
    "scenario_path",
]
