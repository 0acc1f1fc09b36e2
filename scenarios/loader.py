"""Scenario files: TOML, validated on load (DESIGN.md section 5).

A scenario has eight sections, each a frozen dataclass: ``[simulation]``, ``[plant]``,
``[reference]``, ``[disturbance]``, ``[controller]``, ``[trigger]``, ``[observer]`` and
``[sensors]``. Every key is optional except ``reference.x/y/phi``. An unknown section or key,
a wrong type or an out-of-range value raises :class:`ScenarioError`, whose one-line message
names the file, the key (``section.key``) and what is allowed; the CLI prints it and exits 2.

``load_scenario(path, overrides)`` applies ``section.key=value`` overrides (``mwmr --set``)
before validation; ``Scenario.with_overrides`` does the same with Python values (Monte-Carlo,
eq. 36); ``Scenario.to_dict``/``Scenario.from_dict`` convert to and from plain JSON data.
"""

from __future__ import annotations

import math
import numbers
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import MISSING, dataclass, field, fields
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from .expressions import Expression, ExpressionError, parse_expression

#: Folder holding the packaged scenario files.
SCENARIO_DIR = Path(__file__).resolve().parent

#: Largest number of samples used when checking that expressions are finite.
_CHECK_SAMPLES = 100_000


class ScenarioError(Exception):
    """A scenario file or override is invalid; the message names file, key and expectation."""


# --------------------------------------------------------------------------------------------
# Value specifications (one per field, stored in the dataclass field metadata)
# --------------------------------------------------------------------------------------------


def _kind(value: Any) -> str:
    if isinstance(value, bool | np.bool_):
        return "boolean"
    if isinstance(value, str):
        return "string"
    if isinstance(value, numbers.Integral):
        return "integer"
    if isinstance(value, numbers.Real):
        return "number"
    if isinstance(value, list | tuple | np.ndarray):
        return "array"
    if isinstance(value, Mapping):
        return "table"
    return type(value).__name__


def _show(value: Any) -> str:
    text = repr(value.tolist() if isinstance(value, np.ndarray) else value)
    if len(text) > 60:
        text = text[:57] + "..."
    return f"{text} ({_kind(value)})"


def _bad(where: str, expected: str, value: Any) -> ScenarioError:
    return ScenarioError(f"{where}: expected {expected}, got {_show(value)}")


def _is_real(value: Any) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool | np.bool_)


def _is_int(value: Any) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool | np.bool_)


class _Spec:
    """Converts a raw (TOML/JSON/Python) value to the field's type, or raises ScenarioError."""

    expected = "a value"

    def convert(self, value: Any, where: str) -> Any:  # pragma: no cover - abstract
        raise NotImplementedError

    def to_plain(self, value: Any) -> Any:
        return value


class _Real(_Spec):
    def __init__(self, *, gt: float | None = None, ge: float | None = None) -> None:
        self.gt, self.ge = gt, ge
        if gt is not None:
            self.expected = f"a number > {gt:g}"
        elif ge is not None:
            self.expected = f"a number >= {ge:g}"
        else:
            self.expected = "a finite number"

    def ok(self, x: float) -> bool:
        if not math.isfinite(x):
            return False
        if self.gt is not None and not x > self.gt:
            return False
        return not (self.ge is not None and not x >= self.ge)

    def convert(self, value: Any, where: str) -> float:
        if not _is_real(value):
            raise _bad(where, self.expected, value)
        try:
            x = float(value)
        except OverflowError:
            x = math.inf
        if not self.ok(x):
            raise _bad(where, self.expected, value)
        return x


class _Int(_Spec):
    def __init__(self, *, ge: int | None = None, choices: tuple[int, ...] | None = None) -> None:
        self.ge, self.choices = ge, choices
        if choices is not None:
            self.expected = "an integer, one of " + ", ".join(str(c) for c in choices)
        elif ge is not None:
            self.expected = f"an integer >= {ge}"
        else:
            self.expected = "an integer"

    def convert(self, value: Any, where: str) -> int:
        if not _is_int(value):
            raise _bad(where, self.expected, value)
        n = int(value)
        if self.choices is not None and n not in self.choices:
            raise _bad(where, self.expected, value)
        if self.ge is not None and n < self.ge:
            raise _bad(where, self.expected, value)
        return n


