"""Read and check an SSP 1.0 archive before a master runs it (docs/design.md §8.2).

libcosim reports a broken archive as "Unable to create execution"; the checks here name the
part that is wrong: a component whose FMU is missing, a connector, connection or parameter
naming a variable its FMU does not have, a controller FMU whose scenario does not load.
"""

from __future__ import annotations

import io
import json
import math
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from xml.etree import ElementTree

from fmi_system.errors import SspError, StepRefused
from fmi_system.export import CONTROLLER, SSD_NS
from fmi_system.runtime import CONFIG_FILE, robot_from_values
from scenarios.loader import Scenario, ScenarioError

SSD = "SystemStructure.ssd"


@dataclass
class Component:
    """One FMU of the system: its archive path, connectors and parameter values."""

    name: str
    source: str
    connectors: dict[str, str] = field(default_factory=dict)
    parameters: dict[str, ElementTree.Element] = field(default_factory=dict)
    """The bound parameter values: name -> its ``ssv:Parameter`` element."""
    variables: dict[str, str] = field(default_factory=dict)
    """The FMU's variables: name -> causality (from its modelDescription.xml)."""


@dataclass
class System:
    """What an SSP archive holds, checked (:func:`read_system`)."""

    path: Path
    components: dict[str, Component]
    connections: list[tuple[str, str, str, str]]
    step: float
    stop_time: float | None
    scenario: Scenario | None
    controller: str | None


def _ssp_error(path: Path, text: str) -> SspError:
    return SspError(f"{path}: {text}")


def _float(path: Path, element: ElementTree.Element, key: str) -> float:
    text = element.get(key)
    try:
        value = float(text)
    except (TypeError, ValueError):
        raise _ssp_error(path, f"{SSD}: {element.tag.split('}')[-1]} {key}: expected a number, "
                         f"got {text!r}") from None
    if not math.isfinite(value):
        raise _ssp_error(path, f"{SSD}: {key}: expected a finite number, got {text!r}")
    return value


def _fmu_variables(path: Path, archive: zipfile.ZipFile, source: str) -> dict[str, str]:
    from fmpy import read_model_description

    try:
        md = read_model_description(io.BytesIO(archive.read(source)), validate=False)
    except Exception as exc:  # noqa: BLE001 - FMPy raises many kinds for a bad FMU
        raise _ssp_error(path, f"{source}: not a readable FMU ({exc})") from None
    return {v.name: v.causality for v in md.modelVariables}


