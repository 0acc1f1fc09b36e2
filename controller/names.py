"""Controller names, derived from the trigger and observer registries.

A name is ``TRIGGER`` or ``OBSERVER-TRIGGER`` with the keys of
:data:`controller.triggers.TRIGGERS` and :data:`controller.observers.OBSERVERS`, e.g.
``smo-hetmpc``; ``open-loop`` plays the scenario's ``[excitation]`` torques.
"""

from __future__ import annotations

OPEN_LOOP = "open-loop"
"""The controller that plays the scenario's ``[excitation]`` torques (identification)."""
PAPER_CONTROLLERS = ("mpc", "etmpc", "hetmpc", "eso-etmpc", "smo-hetmpc", "ekf-hetmpc")
"""The paper's Table 1 comparison (and its EKF baseline): what ``compare`` runs by default."""


def parse_controller(name: str) -> tuple[str, str | None]:
    """(trigger name, observer name or None) of a controller name such as ``smo-hetmpc``.

    Raises ``ValueError`` naming the valid names.
    """
    from controller.observers import OBSERVERS
    from controller.triggers import TRIGGERS

    observer, _, trigger = name.rpartition("-")
    if trigger not in TRIGGERS or observer not in ("", *OBSERVERS):
        raise ValueError(f"unknown controller {name!r}; expected one of "
                         f"{', '.join(PAPER_CONTROLLERS)}, {OPEN_LOOP}, or OBSERVER-TRIGGER "
                         f"with OBSERVER in {', '.join(OBSERVERS)} and TRIGGER in "
                         f"{', '.join(TRIGGERS)}")
    return trigger, observer or None