class _Choice(_Spec):
    def __init__(self, *choices: str) -> None:
        self.choices = choices
        self.expected = "one of " + ", ".join(repr(c) for c in choices)

    def convert(self, value: Any, where: str) -> str:
        if not isinstance(value, str) or value not in self.choices:
            raise _bad(where, self.expected, value)
        return value


class _Norm(_Spec):
    expected = '1, 2 or "inf"'

    def convert(self, value: Any, where: str) -> int | str:
        if _is_int(value) and int(value) in (1, 2):
            return int(value)
        if isinstance(value, str) and value.strip().lower() == "inf":
            return "inf"
        if _is_real(value) and math.isinf(float(value)) and float(value) > 0:
            return "inf"  # TOML's bare ``inf``
        raise _bad(where, self.expected, value)


class _Solver(_Spec):
    """A QP solver CVXPY has installed (names upper-cased)."""

    def convert(self, value: Any, where: str) -> str:
        import cvxpy

        installed = cvxpy.installed_solvers()
        name = value.strip().upper() if isinstance(value, str) else value
        if name not in installed:
            raise _bad(where, "a solver CVXPY has installed: " + ", ".join(installed), value)
        return name


class _Vector(_Spec):
    def __init__(self, n: int, elem: _Real, *, scalar: bool = False) -> None:
        self.n, self.elem, self.scalar = n, elem, scalar
        numbers_desc = elem.expected.removeprefix("a ").replace("number", "numbers", 1)
        self.expected = f"a list of {n} {numbers_desc}"
        if scalar:
            self.expected = f"{elem.expected} or {self.expected}"

    def convert(self, value: Any, where: str) -> tuple[float, ...]:
        if self.scalar and _is_real(value):
            return (self.elem.convert(value, where),) * self.n
        if isinstance(value, np.ndarray):
            value = value.tolist() if value.ndim == 1 else value
        if not isinstance(value, list | tuple) or len(value) != self.n:
            raise _bad(where, self.expected, value)
        out = []
        for item in value:
            if not _is_real(item):
                raise _bad(where, self.expected, value)
            x = float(item)
            if not self.elem.ok(x):
                raise _bad(where, self.expected, value)
            out.append(x)
        return tuple(out)

    def to_plain(self, value: Any) -> list[float]:
        return list(value)


class _Expr(_Spec):
    expected = "an expression of t (string or number)"

    def convert(self, value: Any, where: str) -> Expression:
        if isinstance(value, Expression):
            value = value.text
        try:
            return parse_expression(value, source=where)
        except ExpressionError as exc:
            raise ScenarioError(str(exc)) from None

    def to_plain(self, value: Any) -> str:
        return value.text


def _fld(default: Any, spec: _Spec, doc: str = "") -> Any:
    """A dataclass field carrying its validation spec and a short description."""
    return field(default=default, metadata={"spec": spec, "doc": doc})


def _req(spec: _Spec, doc: str = "") -> Any:
    """A required dataclass field (no default)."""
    return field(metadata={"spec": spec, "doc": doc})


_ZERO = parse_expression("0", source="default")


def _stack(values: list[Any]) -> np.ndarray:
    return np.stack([np.asarray(v, dtype=float) for v in values], axis=-1)


# --------------------------------------------------------------------------------------------
# Sections
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class SimulationConfig:
    """``[simulation]``: run length, communication step ``T`` and random seed."""

    duration: float = _fld(160.0, _Real(gt=0), "s, simulated time")
    step: float = _fld(0.1, _Real(gt=0), "s, communication (sampling) step T")
    seed: int = _fld(0, _Int(ge=0), "seed of every random draw (sensor noise, ...)")

    @property
    def steps(self) -> int:
        """Number of communication steps, ``round(duration / step)``."""
        return round(self.duration / self.step)

    def times(self) -> np.ndarray:
        """The communication instants ``0, T, ..., steps*T`` (``steps + 1`` values)."""
        return np.arange(self.steps + 1) * self.step


