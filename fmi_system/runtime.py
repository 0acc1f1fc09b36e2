"""What the exported FMUs compute, without FMI: the controller and the disturbance source.

The pythonfmu slaves in :mod:`fmi_system.slaves` are thin: they own the FMI variables and call
the steppers here, which build the same objects ``mwmr run`` uses (docs/design.md §8). Each
exported FMU carries its configuration as the resource :data:`CONFIG_FILE`: the scenario, fully
resolved (``--set`` and ``--params`` applied), and the controller's name.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from xml.etree.ElementTree import Element, SubElement

import numpy as np
from pydantic import ValidationError

from controller.compose import (
    Measurement,
    StepGrid,
    StepResult,
    build_controller,
    measure_wheel_speeds,
)
from fmi_system.errors import StepRefused
from plant_fmu.reference import PARAMETER, RobotParams
from scenarios.loader import PlantSettings, Scenario, expected_text, show_value

CONFIG_FILE = "mwmr_system.json"
"""Name of the configuration resource inside each exported FMU."""

POSE_INPUTS = ("x", "y", "phi")
ANGLE_INPUTS = ("theta1", "theta2", "theta3", "theta4")
SPEED_INPUTS = ("w1", "w2", "w3", "w4")
CONTROLLER_INPUTS = (*POSE_INPUTS, *ANGLE_INPUTS, *SPEED_INPUTS)
"""The controller FMU's inputs: measured pose, wheel angles and wheel speeds (the plant's
outputs of the same names)."""

TORQUES = ("tau1", "tau2", "tau3", "tau4")
DISTURBANCES = ("fx", "fy", "fw")
CONTROLLER_OUTPUTS = (*TORQUES, "fx_hat", "fy_hat", "fw_hat", "x_ref", "y_ref", "phi_ref",
                      "solve_ms")
"""The controller FMU's Real outputs."""
FLAGS = ("triggered", "qp_failed")
"""The controller FMU's Integer outputs, 0 or 1 (Integer, not Boolean: libcosim's time
series observer records Reals and Integers only)."""


@dataclass(frozen=True)
class Signal:
    """One FMI variable of an exported FMU: name, unit and description."""

    name: str
    unit: str
    description: str


SIGNALS: dict[str, Signal] = {s.name: s for s in (
    Signal("x", "m", "measured x position (world frame)"),
    Signal("y", "m", "measured y position (world frame)"),
    Signal("phi", "rad", "measured heading"),
    *(Signal(f"theta{i}", "rad", f"measured angle of wheel {i}") for i in range(1, 5)),
    *(Signal(f"w{i}", "rad/s", f"measured speed of wheel {i} (used only when "
             "speed_from_angles is false)") for i in range(1, 5)),
    *(Signal(f"tau{i}", "N.m", f"torque command of wheel {i}") for i in range(1, 5)),
    Signal("fx_hat", "m/s", "observer's estimate of the body-frame x disturbance"),
    Signal("fy_hat", "m/s", "observer's estimate of the body-frame y disturbance"),
    Signal("fw_hat", "rad/s", "observer's estimate of the yaw-rate disturbance"),
    Signal("x_ref", "m", "reference x position at the current step"),
    Signal("y_ref", "m", "reference y position at the current step"),
    Signal("phi_ref", "rad", "reference heading at the current step"),
    Signal("solve_ms", "ms", "wall time of this step's MPC solve (0 without a solve)"),
    Signal("triggered", "", "the MPC was solved at this step"),
    Signal("qp_failed", "", "this step's MPC solve failed (the stored plan is kept)"),
    Signal("fx", "m/s", "body-frame x velocity disturbance (eq. 35)"),
    Signal("fy", "m/s", "body-frame y velocity disturbance (eq. 35)"),
    Signal("fw", "rad/s", "yaw-rate disturbance (eq. 35)"),
    Signal("T", "s", "communication step the controller was designed for"),
    Signal("scale", "", "factor multiplying fx, fy and fw (eq. 36)"),
)}