def _scenario_of(path: Path, archive: zipfile.ZipFile, source: str) -> tuple[Scenario, str]:
    """The scenario and controller name inside the controller FMU, validated."""
    try:
        with zipfile.ZipFile(io.BytesIO(archive.read(source))) as inner:
            config = json.loads(inner.read(f"resources/{CONFIG_FILE}"))
    except (KeyError, zipfile.BadZipFile, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise _ssp_error(path, f"{source}: no readable resources/{CONFIG_FILE} "
                         f"({exc})") from None
    try:
        return Scenario.from_dict(config["scenario"]), str(config["controller"])
    except (KeyError, TypeError) as exc:
        raise _ssp_error(path, f"{source}: resources/{CONFIG_FILE}: missing {exc}") from None
    except ScenarioError as exc:
        raise _ssp_error(path, f"{source}: its scenario does not load: {exc}") from None


def _check_controller_parameters(path: Path, component: Component) -> None:
    """The controller's bound robot-model parameters, checked as its FMU will check them."""
    values = {}
    for name, element in component.parameters.items():
        for kind, convert in (("Real", float), ("Integer", int)):
            value = element.find(f"{{{SSD_NS['ssv']}}}{kind}")
            if value is not None:
                values[name] = convert(_float(path, value, "value"))
    try:
        robot_from_values(values)
    except StepRefused as exc:
        raise _ssp_error(path, f"{SSD}: component {component.name!r}: {exc}") from None


def read_system(path: Path) -> System:
    """Read ``path`` (an ``.ssp`` archive) and check it against its FMUs.

    Parameters
    ----------
    path : Path
        The SSP archive.

    Returns
    -------
    System
        Components, connections, the fixed step (the OSP FixedStepAlgorithm annotation), the
        stop time, and the controller FMU's scenario and name when there is one.

    Raises
    ------
    SspError
        One line naming the archive and what is wrong.
    """
    path = Path(path)
    try:
        archive = zipfile.ZipFile(path)
    except FileNotFoundError:
        raise _ssp_error(path, "no such file") from None
    except (OSError, zipfile.BadZipFile) as exc:
        raise _ssp_error(path, f"not an SSP archive (zip): {exc}") from None
    with archive:
        try:
            root = ElementTree.fromstring(archive.read(SSD))
        except KeyError:
            raise _ssp_error(path, f"no {SSD} in the archive") from None
        except ElementTree.ParseError as exc:
            raise _ssp_error(path, f"{SSD}: not valid XML: {exc}") from None
        names = set(archive.namelist())
        components: dict[str, Component] = {}
        for element in root.iter(f"{{{SSD_NS['ssd']}}}Component"):
            comp = Component(element.get("name", ""), element.get("source", ""))
            if comp.source not in names:
                raise _ssp_error(path, f"{SSD}: component {comp.name!r}: its FMU "
                                 f"{comp.source!r} is not in the archive")
            comp.variables = _fmu_variables(path, archive, comp.source)
            for c in element.iter(f"{{{SSD_NS['ssd']}}}Connector"):
                comp.connectors[c.get("name", "")] = c.get("kind", "")
            for p in element.iter(f"{{{SSD_NS['ssv']}}}Parameter"):
                comp.parameters[p.get("name", "")] = p
            for kind, names_ in (("connector", comp.connectors), ("parameter", comp.parameters)):
                for name in names_:
                    if name not in comp.variables:
                        raise _ssp_error(path, f"{SSD}: component {comp.name!r}: {kind} "
                                         f"{name!r}: {comp.source} has no variable of that name")
            components[comp.name] = comp
        if not components:
            raise _ssp_error(path, f"{SSD}: no components")
        connections = []
        for c in root.iter(f"{{{SSD_NS['ssd']}}}Connection"):
            wire = (c.get("startElement", ""), c.get("startConnector", ""),
                    c.get("endElement", ""), c.get("endConnector", ""))
            for element_name, connector in (wire[0:2], wire[2:4]):
                if element_name not in components:
                    raise _ssp_error(path, f"{SSD}: connection {'.'.join(wire[0:2])} -> "
                                     f"{'.'.join(wire[2:4])}: no component {element_name!r}")
                if connector not in components[element_name].variables:
                    raise _ssp_error(path, f"{SSD}: connection {'.'.join(wire[0:2])} -> "
                                     f"{'.'.join(wire[2:4])}: {components[element_name].source} "
                                     f"has no variable {connector!r}")
            connections.append(wire)
        step = None
        for algorithm in root.iter(f"{{{SSD_NS['osp']}}}FixedStepAlgorithm"):
            step = _float(path, algorithm, "baseStepSize")
        if step is None or step <= 0:
            raise _ssp_error(path, f"{SSD}: expected a positive osp:FixedStepAlgorithm "
                             "baseStepSize in DefaultExperiment")
        stop = None
        for experiment in root.iter(f"{{{SSD_NS['ssd']}}}DefaultExperiment"):
            if experiment.get("stopTime") is not None:
                stop = _float(path, experiment, "stopTime")
        scenario = controller = None
        if CONTROLLER in components:
            scenario, controller = _scenario_of(path, archive, components[CONTROLLER].source)
            _check_controller_parameters(path, components[CONTROLLER])
    return System(path, components, connections, step, stop, scenario, controller)