@dataclass(frozen=True)
class PlantConfig:
    """``[plant]``: FMU parameters by name (DESIGN.md sections 2-3) and the start state."""

    m: float = _fld(20.0, _Real(gt=0), "kg, body mass")
    Jz: float = _fld(1.6, _Real(gt=0), "kg m^2, body yaw inertia")
    Jw: float = _fld(0.005, _Real(ge=0), "kg m^2, wheel inertia incl. reflected motor")
    D_theta: float = _fld(0.02, _Real(ge=0), "N m s/rad, viscous wheel friction")
    fc1: float = _fld(0.10, _Real(ge=0), "N m, Coulomb friction wheel 1")
    fc2: float = _fld(0.12, _Real(ge=0), "N m, Coulomb friction wheel 2")
    fc3: float = _fld(0.09, _Real(ge=0), "N m, Coulomb friction wheel 3")
    fc4: float = _fld(0.11, _Real(ge=0), "N m, Coulomb friction wheel 4")
    r: float = _fld(0.05, _Real(gt=0), "m, wheel radius")
    L: float = _fld(0.35, _Real(gt=0), "m, half wheelbase")
    l: float = _fld(0.25, _Real(gt=0), "m, half track")  # noqa: E741 - the paper's name
    w_eps: float = _fld(0.01, _Real(gt=0), "rad/s, tanh smoothing of Coulomb friction")
    model_variant: int = _fld(0, _Int(choices=(0, 1)), "0 Newton-Euler, 1 paper eq. (10)")
    h_max: float = _fld(0.001, _Real(gt=0), "s, longest internal integration sub-step")
    x0: float = _fld(0.0, _Real(), "m, start x")
    y0: float = _fld(0.0, _Real(), "m, start y")
    phi0: float = _fld(0.0, _Real(), "rad, start heading")
    vx0: float = _fld(0.0, _Real(), "m/s, start world velocity x")
    vy0: float = _fld(0.0, _Real(), "m/s, start world velocity y")
    vphi0: float = _fld(0.0, _Real(), "rad/s, start yaw rate")

    def fmu_start_values(self) -> dict[str, float]:
        """All FMU parameters and start states by variable name (``model_variant`` an int)."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def initial_state(self) -> np.ndarray:
        """Start state ``[x0, y0, phi0, vx0, vy0, vphi0]``."""
        return np.array([self.x0, self.y0, self.phi0, self.vx0, self.vy0, self.vphi0])


@dataclass(frozen=True)
class ReferenceConfig:
    """``[reference]``: reference pose ``x(t), y(t), phi(t)`` (m, m, rad), e.g. eq. (34)."""

    x: Expression = _req(_Expr(), "m, reference x(t)")
    y: Expression = _req(_Expr(), "m, reference y(t)")
    phi: Expression = _req(_Expr(), "rad, reference heading phi(t)")

    def evaluate(self, t: float | np.ndarray) -> np.ndarray:
        """Reference pose: shape ``(3,)`` for scalar ``t``, ``(N, 3)`` for ``(N,)``."""
        return _stack([self.x(t), self.y(t), self.phi(t)])

    def derivative(self, t: float | np.ndarray, h: float = 1e-4) -> np.ndarray:
        """Reference velocity (central difference), same shapes as :meth:`evaluate`."""
        return _stack([e.derivative(t, h) for e in (self.x, self.y, self.phi)])

    def state(self, t: float | np.ndarray) -> np.ndarray:
        """Reference state ``[x, y, phi, vx, vy, vphi]`` (eq. 14's r): ``(6,)`` or ``(N, 6)``."""
        return np.concatenate([self.evaluate(t), self.derivative(t)], axis=-1)


@dataclass(frozen=True)
class DisturbanceConfig:
    """``[disturbance]``: body-frame velocity disturbance ``f(t)`` (eq. 35), times ``scale``.

    ``fx, fy`` in m/s, ``fw`` in rad/s. Monte-Carlo trial i of eq. (36) uses ``scale = i/10``.
    """

    fx: Expression = _fld(_ZERO, _Expr(), "m/s, body-frame x disturbance")
    fy: Expression = _fld(_ZERO, _Expr(), "m/s, body-frame y disturbance")
    fw: Expression = _fld(_ZERO, _Expr(), "rad/s, yaw-rate disturbance")
    scale: float = _fld(1.0, _Real(), "factor multiplying fx, fy and fw")

    def evaluate(self, t: float | np.ndarray) -> np.ndarray:
        """``scale * [fx, fy, fw]``: shape ``(3,)`` for scalar ``t``, ``(N, 3)`` for ``(N,)``."""
        return self.scale * _stack([self.fx(t), self.fy(t), self.fw(t)])


@dataclass(frozen=True)
class ExcitationConfig:
    """``[excitation]``: open-loop wheel torques ``tau1..tau4`` [N m] as expressions of t.

    Played by the ``open-loop`` controller (identification experiments, DESIGN.md section 6).
    """

    tau1: Expression = _fld(_ZERO, _Expr(), "N m, torque of wheel 1")
    tau2: Expression = _fld(_ZERO, _Expr(), "N m, torque of wheel 2")
    tau3: Expression = _fld(_ZERO, _Expr(), "N m, torque of wheel 3")
    tau4: Expression = _fld(_ZERO, _Expr(), "N m, torque of wheel 4")


@dataclass(frozen=True)
class ControllerConfig:
    """``[controller]``: MPC settings (eq. 17-18). The paper gives Np, Q and P only."""

    horizon: int = _fld(5, _Int(ge=1), "prediction horizon Np (steps)")
    Q: tuple[float, ...] = _fld(
        (300.0, 300.0, 300.0, 50.0, 50.0, 50.0), _Vector(6, _Real(ge=0)), "state weight diag"
    )
    P: tuple[float, ...] = _fld((1.0,) * 6, _Vector(6, _Real(ge=0)), "terminal weight diag")
    R: tuple[float, ...] = _fld(
        (0.1,) * 4, _Vector(4, _Real(gt=0), scalar=True), "input weight diag (scalar expands)"
    )
    torque_limit: float = _fld(2.0, _Real(gt=0), "N m, |tau_i| bound per wheel")
    du_max: float = _fld(1.0, _Real(gt=0), "N m, max |Delta u| per step")
    v_max: float = _fld(2.0, _Real(gt=0), "m/s, soft bound on |vx|, |vy|")
    vphi_max: float = _fld(3.0, _Real(gt=0), "rad/s, soft bound on |vphi|")
    slack_weight: float = _fld(1e4, _Real(gt=0), "weight of the soft-constraint slack")
    discretization: str = _fld("zoh", _Choice("euler", "zoh"), "euler (eq. 16) or zoh")
    solver: str = _fld("CLARABEL", _Solver(), "CVXPY solver name (upper-cased)")


@dataclass(frozen=True)
class TriggerConfig:
    """``[trigger]``: event-trigger thresholds (eq. 19-22) and the norm p."""

    epsilon: float = _fld(0.05, _Real(gt=0), "HETMPC condition (C): ||e||_p > epsilon")
    sigma: float = _fld(0.005, _Real(gt=0), "HETMPC condition (F): ||e(s)-e(s-T)||_p > sigma")
    etmpc_epsilon: float = _fld(0.01, _Real(gt=0), "ETMPC: ||x - x*|| > etmpc_epsilon")
    norm: int | str = _fld(2, _Norm(), 'norm p: 1, 2 or "inf"')
    states: str = _fld("pose", _Choice("pose", "full"), "error over the pose or the full state")

    @property
    def norm_ord(self) -> float:
        """The norm as an ``ord`` for :func:`numpy.linalg.norm` (1.0, 2.0 or inf)."""
        return math.inf if self.norm == "inf" else float(self.norm)


@dataclass(frozen=True)
class ObserverConfig:
    """``[observer]``: SMO gains (eq. 28, paper: K1 = K2 = 5, K3 = 0.001), ESO and EKF."""

    smo_k1: tuple[float, ...] = _fld((5.0,) * 3, _Vector(3, _Real(gt=0), scalar=True), "K1")
    smo_k2: tuple[float, ...] = _fld((5.0,) * 3, _Vector(3, _Real(gt=0), scalar=True), "K2")
    smo_k3: tuple[float, ...] = _fld((0.001,) * 3, _Vector(3, _Real(gt=0), scalar=True), "K3")
    substeps: int = _fld(10, _Int(ge=1), "observer integration sub-steps per T")
    eso_bandwidth: float = _fld(5.0, _Real(gt=0), "rad/s, ESO bandwidth")
    ekf_q_f: float = _fld(1e-4, _Real(gt=0), "(m/s)^2/s, random-walk density of f")
    ekf_r_floor: float = _fld(1e-4, _Real(gt=0), "m and rad, minimum measurement std")


@dataclass(frozen=True)
class SensorsConfig:
    """``[sensors]``: pose noise and encoder quantization."""

    pose_noise: tuple[float, ...] = _fld(
        (0.0, 0.0, 0.0), _Vector(3, _Real(ge=0)), "std of pose noise [m, m, rad]"
    )
    encoder_counts: int = _fld(0, _Int(ge=0), "counts per revolution (0 = ideal)")


_SECTIONS: dict[str, type] = {
    "simulation": SimulationConfig,
    "plant": PlantConfig,
    "reference": ReferenceConfig,
    "disturbance": DisturbanceConfig,
    "excitation": ExcitationConfig,
    "controller": ControllerConfig,
    "trigger": TriggerConfig,
    "observer": ObserverConfig,
    "sensors": SensorsConfig,
}


def _keys(section: str) -> list[str]:
    return [f.name for f in fields(_SECTIONS[section])]


# --------------------------------------------------------------------------------------------
# The scenario
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Scenario:
    """A validated scenario: one frozen dataclass per section plus its ``source`` path."""

    simulation: SimulationConfig
    plant: PlantConfig
    reference: ReferenceConfig
    disturbance: DisturbanceConfig
    excitation: ExcitationConfig
    controller: ControllerConfig
    trigger: TriggerConfig
    observer: ObserverConfig
    sensors: SensorsConfig
    source: str | None = None

    SECTIONS: ClassVar[tuple[str, ...]] = tuple(_SECTIONS)

    @property
    def name(self) -> str:
        """The scenario's name: the stem of its file, or ``"scenario"``."""
        return Path(self.source).stem if self.source else "scenario"

    def to_dict(self) -> dict[str, Any]:
        """Plain, JSON-serializable data: ``{"source": ..., section: {key: value}}``."""
        out: dict[str, Any] = {"source": self.source}
        for section in _SECTIONS:
            obj = getattr(self, section)
            out[section] = {
                f.name: f.metadata["spec"].to_plain(getattr(obj, f.name)) for f in fields(obj)
            }
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Scenario:
        """Validate plain data (as from :meth:`to_dict` or a parsed TOML file)."""
        if not isinstance(data, Mapping):
            raise ScenarioError(f"<scenario>: expected a mapping of sections, got {_show(data)}")
        raw = dict(data)
        source = raw.pop("source", None)
        if source is not None and not isinstance(source, str):
            raise _bad("<scenario>: source", "a string or null", source)
        return _validate(raw, source or "<scenario>", source, {})

    def with_overrides(self, **overrides: Any) -> Scenario:
        """A new validated scenario with ``{"section.key": value}`` replaced (Python values)."""
        raw = self.to_dict()
        source = raw.pop("source")
        label = source or "<scenario>"
        origins: dict[str, str] = {}
        for key, value in overrides.items():
            _apply_override(raw, key, value, label, "override")
            origins[key] = "override"
        return _validate(raw, label, source, origins)


def _where(label: str, section: str, key: str, origins: Mapping[str, str]) -> str:
    dotted = f"{section}.{key}"
    origin = origins.get(dotted)
    return f"{label}: {origin} {dotted}" if origin else f"{label}: {dotted}"


def _build_section(section: str, raw: Any, label: str, origins: Mapping[str, str]) -> Any:
    cls = _SECTIONS[section]
    if not isinstance(raw, Mapping):
        raise ScenarioError(f"{label}: {section}: expected a table [{section}], got {_show(raw)}")
    names = _keys(section)
    for key in raw:
        if key not in names:
            raise ScenarioError(
                f"{label}: {section}.{key}: unknown key (allowed in [{section}]: "
                + ", ".join(names)
                + ")"
            )
    kwargs: dict[str, Any] = {}
    for f in fields(cls):
        where = _where(label, section, f.name, origins)
        if f.name in raw:
            kwargs[f.name] = f.metadata["spec"].convert(raw[f.name], where)
        elif f.default is MISSING:
            raise ScenarioError(
                f"{where}: required key missing (expected {f.metadata['spec'].expected})"
            )
    return cls(**kwargs)


def _validate(
    raw: Mapping[str, Any], label: str, source: str | None, origins: Mapping[str, str]
) -> Scenario:
    for section in raw:
        if section not in _SECTIONS:
            value = raw[section]
            if isinstance(value, Mapping):
                raise ScenarioError(
                    f"{label}: [{section}]: unknown section (allowed: " + ", ".join(_SECTIONS) + ")"
                )
            raise ScenarioError(
                f"{label}: {section}: top-level keys are not allowed; put keys in a section ("
                + ", ".join(_SECTIONS)
                + ")"
            )
    parts = {
        section: _build_section(section, raw.get(section, {}), label, origins)
        for section in _SECTIONS
    }
    scenario = Scenario(**parts, source=source)
    _check(scenario, label, origins)
    return scenario


def _check(sc: Scenario, label: str, origins: Mapping[str, str]) -> None:
    """Cross-field checks: the step divides the duration; expressions are finite on the run."""
    sim = sc.simulation
    ratio = sim.duration / sim.step
    steps = round(ratio)
    if steps < 1 or abs(steps * sim.step - sim.duration) > 1e-9 * sim.duration:
        raise ScenarioError(
            f"{_where(label, 'simulation', 'step', origins)}: expected a step that divides "
            f"simulation.duration = {sim.duration:g} s into a whole number of steps, "
            f"got {sim.step!r} ({ratio:.6g} steps)"
        )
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
                f"{_where(label, section, key, origins)}: expected an expression finite for "
                f"0 <= t <= {sim.duration:g}, but {what} is not finite at "
                f"t = {grid[bad][0]:g} ({expr.text!r})"
            )


