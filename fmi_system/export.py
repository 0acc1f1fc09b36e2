"""Build the controller FMU, the disturbance FMU and the loop's SSP archive (docs/design.md §8).

The FMUs are built with pythonfmu from the slave scripts in :mod:`fmi_system.slaves`; each
carries :data:`fmi_system.runtime.CONFIG_FILE` (the resolved scenario, the controller's name,
its parameters) as a resource. Functions here return the bytes of what they build; the
command line writes them (``mwmr/export.py``).
"""

from __future__ import annotations

import io
import json
import logging
import tempfile
import zipfile
from pathlib import Path
from xml.etree.ElementTree import Element, SubElement, indent, register_namespace, tostring

from fmi_system.runtime import (
    CONFIG_FILE,
    CONTROLLER_INPUTS,
    DISTURBANCES,
    SIGNALS,
    TORQUES,
    ControllerStepper,
    controller_parameters,
)
from plant_fmu.reference import PARAMETER, RobotParams
from scenarios.loader import Scenario

SLAVES = Path(__file__).parent / "slaves"
CONTROLLER_SCRIPT = SLAVES / "MwmrController.py"
DISTURBANCE_SCRIPT = SLAVES / "MwmrDisturbance.py"

PLANT, CONTROLLER, DISTURBANCE = "plant", "controller", "disturbance"
"""Component names in the SSP system; the FMUs are ``resources/<name>.fmu``."""
SYSTEM_FILE = "resources/mwmr_system.json"
"""The archive's own record of what it holds: scenario, controller, step, duration."""

SSD_NS = {
    "ssd": "http://ssp-standard.org/SSP1/SystemStructureDescription",
    "ssc": "http://ssp-standard.org/SSP1/SystemStructureCommon",
    "ssv": "http://ssp-standard.org/SSP1/SystemStructureParameterValues",
    "osp": "http://opensimulationplatform.com/SSP/OSPAnnotations",
}


def controller_config(scenario: Scenario, controller: str, params: RobotParams) -> dict:
    """The controller FMU's configuration resource.

    Parameters
    ----------
    scenario : Scenario
        The resolved scenario (``--set`` applied).
    controller : str
        The controller's name (``smo-hetmpc``, ...; not ``open-loop``).
    params : RobotParams
        The controller's model of the robot (``--params`` applied): the FMU parameters' start
        values.

    Returns
    -------
    dict
        ``scenario``, ``controller``, ``parameters`` (start values), their ``descriptions``
        and ``units``, and ``speed_from_angles`` (true when the scenario's encoders quantize).
    """
    parameters = controller_parameters(scenario, params)
    descriptions = {n: PARAMETER[n].description for n in parameters if n in PARAMETER}
    units = {n: PARAMETER[n].unit for n in parameters if n in PARAMETER}
    descriptions["T"], units["T"] = SIGNALS["T"].description, SIGNALS["T"].unit
    return {
        "scenario": scenario.to_dict(),
        "controller": controller,
        "parameters": parameters,
        "descriptions": descriptions,
        "units": units,
        "speed_from_angles": scenario.sensors.encoder_counts > 0,
    }


def _build(script: Path, config: dict) -> bytes:
    """An FMU built by pythonfmu from ``script`` with ``config`` as its resource."""
    from pythonfmu.builder import FmuBuilder

    with tempfile.TemporaryDirectory(prefix="mwmr-fmu-") as tmp:
        resource = Path(tmp) / CONFIG_FILE
        resource.write_text(json.dumps(config, indent=1), encoding="utf-8")
        out = Path(tmp) / "out"
        out.mkdir()
        logging.getLogger("pythonfmu").setLevel(logging.WARNING)
        path = FmuBuilder.build_FMU(script, dest=out, project_files=[resource],
                                    needsExecutionTool="true",
                                    canHandleVariableCommunicationStepSize="false")
        return Path(path).read_bytes()


def controller_fmu(scenario: Scenario, controller: str, params: RobotParams) -> bytes:
    """The controller FMU (FMI 2.0 Co-Simulation) of ``scenario``'s ``controller``.

    The controller is built once here first, so a scenario it cannot run with fails now,
    with the scenario's own message, not later inside another tool.

    Returns
    -------
    bytes
        The FMU archive.
    """
    config = controller_config(scenario, controller, params)
    ControllerStepper(config, config["parameters"], config["speed_from_angles"])
    return _build(CONTROLLER_SCRIPT, config)


def disturbance_fmu(scenario: Scenario) -> bytes:
    """The FMU that outputs the scenario's disturbance ``fx fy fw`` (eq. 35)."""
    return _build(DISTURBANCE_SCRIPT, {"scenario": scenario.to_dict()})


def _q(prefix: str, name: str) -> str:
    return f"{{{SSD_NS[prefix]}}}{name}"


def _connectors(component: Element, kinds: dict[str, tuple[str, str]]) -> None:
    connectors = SubElement(component, _q("ssd", "Connectors"))
    for name, (kind, type_) in kinds.items():
        c = SubElement(connectors, _q("ssd", "Connector"), name=name, kind=kind)
        SubElement(c, _q("ssc", type_))