def load_config(resources: str) -> dict:
    """The configuration resource (:data:`CONFIG_FILE`) of an exported FMU."""
    return json.loads((Path(resources) / CONFIG_FILE).read_text(encoding="utf-8"))


def controller_parameters(scenario: Scenario, params: RobotParams) -> dict[str, float]:
    """The controller FMU's tunable parameters and their start values.

    Parameters
    ----------
    scenario : Scenario
        The resolved scenario (its step is the parameter ``T``).
    params : RobotParams
        The controller's model of the robot (the scenario's, or ``--params``).

    Returns
    -------
    dict of str to float
        The robot model's parameters by FMU name (``model_variant`` an int), then ``T``.
    """
    return {**params.values(), "T": scenario.simulation.step}


def robot_from_values(values: dict[str, float]) -> RobotParams:
    """The controller's robot model from its FMU parameter values, each checked.

    Raises
    ------
    StepRefused
        A value outside its bound, with the parameter's name.
    """
    try:
        plant = PlantSettings.model_validate(
            {k: v for k, v in values.items() if k in PARAMETER})
    except ValidationError as exc:
        error = exc.errors()[0]
        name = ".".join(str(p) for p in error["loc"])
        raise StepRefused(f"parameter {name}: expected {expected_text(error)}, got "
                          f"{show_value(error['input'])}") from None
    return plant.robot()


def add_units(root: Element, units: dict[str, str]) -> Element:
    """Give the Real variables of a pythonfmu model description their units.

    pythonfmu writes no units; this adds ``unit`` to each ``Real`` element named in ``units``
    and the matching ``UnitDefinitions`` (after ``CoSimulation``, where the FMI 2.0 schema puts
    them).

    Parameters
    ----------
    root : xml.etree.ElementTree.Element
        The ``fmiModelDescription`` element.
    units : dict of str to str
        Variable name -> unit (empty: no unit).

    Returns
    -------
    xml.etree.ElementTree.Element
        ``root``, changed in place.
    """
    used = set()
    for var in root.iter("ScalarVariable"):
        unit = units.get(var.get("name"), "")
        real = var.find("Real")
        if unit and real is not None:
            real.set("unit", unit)
            used.add(unit)
    if used:
        definitions = Element("UnitDefinitions")
        for unit in sorted(used):
            SubElement(definitions, "Unit", name=unit)
        position = list(root).index(root.find("CoSimulation")) + 1
        root.insert(position, definitions)
    return root


def _step_index(current_time: float, step_size: float, period: float) -> int:
    """The sample index k of a communication point ``current_time = k T``."""
    if not math.isclose(step_size, period, rel_tol=1e-9, abs_tol=0.0):
        raise StepRefused(f"communication step {step_size:g} s: expected T = {period:g} s "
                          "(the controller's sampling time)")
    k = round(current_time / period)
    if k < 0 or not math.isclose(current_time, k * period, rel_tol=1e-9, abs_tol=1e-12):
        raise StepRefused(f"communication point {current_time:g} s: expected a multiple of "
                          f"T = {period:g} s")
    return k


