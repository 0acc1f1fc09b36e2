"""Controller names: which trigger and which observer each one composes."""

from __future__ import annotations

#: the paper's controllers (DESIGN.md section 5a); any "[observer-]trigger" name is accepted,
#: e.g. "eso-hetmpc", with trigger in TRIGGERS and observer in OBSERVERS.
CONTROLLERS = ("mpc", "etmpc", "hetmpc", "eso-etmpc", "smo-hetmpc", "ekf-hetmpc")
TRIGGERS = {"mpc": "periodic", "etmpc": "etmpc", "hetmpc": "hetmpc"}
OBSERVERS = ("smo", "eso", "ekf")
OPEN_LOOP = "open-loop"


def parse_controller(name: str) -> tuple[str, str]:
    """(trigger kind, observer kind) of a controller name such as ``smo-hetmpc``."""
    observer, _, trigger = name.rpartition("-")
    if trigger not in TRIGGERS or observer not in ("", *OBSERVERS):
        raise ValueError(f"unknown controller {name!r}; expected one of "
                         f"{', '.join(CONTROLLERS)}, {OPEN_LOOP}, or OBSERVER-TRIGGER with "
                         f"OBSERVER in {', '.join(OBSERVERS)} and TRIGGER in "
                         f"{', '.join(TRIGGERS)}")
    return TRIGGERS[trigger], observer or "none"
