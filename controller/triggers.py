"""When to re-solve the MPC: periodic, classical event-triggered and hybrid (eq. 19-22).

Every policy answers one question per communication step ``k`` (``k = 0, 1, 2, ...``, time
``k T``): must the QP be solved now?  After a solve at ``t_k`` the controller keeps applying the
stored sequence ``u*(s | t_k)``; the sequence holds ``Np`` (``horizon``) inputs, so whatever the
event condition says a policy fires

* on its first call (nothing has been solved yet), and
* whenever ``k - t_k >= max_interval`` (eq. 22 with ``max_interval = Np``, the default: the
  stored sequence has run out; a longer ``max_interval`` lets a continuation law of
  :mod:`controller.continuation` carry the interval on, docs/design.md §4.6).

Inputs of :meth:`TriggerPolicy.decide`:

``error``
    the tracking error ``e(k) = x(k) - r(k)`` of eq. (14)/(19), a 6-vector over the controller
    state ``[x, y, phi, vx, vy, vphi]``;
``prediction_error``
    ``x(k) - x*(k | t_k)``: the measured state minus the state the last solve predicted for
    step ``k`` (``None`` when there is no valid prediction).

``components`` selects what the norm sees: ``"pose"`` the first three entries (position and
heading, the paper's tracking objective), ``"full"`` all six.  The norm order ``p`` is one of
1, 2 or inf (the paper leaves ``p`` open).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from typing import Annotated, Any, ClassVar, Literal

import numpy as np
from pydantic import Field, PlainSerializer, PlainValidator

from controller.continuation import CONTINUATIONS
from controller.settings import NonNegative, PositiveInt, Settings, registry_section

__all__ = [
    "TRIGGERS",
    "ETMPCTrigger",
    "HybridTrigger",
    "Norm",
    "PeriodicTrigger",
    "TriggerPolicy",
    "TriggerSettings",
    "build_trigger",
]

_COMPONENTS = {"pose": 3, "full": 6}


def _norm(value: Any) -> float:
    """The norm order p as a float: 1, 2 or "inf" (TOML's bare ``inf`` too)."""
    if isinstance(value, str) and value.strip().lower() == "inf":
        return math.inf
    if isinstance(value, int | float) and not isinstance(value, bool) \
            and float(value) in (1.0, 2.0, math.inf):
        return float(value)
    raise ValueError('expected 1, 2 or "inf"')


Norm = Annotated[float, PlainValidator(_norm),
                 PlainSerializer(lambda p: "inf" if math.isinf(p) else int(p))]
"""The norm order p of the trigger conditions, held as an ``ord`` for
:func:`numpy.linalg.norm` (1.0, 2.0 or inf); written back as 1, 2 or "inf"."""


def _flat(vector: np.ndarray) -> np.ndarray:
    """``vector`` as a 1-D float array (itself when it is one: called per step)."""
    v = np.asarray(vector, dtype=float)
    return v if v.ndim == 1 else v.reshape(-1)


class TriggerPolicy(ABC):
    """Decides once per communication step whether the MPC is re-solved.

    Subclasses implement :meth:`_event` (the event condition between forced solves) and may
    keep history in :meth:`_observe`.  Attributes:

    ``last_solve``
        ``t_k``, the step of the last firing (``None`` before the first);
    ``solves``
        number of firings since :meth:`reset` (the paper's "triggered times", TT);
    ``last_reason``
        why the last call fired: ``"initial"``, ``"horizon"``, ``"event"``, or ``None``.
    """

    name: ClassVar[str] = "abstract"
    #: whether :meth:`_event` reads ``prediction_error``; a policy that does not gets None
    #: from the controller, which then skips computing it
    reads_prediction: ClassVar[bool] = True

    class Settings(Settings):
        """The policy's own thresholds (none for this one); ``[trigger.NAME]``."""

    def __init__(self, horizon: int, norm: float = 2.0, components: str = "pose",
                 max_interval: int | None = None, **thresholds: float) -> None:
        """horizon: Np (the scenario's ``controller.horizon``, validated there); norm: p,
        1, 2 or inf; components: "pose" or "full"; max_interval: the longest interval
        [steps] (None: the horizon); thresholds: the fields of :class:`Settings`, validated
        by it."""
        self.horizon = int(horizon)
        self.max_interval = self.horizon if max_interval is None else int(max_interval)
        self.norm = _norm(norm)
        self.components = components
        self._size = _COMPONENTS[components]  # entries the norm sees
        #: the validated thresholds (:class:`Settings` of the subclass)
        self.settings = self.Settings(**thresholds)
        self.last_solve: int | None = None
        self.solves = 0
        self.last_reason: str | None = None
        self._last_k: int | None = None

    @classmethod
    def from_settings(cls, horizon: int, section: TriggerSettings) -> TriggerPolicy:
        """The policy for the scenario's ``[trigger]`` section (its own subsection and the
        shared norm and components)."""
        own = getattr(section, cls.name, cls.Settings())
        return cls(horizon, norm=section.norm, components=section.states,
                   max_interval=section.max_interval, **own.model_dump())

    def reset(self) -> None:
        """Forget all history: the next call is a first call again."""
        self.last_solve = None
        self.solves = 0
        self.last_reason = None
        self._last_k = None

    def measure(self, vector: np.ndarray) -> float:
        """``||vector||_p`` over the selected components (first 3 for "pose", all 6 for
        "full"); the input is a 6-state vector (a 3-vector is accepted for "pose")."""
        v = _flat(vector)
        n = self._size
        if v.size != n:
            if v.size != 6:
                raise ValueError(f"expected a 6-state error vector, got shape "
                                 f"{np.shape(vector)}")
            v = v[:n]
        # numpy.linalg.norm's own operations for these orders, without its dispatch
        if self.norm == 2.0:
            value = math.sqrt(v.dot(v))
        elif self.norm == 1.0:
            value = float(np.abs(v).sum())
        else:
            value = float(np.abs(v).max())
        # A non-finite error is an emergency, not a reason to keep the old sequence.
        return value if math.isfinite(value) else np.inf

    def decide(self, k: int, error: np.ndarray, prediction_error: np.ndarray | None) -> bool:
        """True when the MPC must be solved at step ``k``; the policy then records ``t_k = k``.

        Parameters
        ----------
        k : int
            The step; called exactly once per step, ``k`` increasing.
        error : numpy.ndarray
            (6,) tracking error ``x(k) - r(k)`` of eq. (19).
        prediction_error : numpy.ndarray or None
            (6,) ``x(k) - x*(k | t_k)``; None without a valid prediction.

        Returns
        -------
        bool
            Whether to solve now (the reason is in :attr:`last_reason`).

        Raises
        ------
        ValueError
            ``k`` not larger than the previous one (a policy cannot fire twice in a step).
        """
        k = int(k)
        if self._last_k is not None and k <= self._last_k:
            raise ValueError(f"decide() called with k={k} after k={self._last_k}; "
                             "steps must strictly increase")
        self._last_k = k
        if self.last_solve is None:
            fire, reason = True, "initial"
        elif k - self.last_solve >= self.max_interval:
            fire = True
            reason = "horizon" if self.max_interval == self.horizon else "max_interval"
        else:
            fire = self._event(k, error, prediction_error)
            reason = "event" if fire else None
        self._observe(k, error)
        if fire:
            self.last_solve = k
            self.solves += 1
        self.last_reason = reason
        return fire

    @abstractmethod
    def _event(self, k: int, error: np.ndarray, prediction_error: np.ndarray | None) -> bool:
        """The event condition at ``t_k < k < t_k + Np``."""

    def _observe(self, k: int, error: np.ndarray) -> None:  # noqa: B027 - optional hook
        """Hook called on every step after the decision (history for the next step)."""

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(horizon={self.horizon}, norm={self.norm}, "
                f"components={self.components!r})")


class PeriodicTrigger(TriggerPolicy):
    """Plain MPC: solve at every step."""

    name = "mpc"
    reads_prediction = False

    def _event(self, k: int, error: np.ndarray, prediction_error: np.ndarray | None) -> bool:
        return True


class ETMPCTrigger(TriggerPolicy):
    """Classical event-triggered MPC (the paper's ref. 20).

    Fires when ``||x(k) - x*(k | t_k)||_p > epsilon``: the measured state has left the
    trajectory the last solve predicted.  A missing prediction (``prediction_error is None``
    after a solve, e.g. because that solve failed) fires too: there is nothing valid to follow.
    """

    name = "etmpc"

    class Settings(Settings):
        """``[trigger.etmpc]``."""

        epsilon: NonNegative = Field(0.01, description="||x - x*||_p > epsilon fires [m, rad]")

    def __init__(self, horizon: int, epsilon: float, norm: float = 2.0,
                 components: str = "pose", max_interval: int | None = None) -> None:
        super().__init__(horizon, norm, components, max_interval, epsilon=epsilon)
        self.epsilon = self.settings.epsilon

    def _event(self, k: int, error: np.ndarray, prediction_error: np.ndarray | None) -> bool:
        if prediction_error is None:
            return True
        return self.measure(prediction_error) > self.epsilon


class HybridTrigger(TriggerPolicy):
    """The hybrid trigger of HETMPC (eq. 19-22).

    With ``e(k) = x(k) - r(k)`` (eq. 19) the two events are

    * C (eq. 20a): ``||e(k)||_p > epsilon`` (the robot is off the reference), and
    * F (eq. 20b): ``||e(k) - e(k-1)||_p > sigma`` (the error is moving, not settled),

    and the policy fires at the first step where both hold (eq. 21), in any case at
    ``t_k + Np`` (eq. 22).  The policy keeps ``e(k-1)`` itself (the error passed at the previous
    call; if a step was skipped, the last error it saw).

    Interpretation (documented decision): eq. (20b) writes F for ``mu > t_k + T``, so read
    literally the earliest F-triggered re-solve would be at ``t_k + 2T``.  The paper's Table 1
    (958 HETMPC solves in 1600 steps with ``Np = 5``) needs one-step intervals, so by default
    F is evaluated from ``k = t_k + 1`` on, using ``e(t_k)`` as ``e(k-1)`` there.
    ``f_from_second_step=True`` gives the literal reading (F only from ``t_k + 2`` on).
    """

    name = "hetmpc"
    reads_prediction = False

    class Settings(Settings):
        """``[trigger.hetmpc]``."""

        epsilon: NonNegative = Field(0.05, description="condition C: ||e||_p > epsilon")
        sigma: NonNegative = Field(0.005, description="condition F: ||e(s) - e(s-T)||_p > sigma")
        f_from_second_step: bool = Field(
            False, description="the literal reading of eq. (20b): F only from t_k + 2T")

    def __init__(self, horizon: int, epsilon: float, sigma: float, norm: float = 2.0,
                 components: str = "pose", f_from_second_step: bool = False,
                 max_interval: int | None = None) -> None:
        super().__init__(horizon, norm, components, max_interval, epsilon=epsilon,
                         sigma=sigma, f_from_second_step=f_from_second_step)
        self.epsilon = self.settings.epsilon
        self.sigma = self.settings.sigma
        self.f_from_second_step = self.settings.f_from_second_step
        self._previous_error: np.ndarray | None = None

    def reset(self) -> None:
        super().reset()
        self._previous_error = None

    def _event(self, k: int, error: np.ndarray, prediction_error: np.ndarray | None) -> bool:
        assert self.last_solve is not None
        if self.measure(error) <= self.epsilon:  # C
            return False
        if self.f_from_second_step and k - self.last_solve < 2:
            return False
        if self._previous_error is None:
            return False
        change = _flat(error) - self._previous_error
        return self.measure(change) > self.sigma  # F

    def _observe(self, k: int, error: np.ndarray) -> None:
        self._previous_error = _flat(error).copy()

    def __repr__(self) -> str:
        return (f"HybridTrigger(horizon={self.horizon}, epsilon={self.epsilon}, "
                f"sigma={self.sigma}, norm={self.norm}, components={self.components!r}, "
                f"f_from_second_step={self.f_from_second_step})")


TRIGGERS: dict[str, type[TriggerPolicy]] = {
    cls.name: cls for cls in (PeriodicTrigger, ETMPCTrigger, HybridTrigger)
}
"""The trigger policies by name (the last part of a controller name, e.g. ``smo-hetmpc``).
A new policy: a subclass with ``name``, ``Settings`` and ``_event``, and a line here."""


class _SharedTriggerSettings(Settings):
    """``[trigger]``: what every policy shares; each policy's thresholds in a subsection."""

    norm: Norm = Field(2.0, description='norm p of the conditions: 1, 2 or "inf"')
    states: Literal["pose", "full"] = Field(
        "pose", description="what the norm sees: the pose or the full state")
    max_interval: PositiveInt | None = Field(
        None, description="longest interval between solves [steps], >= the horizon; "
        "none: the horizon (eq. 22)")
    continuation: Literal[tuple(CONTINUATIONS)] = Field(
        "hold", description="law after the stored sequence (docs/design.md §4.6)")


TriggerSettings = registry_section("TriggerSettings", TRIGGERS, _SharedTriggerSettings,
                                   module=__name__)
"""The ``[trigger]`` section: ``norm``, ``states`` and ``[trigger.NAME]`` per policy in
:data:`TRIGGERS` that has thresholds."""


def build_trigger(name: str, horizon: int, section: TriggerSettings) -> TriggerPolicy:
    """The policy called ``name`` from the ``[trigger]`` section.

    Parameters
    ----------
    name : str
        A key of :data:`TRIGGERS` (``mpc``, ``etmpc``, ``hetmpc``).
    horizon : int
        Np, the most steps between solves (eq. 22).
    section : TriggerSettings
        The scenario's ``[trigger]`` section.

    Returns
    -------
    TriggerPolicy
    """
    return TRIGGERS[name].from_settings(horizon, section)