class ControllerStepper:
    """The scenario's controller, stepped once per communication step (docs/design.md §8.1).

    Parameters
    ----------
    config : dict
        The FMU's configuration: ``{"scenario": Scenario.to_dict(), "controller": name}``.
    values : dict of str to float
        The FMU's parameter values (:func:`controller_parameters`): the robot model and ``T``.
    speed_from_angles : bool
        Wheel speeds from encoder increments ``(theta_k - theta_{k-1}) / T`` (a real
        encoder), or the ``w`` inputs (ideal sensors), as ``mwmr run``'s sensor model does.

    Raises
    ------
    StepRefused
        A parameter outside its bound, or a ``T`` that is not the scenario's step.
    """

    def __init__(self, config: dict, values: dict[str, float], speed_from_angles: bool) -> None:
        self.scenario = Scenario.from_dict(config["scenario"])
        self.name = config["controller"]
        self.period = float(values["T"])
        if not math.isclose(self.period, self.scenario.simulation.step, rel_tol=1e-12):
            raise StepRefused(f"parameter T = {self.period:g} s: the controller was exported "
                              f"for T = {self.scenario.simulation.step:g} s")
        self.params = robot_from_values(values)
        self.controller = build_controller(self.name, self.scenario, self.params)
        self.speed_from_angles = speed_from_angles
        self._theta_prev: np.ndarray | None = None
        self._k_next = 0

    def step(self, current_time: float, step_size: float, pose, theta, w) -> StepResult:
        """One step of Algorithm 1 from the inputs at ``current_time``.

        Parameters
        ----------
        current_time, step_size : float
            The communication point ``k T`` and the step ``T`` [s].
        pose, theta, w : sequence of float
            Measured ``x y phi``, wheel angles ``theta1..4`` and speeds ``w1..4``.

        Returns
        -------
        StepResult
            Torques, trigger, QP failure, disturbance estimate.

        Raises
        ------
        StepRefused
            A non-finite input (named), a step other than T, or a communication point that
            is not the next sample.
        """
        k = _step_index(current_time, step_size, self.period)
        if k != self._k_next:
            raise StepRefused(f"communication point {current_time:g} s: expected "
                              f"{self._k_next * self.period:g} s (the controller keeps state "
                              "between steps)")
        inputs = {"pose": np.asarray(pose, dtype=float), "theta": np.asarray(theta, dtype=float),
                  "w": np.asarray(w, dtype=float)}
        for label, names in (("pose", POSE_INPUTS), ("theta", ANGLE_INPUTS), ("w", SPEED_INPUTS)):
            bad = [n for n, v in zip(names, inputs[label], strict=True) if not math.isfinite(v)]
            if bad and (label != "w" or not self.speed_from_angles):
                raise StepRefused(f"input {bad[0]} = {inputs[label][names.index(bad[0])]}: "
                                  "expected a finite number")
        speed, average = measure_wheel_speeds(inputs["theta"], self._theta_prev, inputs["w"],
                                              self.period, self.speed_from_angles)
        self._theta_prev = inputs["theta"]
        measurement = Measurement(pose=inputs["pose"], theta=inputs["theta"],
                                   wheel_speed=speed, wheel_speed_avg=average)
        if k == 0:
            self.controller.reset(measurement)
        result = self.controller.step(k, measurement)
        self._k_next = k + 1
        return result

    def reference_pose(self, current_time: float) -> np.ndarray:
        """The reference pose ``[x, y, phi]`` at ``current_time``."""
        return np.asarray(self.scenario.reference.evaluate(current_time), dtype=float)


class DisturbanceSource:
    """The scenario's disturbance f(t) of eq. (35), sampled at the communication points.

    The value output after the step from ``k T`` is ``f((k + 1) T)``, so a fixed-step master
    that passes outputs on after each step gives the plant ``f(k T)`` during the step from
    ``k T``, as ``mwmr run`` does. Samples come from a :class:`controller.compose.StepGrid`
    (the grid ``j T`` and the vectorized evaluation of ``mwmr run``).

    Parameters
    ----------
    config : dict
        The FMU's configuration (``{"scenario": ...}``).
    scale : float
        The factor of eq. (36), replacing the scenario's ``disturbance.scale``.
    """

    def __init__(self, config: dict, scale: float) -> None:
        scenario = Scenario.from_dict(config["scenario"])
        if not math.isfinite(scale):
            raise StepRefused(f"parameter scale = {scale}: expected a finite number")
        disturbance = scenario.disturbance.model_copy(update={"scale": float(scale)})
        self.period = scenario.simulation.step
        self._grid = StepGrid(disturbance.evaluate, self.period, block=4096)

    def sample(self, k: int) -> np.ndarray:
        """``f(k T)``, shape (3,)."""
        return self._grid.rows(k, 1)[0]

    def after_step(self, current_time: float, step_size: float) -> np.ndarray:
        """The output after the step from ``current_time``: ``f(current_time + T)``."""
        return self.sample(_step_index(current_time, step_size, self.period) + 1)
