"""Settings models: the pydantic building blocks every section uses, and the MPC's own.

Each component has one frozen pydantic model of its settings, validated once where the data
enters (a scenario file, ``--set``, a notebook): :class:`MPCSettings` here (the scenario's
``[controller]`` section; kept out of :mod:`controller.mpc` so that reading a scenario does
not import CVXPY), each trigger's and each observer's ``Settings`` beside its class. The
types below carry the rules (finite, bounds, vector lengths), so a rule is written once.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, create_model, field_validator

__all__ = [
    "FAST_SOLVER",
    "Finite",
    "MPCSettings",
    "NonNegative",
    "NonNegativeInt",
    "Positive",
    "PositiveInt",
    "Settings",
    "Vector",
    "broadcast",
    "registry_section",
]


class Settings(BaseModel):
    """Base of every settings model: frozen, unknown keys rejected, validated defaults."""

    model_config = ConfigDict(frozen=True, extra="forbid", validate_default=True)


Finite = Annotated[float, Field(strict=True, allow_inf_nan=False)]
"""A finite number (an integer is accepted; a boolean or a string is not)."""
Positive = Annotated[float, Field(strict=True, allow_inf_nan=False, gt=0)]
"""A finite number > 0."""
NonNegative = Annotated[float, Field(strict=True, allow_inf_nan=False, ge=0)]
"""A finite number >= 0."""
PositiveInt = Annotated[int, Field(strict=True, ge=1)]
"""An integer >= 1."""
NonNegativeInt = Annotated[int, Field(strict=True, ge=0)]
"""An integer >= 0."""


def broadcast(n: int):
    """A before-validator that expands a scalar to ``n`` equal entries (``R = 0.1``) and
    takes a numpy array as a list."""

    def expand(value: Any) -> Any:
        if hasattr(value, "tolist") and not isinstance(value, int | float):
            value = value.tolist()  # numpy array (or numpy scalar, then expanded below)
        if isinstance(value, int | float) and not isinstance(value, bool):
            return (value,) * n
        return value

    return BeforeValidator(expand)


def Vector(element: Any, n: int) -> Any:  # noqa: N802 - reads like a type
    """A tuple of exactly ``n`` entries of ``element`` (a list is accepted)."""
    return Annotated[tuple[element, ...], Field(min_length=n, max_length=n)]


def registry_section(name: str, registry: Mapping[str, Any], base: type[Settings] = Settings,
                     module: str = __name__) -> type[Settings]:
    """A section model with one sub-table per registered kind that has settings.

    Parameters
    ----------
    name : str
        Name of the model class.
    registry : mapping
        Kind name -> class with a ``Settings`` model (``TRIGGERS``, ``OBSERVERS``).
    base : type
        The section's own shared fields, if any.
    module : str
        The module the model is defined in (``__name__`` of the caller, for pickling).

    Returns
    -------
    type
        The model: ``base``'s fields plus ``NAME: cls.Settings`` (defaults for all).
    """
    tables = {key: (cls.Settings, Field(default_factory=cls.Settings))
              for key, cls in registry.items() if cls.Settings.model_fields}
    return create_model(name, __base__=base, __module__=module, **tables)


FAST_SOLVER = "DAQP"
"""``controller.solver`` of the condensed QP solved by DAQP's own API (docs/design.md §4.2a);
every other accepted name is a solver CVXPY calls (CVXPY's own DAQP interface is not used)."""


class MPCSettings(Settings):
    """``[controller]``: the MPC of eq. (17)-(18); the paper gives Np, Q and P only.

    The input bound is ``|u_i| <= torque_limit - fc_i`` so that the friction feed-forward
    ``tau = u + Fc(w)`` stays inside the torque limit (docs/design.md §4.2).
    """

    horizon: PositiveInt = Field(5, description="prediction horizon Np [steps]")
    Q: Vector(NonNegative, 6) = Field((300.0, 300.0, 300.0, 50.0, 50.0, 50.0),
                                      description="stage weights on x_j - r_j, j = 1..Np")
    P: Vector(NonNegative, 6) = Field((1.0,) * 6, description="terminal weights added at Np")
    R: Annotated[Vector(Positive, 4), broadcast(4)] = Field(
        (0.1,) * 4, description="weights on Delta u_j [1/(N m)^2] (a scalar expands)")
    torque_limit: Positive = Field(2.0, description="|tau_i| bound per wheel [N m]")
    du_max: Positive = Field(1.0, description="|Delta u| bound per step [N m]")
    v_max: Positive = Field(2.0, description="soft bound on |vx|, |vy| [m/s]")
    vphi_max: Positive = Field(3.0, description="soft bound on |vphi| [rad/s]")
    slack_weight: Positive = Field(1e4, description="L1 weight of the soft-bound slack")
    discretization: Literal["euler", "zoh", "zoh-closed"] = Field(
        "zoh", description="euler (eq. 16), exact zero-order hold (matrix exponential) or "
        "the same in closed form (cheaper, equal to rounding)")
    solver: str = Field("CLARABEL", description=(
        f"{FAST_SOLVER}: the condensed QP through DAQP's own API (fast); any other: a solver "
        "CVXPY has installed (CLARABEL: the reference)"))
    warm_start: bool = Field(True, description="let CVXPY reuse the cached solver (CVXPY "
                             "solvers only)")
    delay_steps: NonNegativeInt = Field(
        0, description="computation delay: the torques act this many steps after the "
        "measurement they were computed from (the master applies them)")
    shift_velocity_reference: bool = Field(
        True, description="track v_ref - R(phi) f_hat with a disturbance estimate")

    @field_validator("solver", mode="before")
    @classmethod
    def _installed_solver(cls, value: Any) -> str:
        if not isinstance(value, str):
            raise ValueError("expected a solver name (string)")
        import cvxpy  # here, not at import: a scenario is read without CVXPY otherwise

        name = value.strip().upper()
        accepted = [FAST_SOLVER] + [s for s in cvxpy.installed_solvers() if s != FAST_SOLVER]
        if name not in accepted:
            raise ValueError(f"expected {FAST_SOLVER} (the condensed QP) or a solver CVXPY "
                             "has installed: " + ", ".join(accepted[1:]))
        return name