def _parameters(component: Element, values: dict[str, float | int | bool]) -> None:
    binding = SubElement(SubElement(component, _q("ssd", "ParameterBindings")),
                         _q("ssd", "ParameterBinding"))
    pset = SubElement(SubElement(binding, _q("ssd", "ParameterValues")),
                      _q("ssv", "ParameterSet"), version="1.0", name="scenario")
    params = SubElement(pset, _q("ssv", "Parameters"))
    for name, value in values.items():
        p = SubElement(params, _q("ssv", "Parameter"), name=name)
        if isinstance(value, bool):
            SubElement(p, _q("ssv", "Boolean"), value=str(value).lower())
        elif isinstance(value, int):
            SubElement(p, _q("ssv", "Integer"), value=str(value))
        else:
            SubElement(p, _q("ssv", "Real"), value=repr(float(value)))


def system_description(scenario: Scenario, config: dict, duration: float) -> bytes:
    """``SystemStructure.ssd`` of the loop plant + controller + disturbance (SSP 1.0).

    Parameters
    ----------
    scenario : Scenario
        The plant's parameters and initial state, the step size.
    config : dict
        The controller's configuration (:func:`controller_config`): its parameter values.
    duration : float
        The default experiment's stop time [s].

    Returns
    -------
    bytes
        The XML document.
    """
    for prefix, uri in SSD_NS.items():
        register_namespace(prefix, uri)
    root = Element(_q("ssd", "SystemStructureDescription"), version="1.0",
                   name=f"mwmr-{scenario.name}-{config['controller']}")
    system = SubElement(root, _q("ssd", "System"), name="loop",
                        description="Mecanum robot plant, mwmr controller, scenario disturbance")
    elements = SubElement(system, _q("ssd", "Elements"))
    measured = CONTROLLER_INPUTS
    components = {
        PLANT: ({**{n: ("input", "Real") for n in (*TORQUES, *DISTURBANCES)},
                 **{n: ("output", "Real") for n in measured}},
                scenario.plant.fmu_start_values()),
        CONTROLLER: ({**{n: ("input", "Real") for n in measured},
                      **{n: ("output", "Real") for n in TORQUES}},
                     {**config["parameters"], "speed_from_angles": config["speed_from_angles"]}),
        DISTURBANCE: ({n: ("output", "Real") for n in DISTURBANCES},
                      {"scale": float(scenario.disturbance.scale)}),
    }
    for name, (kinds, values) in components.items():
        component = SubElement(elements, _q("ssd", "Component"), name=name,
                               source=f"resources/{name}.fmu",
                               type="application/x-fmu-sharedlibrary")
        _connectors(component, kinds)
        _parameters(component, values)
    connections = SubElement(system, _q("ssd", "Connections"))
    wires = ([(PLANT, n, CONTROLLER, n) for n in measured]
             + [(CONTROLLER, n, PLANT, n) for n in TORQUES]
             + [(DISTURBANCE, n, PLANT, n) for n in DISTURBANCES])
    for start, start_c, end, end_c in wires:
        SubElement(connections, _q("ssd", "Connection"), startElement=start,
                   startConnector=start_c, endElement=end, endConnector=end_c)
    experiment = SubElement(root, _q("ssd", "DefaultExperiment"), startTime="0.0",
                            stopTime=repr(float(duration)))
    annotation = SubElement(SubElement(experiment, _q("ssd", "Annotations")),
                            _q("ssc", "Annotation"), type="com.opensimulationplatform")
    SubElement(SubElement(annotation, _q("osp", "Algorithm")), _q("osp", "FixedStepAlgorithm"),
               baseStepSize=repr(float(scenario.simulation.step)))
    indent(root)
    return tostring(root, encoding="utf-8", xml_declaration=True)


def system_archive(scenario: Scenario, controller: str, params: RobotParams,
                   plant_fmu: Path, duration: float | None = None) -> bytes:
    """The SSP archive of the closed loop: ``SystemStructure.ssd`` and three FMUs.

    Parameters
    ----------
    scenario : Scenario
        The resolved scenario.
    controller : str
        The controller's name.
    params : RobotParams
        The controller's model of the robot.
    plant_fmu : Path
        The compiled plant FMU.
    duration : float, optional
        Stop time of the default experiment; default the scenario's duration.

    Returns
    -------
    bytes
        The ``.ssp`` (zip) archive.
    """
    config = controller_config(scenario, controller, params)
    duration = scenario.simulation.duration if duration is None else duration
    files = {
        "SystemStructure.ssd": system_description(scenario, config, duration),
        f"resources/{PLANT}.fmu": Path(plant_fmu).read_bytes(),
        f"resources/{CONTROLLER}.fmu": controller_fmu(scenario, controller, params),
        f"resources/{DISTURBANCE}.fmu": disturbance_fmu(scenario),
        SYSTEM_FILE: json.dumps({"scenario": scenario.to_dict(), "controller": controller,
                                 "step": scenario.simulation.step, "duration": duration},
                                indent=1).encode(),
    }
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED) as archive:
        for name, data in files.items():
            archive.writestr(name, data)
    return buffer.getvalue()