# --------------------------------------------------------------------------------------------
# Overrides, paths, loading
# --------------------------------------------------------------------------------------------


def parse_override(text: str, *, label: str = "--set") -> tuple[str, Any]:
    """Split ``"section.key=value"``; the value is read as a TOML value, else a bare string.

    So ``controller.horizon=8`` gives an int, ``sensors.pose_noise=[0.01,0.01,0.005]`` a list
    and ``reference.x=3*cos(0.1*t)`` (or the same quoted) the string ``"3*cos(0.1*t)"``.
    """
    key, sep, value = text.partition("=")
    key, value = key.strip(), value.strip()
    if not sep or not key:
        raise ScenarioError(f"{label}: --set {text!r}: expected section.key=value")
    parsed: Any = value
    if "\n" not in value and "\r" not in value:
        try:
            doc = tomllib.loads(f"v = {value}")
        except tomllib.TOMLDecodeError:
            doc = {}
        if list(doc) == ["v"]:
            parsed = doc["v"]
    return key, parsed


def _apply_override(raw: dict[str, Any], key: str, value: Any, label: str, origin: str) -> None:
    section, sep, name = key.partition(".")
    if not sep or not section or not name or "." in name:
        raise ScenarioError(f"{label}: {origin} {key!r}: expected a key of the form section.key")
    if section not in _SECTIONS:
        raise ScenarioError(
            f"{label}: {origin} {key}: unknown section {section!r} (allowed: "
            + ", ".join(_SECTIONS)
            + ")"
        )
    names = _keys(section)
    if name not in names:
        raise ScenarioError(
            f"{label}: {origin} {key}: unknown key (allowed in [{section}]: "
            + ", ".join(names)
            + ")"
        )
    current = raw.get(section, {})
    table = dict(current) if isinstance(current, Mapping) else {}
    table[name] = value
    raw[section] = table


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

    ``path`` may also be the bare name of a packaged scenario (see :func:`scenario_path`).
    Raises :class:`ScenarioError` on any problem.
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
    origins: dict[str, str] = {}
    for text in overrides:
        key, value = parse_override(text, label=label)
        _apply_override(raw, key, value, label, "--set")
        origins[key] = "--set"
    return _validate(raw, label, str(file), origins)
