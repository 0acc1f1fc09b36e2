"""Scenario files: TOML, validated once on load (docs/design.md §5.4).

A scenario is one pydantic model, :class:`Scenario`, with one section model each:
``[simulation]``, ``[plant]`` (built from the parameter table of
:mod:`plant_fmu.reference`), ``[reference]``, ``[disturbance]``, ``[excitation]``,
``[controller]`` (:class:`controller.settings.MPCSettings`), ``[trigger]`` and ``[observer]``
(composed from the trigger and observer registries, one sub-table per kind, e.g.
``[trigger.hetmpc]``, ``[observer.smo]``) and ``[sensors]``. Every key is optional except
``reference.x/y/phi``. Any problem raises :class:`ScenarioError` with one line naming the
file, the dotted key and what is allowed; the command line prints it and exits 2.

``load_scenario(path, overrides)`` applies ``section.key=value`` strings (``mwmr --set``)
before validation; ``Scenario.with_overrides`` does the same with Python values;
``Scenario.to_dict`` / ``Scenario.from_dict`` convert to and from plain JSON data.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    AfterValidator,
    BeforeValidator,
    Field,
    PlainSerializer,
    PlainValidator,
    ValidationError,
    create_model,
)

from controller.observers import ObserverSettings
from controller.settings import (
    Finite,
    MPCSettings,
    NonNegative,
    NonNegativeInt,
    Positive,
    Settings,
    Vector,
)
from controller.triggers import TriggerSettings
from plant_fmu.reference import (
    IDENTIFIED,
    PARAMETER,
    PARAMETERS,
    TOLERANCE_RANGE,
    Parameter,
    RobotParams,
)

from .expressions import Expression, ExpressionError, parse_expression

#: Folder holding the packaged scenario files.
SCENARIO_DIR = Path(__file__).resolve().parent

#: Largest number of samples used when checking that expressions are finite.
_CHECK_SAMPLES = 100_000


class ScenarioError(Exception):
    """A scenario file or override is invalid; the message names file, key and expectation."""


def _expression(value: Any) -> Expression:
    if isinstance(value, Expression):
        return value
    try:
        return parse_expression(value, source="")
    except ExpressionError as exc:
        raise ValueError(str(exc).removeprefix(": ")) from None


Expr = Annotated[Expression, PlainValidator(_expression), PlainSerializer(lambda e: e.text)]
"""A safe expression of ``t`` (:mod:`scenarios.expressions`); written back as its text."""


def _stack(values: list[Any]) -> np.ndarray:
    return np.stack([np.asarray(v, dtype=float) for v in values], axis=-1)


# --------------------------------------------------------------------------------------------
# Sections
# --------------------------------------------------------------------------------------------


class SimulationSettings(Settings):
    """``[simulation]``: run length, communication step ``T`` and random seed."""

    duration: Positive = Field(160.0, description="simulated time [s]")
    step: Positive = Field(0.1, description="communication (sampling) step T [s]")
    seed: NonNegativeInt = Field(0, description="seed of every random draw (sensor noise)")

    @property
    def steps(self) -> int:
        """Number of communication steps, ``round(duration / step)``."""
        return round(self.duration / self.step)

    def times(self) -> np.ndarray:
        """The communication instants ``0, T, ..., steps*T`` (``steps + 1`` values)."""
        return np.arange(self.steps + 1) * self.step


class _PlantBase(Settings):
    """``[plant]``: FMU parameters by name (docs/design.md §2.1, §3) and the start state."""

    def fmu_start_values(self) -> dict[str, float]:
        """All FMU parameters and start states by variable name (``model_variant`` an int)."""
        return self.model_dump()

    def initial_state(self) -> np.ndarray:
        """Start state ``[x0, y0, phi0, vx0, vy0, vphi0]``."""
        return np.array([self.x0, self.y0, self.phi0, self.vx0, self.vy0, self.vphi0])

    def robot(self) -> RobotParams:
        """The physical parameters of this plant."""
        return RobotParams.from_fmu_names(self.fmu_start_values())


def _tolerance(value: float) -> float:
    low, high = TOLERANCE_RANGE
    if value != 0.0 and not low <= value <= high:
        raise ValueError(f"expected 0 (fixed step) or a tolerance in [{low:g}, {high:g}]")
    return value


Tolerance = Annotated[NonNegative, AfterValidator(_tolerance)]

_BOUND_TYPES = {"positive": Positive, "nonnegative": NonNegative, "finite": Finite,
                "tolerance": Tolerance}


def _plant_field(p: Parameter) -> tuple[Any, Any]:
    description = f"{p.description} [{p.unit}]" if p.unit else p.description
    if p.bound == "choice":
        def integer(value: Any) -> Any:
            if isinstance(value, bool) or not isinstance(value, int):
                raise ValueError(f"expected an integer, one of {', '.join(map(str, p.choices))}")
            return value

        kind = Annotated[Literal[p.choices], BeforeValidator(integer)]
        return kind, Field(int(p.default), description=description)
    return _BOUND_TYPES[p.bound], Field(p.default, description=description)


PlantSettings = create_model(
    "PlantSettings", __base__=_PlantBase,
    **{p.name: _plant_field(p) for p in PARAMETERS},
)


class _ModelBase(Settings):
    """``[model]``: the controller's model of the robot where it differs from the plant.

    Each key is optional; a missing key takes the plant's value (the controller knows the
    plant), so ``[model]`` with the parameter-table defaults gives the nominal robot.
    """

    def robot(self, plant: RobotParams) -> RobotParams:
        """``plant`` with the values given here."""
        return plant.with_values(self.model_dump(exclude_none=True))


ModelSettings = create_model(
    "ModelSettings", __base__=_ModelBase,
    **{n: (_BOUND_TYPES[PARAMETER[n].bound] | None,
           Field(None, description=f"{PARAMETER[n].description} [{PARAMETER[n].unit}]"))
       for n in (*IDENTIFIED, "w_s")},   # w_s: the Stribeck speed that comes with fs
)


class ReferenceSettings(Settings):
    """``[reference]``: reference pose ``x(t), y(t), phi(t)`` (m, m, rad), e.g. eq. (34)."""

    x: Expr = Field(description="reference x(t) [m]")
    y: Expr = Field(description="reference y(t) [m]")
    phi: Expr = Field(description="reference heading phi(t) [rad]")

    def evaluate(self, t: float | np.ndarray) -> np.ndarray:
        """Reference pose: shape ``(3,)`` for scalar ``t``, ``(N, 3)`` for ``(N,)``."""
        return _stack([self.x(t), self.y(t), self.phi(t)])

    def derivative(self, t: float | np.ndarray, h: float = 1e-4) -> np.ndarray:
        """Reference velocity (central difference), same shapes as :meth:`evaluate`."""
        return _stack([e.derivative(t, h) for e in (self.x, self.y, self.phi)])

    def state(self, t: float | np.ndarray) -> np.ndarray:
        """Reference state ``[x, y, phi, vx, vy, vphi]`` (eq. 14's r): ``(6,)`` or ``(N, 6)``."""
        return np.concatenate([self.evaluate(t), self.derivative(t)], axis=-1)


_ZERO = parse_expression("0", source="default")


class DisturbanceSettings(Settings):
    """``[disturbance]``: body-frame velocity disturbance ``f(t)`` (eq. 35), times ``scale``.

    Monte-Carlo trial i of eq. (36) uses ``scale = i/10``.
    """

    fx: Expr = Field(_ZERO, description="body-frame x disturbance [m/s]")
    fy: Expr = Field(_ZERO, description="body-frame y disturbance [m/s]")
    fw: Expr = Field(_ZERO, description="yaw-rate disturbance [rad/s]")
    scale: Finite = Field(1.0, description="factor multiplying fx, fy and fw")

    def evaluate(self, t: float | np.ndarray) -> np.ndarray:
        """``scale * [fx, fy, fw]``: shape ``(3,)`` for scalar ``t``, ``(N, 3)`` for ``(N,)``."""
        return self.scale * _stack([self.fx(t), self.fy(t), self.fw(t)])


class ExcitationSettings(Settings):
    """``[excitation]``: open-loop wheel torques ``tau1..tau4`` [N m] as expressions of t.

    Played by the ``open-loop`` controller (identification experiments, docs/design.md §6.5).
    """

    tau1: Expr = Field(_ZERO, description="torque of wheel 1 [N m]")
    tau2: Expr = Field(_ZERO, description="torque of wheel 2 [N m]")
    tau3: Expr = Field(_ZERO, description="torque of wheel 3 [N m]")
    tau4: Expr = Field(_ZERO, description="torque of wheel 4 [N m]")


class SensorsSettings(Settings):
    """``[sensors]``: pose noise and encoder quantization."""

    pose_noise: Vector(NonNegative, 3) = Field(
        (0.0, 0.0, 0.0), description="std of the pose noise [m, m, rad]")
    encoder_counts: NonNegativeInt = Field(0, description="counts per revolution (0: ideal)")


# --------------------------------------------------------------------------------------------
# The scenario
# --------------------------------------------------------------------------------------------


class Scenario(Settings):
    """A validated scenario: one section model each, plus the ``source`` file path."""

    simulation: SimulationSettings = Field(default_factory=SimulationSettings)
    plant: PlantSettings = Field(default_factory=PlantSettings)
    model: ModelSettings = Field(default_factory=ModelSettings)
    reference: ReferenceSettings
    disturbance: DisturbanceSettings = Field(default_factory=DisturbanceSettings)
    excitation: ExcitationSettings = Field(default_factory=ExcitationSettings)
    controller: MPCSettings = Field(default_factory=MPCSettings)
    trigger: TriggerSettings = Field(default_factory=TriggerSettings)
    observer: ObserverSettings = Field(default_factory=ObserverSettings)
    sensors: SensorsSettings = Field(default_factory=SensorsSettings)
    source: str | None = None

    def controller_model(self) -> RobotParams:
        """The controller's model of the robot: the plant's parameters with ``[model]``'s."""
        return self.model.robot(self.plant.robot())

    @property
    def name(self) -> str:
        """The scenario's name: the stem of its file, or ``"scenario"``."""
        return Path(self.source).stem if self.source else "scenario"

    def to_dict(self) -> dict[str, Any]:
        """Plain, JSON-serializable data: ``{"source": ..., section: {key: value}}``."""
        return self.model_dump(mode="json")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Scenario:
        """Validate plain data (as from :meth:`to_dict` or a parsed TOML file)."""
        if not isinstance(data, Mapping):
            raise ScenarioError(
                f"<scenario>: expected a mapping of sections, got {show_value(data)}")
        raw = dict(data)
        source = raw.pop("source", None)
        if source is not None and not isinstance(source, str):
            raise ScenarioError(f"<scenario>: source: expected a string or null, got "
                                f"{show_value(source)}")
        return _validate(raw, source or "<scenario>", source, {})

    def with_overrides(self, **overrides: Any) -> Scenario:
        """A new validated scenario with ``{"section.key": value}`` replaced (Python values)."""
        raw = self.to_dict()
        source = raw.pop("source")
        label = source or "<scenario>"
        for key, value in overrides.items():
            _apply_override(raw, key, value, label, "override")
        return _validate(raw, label, source, dict.fromkeys(overrides, "override"))


SECTIONS = tuple(name for name in Scenario.model_fields if name != "source")
"""The section names of a scenario file."""


# --------------------------------------------------------------------------------------------
# Validation and its one-line errors
# --------------------------------------------------------------------------------------------


def _kind(value: Any) -> str:
    if isinstance(value, bool | np.bool_):
        return "boolean"
    if isinstance(value, str):
        return "string"
    if isinstance(value, int):
        return "integer"
    if isinstance(value, float):
        return "number"
    if isinstance(value, list | tuple):
        return "array"
    if isinstance(value, Mapping):
        return "table"
    return type(value).__name__


def show_value(value: Any) -> str:
    text = repr(value)
    if len(text) > 60:
        text = text[:57] + "..."
    return f"{text} ({_kind(value)})"


RENAMED = {
    "trigger.epsilon": "trigger.hetmpc.epsilon", "trigger.sigma": "trigger.hetmpc.sigma",
    "trigger.etmpc_epsilon": "trigger.etmpc.epsilon",
    "observer.smo_k1": "observer.smo.k1", "observer.smo_k2": "observer.smo.k2",
    "observer.smo_k3": "observer.smo.k3", "observer.substeps": "observer.smo.substeps",
    "observer.eso_bandwidth": "observer.eso.bandwidth", "observer.ekf_q_f": "observer.ekf.q_f",
    "observer.ekf_r_floor": "observer.ekf.r_floor",
}
"""Keys of version 0.1 and where they are now (named in the error for an old file)."""


def expected_text(error: Mapping[str, Any]) -> str:
    """What the value should have been, from one pydantic error."""
    kind, ctx = error["type"], error.get("ctx", {})
    phrases = {
        "float_type": "a number", "float_parsing": "a number", "finite_number": "a finite number",
        "int_type": "an integer", "int_parsing": "an integer", "int_from_float": "an integer",
        "bool_type": "true or false", "string_type": "a string",
        "tuple_type": "a list", "list_type": "a list", "model_type": "a table",
        "dict_type": "a table", "model_attributes_type": "a table",
    }
    if kind in phrases:
        return phrases[kind]
    if kind in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        op = {"greater_than": ">", "greater_than_equal": ">=", "less_than": "<",
              "less_than_equal": "<="}[kind]
        limit = next(iter(ctx.values()))
        return f"{'an integer' if isinstance(limit, int) else 'a number'} {op} {limit:g}"
    if kind in ("too_short", "too_long"):
        n = ctx.get("min_length", ctx.get("max_length"))
        return f"a list of {n} entries"
    if kind == "literal_error":
        return "one of " + str(ctx["expected"]).replace(" or ", ", ")
    if kind == "value_error":
        return str(ctx.get("error", error["msg"])).removeprefix("expected ")
    return error["msg"]


def _model_at(loc: Sequence[Any]) -> type[Settings] | None:
    """The settings model at the path ``loc`` into a scenario (None past a leaf)."""
    model: Any = Scenario
    for part in loc:
        fields = getattr(model, "model_fields", None)
        if fields is None or part not in fields:
            return None
        model = fields[part].annotation
    return model if hasattr(model, "model_fields") else None


def _format(error: Mapping[str, Any], label: str, origins: Mapping[str, str]) -> str:
    loc = [str(p) for p in error["loc"]]
    index = [p for p in loc if p.isdigit()]
    path = [p for p in loc if not p.isdigit()]
    dotted = ".".join(path) + "".join(f"[{i}]" for i in index)
    where = f"{label}: {origins[dotted]} {dotted}" if dotted in origins else f"{label}: {dotted}"
    kind, value = error["type"], error.get("input")
    if kind == "extra_forbidden":
        if len(path) == 1:
            if isinstance(value, Mapping):
                return f"{label}: [{dotted}]: unknown section (allowed: {', '.join(SECTIONS)})"
            return (f"{label}: {dotted}: top-level keys are not allowed; put keys in a section "
                    f"({', '.join(SECTIONS)})")
        parent = _model_at(path[:-1])
        allowed = ", ".join(parent.model_fields) if parent is not None else "none"
        moved = f"; version 0.2 moved it to {RENAMED[dotted]}" if dotted in RENAMED else ""
        return f"{where}: unknown key (allowed in [{'.'.join(path[:-1])}]: {allowed}){moved}"
    if kind == "missing":
        return f"{where}: required key missing"
    return f"{where}: expected {expected_text(error)}, got {show_value(value)}"


def _validate(raw: Mapping[str, Any], label: str, source: str | None,
              origins: Mapping[str, str]) -> Scenario:
    data = {section: {} for section in SECTIONS} | dict(raw) | {"source": source}
    try:
        scenario = Scenario.model_validate(data)
    except ValidationError as exc:
        raise ScenarioError(_format(exc.errors()[0], label, origins)) from None
    except RecursionError:
        raise ScenarioError(f"{label}: tables or arrays nested too deeply") from None
    _check(scenario, label, origins)
    return scenario


def _where(label: str, dotted: str, origins: Mapping[str, str]) -> str:
    origin = origins.get(dotted)
    return f"{label}: {origin} {dotted}" if origin else f"{label}: {dotted}"


def _check(sc: Scenario, label: str, origins: Mapping[str, str]) -> None:
    """Cross-field checks: the step divides the duration; expressions are finite on the run."""
    sim = sc.simulation
    ratio = sim.duration / sim.step
    steps = round(ratio) if math.isfinite(ratio) else 0
    if steps < 1 or abs(steps * sim.step - sim.duration) > 1e-9 * sim.duration:
        raise ScenarioError(
            f"{_where(label, 'simulation.step', origins)}: expected a step that divides "
            f"simulation.duration = {sim.duration:g} s into a whole number of steps, "
            f"got {sim.step!r} ({ratio:.6g} steps)"
        )
    longest, horizon = sc.trigger.max_interval, sc.controller.horizon
    if longest is not None and longest < horizon:
        raise ScenarioError(
            f"{_where(label, 'trigger.max_interval', origins)}: expected an interval of at "
            f"least controller.horizon = {horizon} steps (shorter intervals are the trigger's "
            f"to decide), got {longest}")
    grid = np.linspace(0.0, sim.duration, min(steps, _CHECK_SAMPLES) + 1)
    checks = [("reference", k, False) for k in ("x", "y", "phi")]
    checks += [("reference", k, True) for k in ("x", "y", "phi")]
    checks += [("disturbance", k, False) for k in ("fx", "fy", "fw")]
    checks += [("excitation", k, False) for k in ("tau1", "tau2", "tau3", "tau4")]
    for section, key, derivative in checks:
        expr: Expression = getattr(getattr(sc, section), key)
        values = expr.derivative(grid) if derivative else expr(grid)
        bad = ~np.isfinite(values)
        if np.any(bad):
            what = "its time derivative" if derivative else "it"
            raise ScenarioError(
                f"{_where(label, f'{section}.{key}', origins)}: expected an expression finite "
                f"for 0 <= t <= {sim.duration:g}, but {what} is not finite at "
                f"t = {grid[bad][0]:g} ({expr.text!r})"
            )


def describe_settings(scenario: Scenario) -> str:
    """Every key of ``scenario`` as ``section.key = value  # meaning``, one per line."""
    lines: list[str] = []

    def walk(model: Settings, prefix: str) -> None:
        plain = model.model_dump(mode="json")
        for name, info in type(model).model_fields.items():
            value = getattr(model, name)
            if isinstance(value, Settings):
                walk(value, f"{prefix}{name}.")
                continue
            text = f"{prefix}{name} = {plain[name]!r}"
            lines.append(f"{text:<48}  # {info.description}" if info.description else text)

    for section in SECTIONS:
        walk(getattr(scenario, section), f"{section}.")
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------
# Overrides, paths, loading
# --------------------------------------------------------------------------------------------


def parse_override(text: str, *, label: str = "--set") -> tuple[str, Any]:
    """Split ``"section.key=value"``; the value is read as a TOML value, else a bare string.

    So ``controller.horizon=8`` gives an int, ``sensors.pose_noise=[0.01,0.01,0.005]`` a list
    and ``reference.x=3*cos(0.1*t)`` (or the same quoted) the string ``"3*cos(0.1*t)"``.
    Sub-tables take longer keys: ``trigger.hetmpc.epsilon=0.02``.
    """
    key, sep, value = text.partition("=")
    key, value = key.strip(), value.strip()
    if not sep or not key:
        raise ScenarioError(f"{label}: --set {text!r}: expected section.key=value")
    parsed: Any = value
    if "\n" not in value and "\r" not in value:
        try:
            doc = tomllib.loads(f"v = {value}")
        except (tomllib.TOMLDecodeError, RecursionError):
            doc = {}
        if list(doc) == ["v"]:
            parsed = doc["v"]
    return key, parsed


def _apply_override(raw: dict[str, Any], key: str, value: Any, label: str, origin: str) -> None:
    """Set the dotted ``key`` in the raw (unvalidated) data; validation names what is wrong."""
    parts = key.split(".")
    if len(parts) < 2 or not all(parts):
        raise ScenarioError(f"{label}: {origin} {key!r}: expected a key of the form section.key")
    if parts[0] not in SECTIONS:
        raise ScenarioError(f"{label}: {origin} {key}: unknown section {parts[0]!r} (allowed: "
                            f"{', '.join(SECTIONS)})")
    table = raw
    for depth, part in enumerate(parts[:-1]):
        current = table.get(part, {})
        if not isinstance(current, Mapping):
            leaf = ".".join(parts[: depth + 1])
            raise ScenarioError(f"{label}: {origin} {key}: {leaf} is a value, not a table; "
                                "expected a key of the form section.key")
        table[part] = dict(current)
        table = table[part]
    if isinstance(value, np.ndarray):
        value = value.tolist()
    elif isinstance(value, np.generic):
        value = value.item()
    table[parts[-1]] = value


def available_scenarios() -> list[str]:
    """Names of the packaged scenario files (without ``.toml``)."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def scenario_path(name: str | Path) -> Path:
    """An existing file path as is, or a bare name like ``"lemniscate"`` as the packaged file."""
    path = Path(name)
    if path.is_file():
        return path
    if len(path.parts) == 1:
        filename = path.name if path.name.endswith(".toml") else f"{path.name}.toml"
        candidate = SCENARIO_DIR / filename
        if candidate.is_file():
            return candidate
    raise ScenarioError(
        f"{name}: no such scenario file (packaged scenarios: "
        + ", ".join(available_scenarios())
        + ")"
    )


def load_scenario(path: str | Path, overrides: Sequence[str] = ()) -> Scenario:
    """Read, override (``section.key=value`` strings) and validate a TOML scenario file.

    Parameters
    ----------
    path : str or Path
        A TOML file, or the bare name of a packaged scenario (see :func:`scenario_path`).
    overrides : sequence of str
        ``section.key=value`` strings, applied before validation (``mwmr --set``).

    Returns
    -------
    Scenario
        The validated scenario.

    Raises
    ------
    ScenarioError
        On any problem, with a one-line message naming the file and the key.
    """
    if isinstance(overrides, str):
        overrides = (overrides,)
    file = scenario_path(path)
    label = str(file)
    try:
        with open(file, "rb") as fh:
            raw = tomllib.load(fh)
    except OSError as exc:
        raise ScenarioError(f"{label}: cannot read scenario file: {exc.strerror}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{label}: invalid TOML: {exc}") from None
    except UnicodeDecodeError as exc:
        raise ScenarioError(f"{label}: invalid TOML: not UTF-8 ({exc.reason})") from None
    except RecursionError:
        raise ScenarioError(f"{label}: invalid TOML: tables or arrays nested too deeply") \
            from None
    origins: dict[str, str] = {}
    for text in overrides:
        key, value = parse_override(text, label=label)
        _apply_override(raw, key, value, label, "--set")
        origins[key] = "--set"
    return _validate(raw, label, str(file), origins)
