"""What a run will cost, estimated before it starts; refusing what cannot finish sensibly.

Valid settings can still ask for a run that never ends or exhausts memory (``h_max = 1e-9``:
a hundred million FMU sub-steps per communication step). :func:`estimate` counts the work
from the scenario alone, :func:`check` refuses a run beyond :data:`LIMITS` with one line
naming the keys and the numbers; ``--force`` skips the check.
"""

from __future__ import annotations

import math

LIMITS = {
    "steps": 2_000_000,
    "fmu_substeps_per_step": 100_000,
    "fmu_substeps": 2_000_000_000,
    "observer_substeps": 10_000,
    "horizon": 200,
}
"""Largest accepted value of each estimate (a run at the limits takes hours, not years)."""
KEYS = {
    "steps": "simulation.duration / simulation.step",
    "fmu_substeps_per_step": "simulation.step / plant.h_max",
    "fmu_substeps": "steps x sub-steps per step",
    "observer_substeps": "observer.NAME.substeps",
    "horizon": "controller.horizon",
}
"""Where each estimate comes from, for the message."""
LOG_ROW_BYTES = 360
"""About one row of ``log.csv``."""


class BudgetError(Exception):
    """A run would exceed :data:`LIMITS` (exit status 2)."""


def estimate(scenario) -> dict[str, float]:
    """The work a run of ``scenario`` asks for.

    Parameters
    ----------
    scenario : scenarios.Scenario
        The validated scenario.

    Returns
    -------
    dict
        ``steps``, ``fmu_substeps_per_step``, ``fmu_substeps``, ``observer_substeps``
        (per update), ``horizon``, ``qp_variables`` and ``log_mb``.
    """
    sim = scenario.simulation
    steps = sim.duration / sim.step
    per_step = math.ceil(sim.step / scenario.plant.h_max * (1.0 - 1e-12))
    horizon = scenario.controller.horizon
    return {
        "steps": steps,
        "fmu_substeps_per_step": per_step,
        "fmu_substeps": steps * per_step,
        "observer_substeps": max(getattr(getattr(scenario.observer, name), "substeps", 0)
                                 for name in type(scenario.observer).model_fields),
        "horizon": horizon,
        "qp_variables": horizon * (6 + 4 + 3) + 6,
        "log_mb": steps * LOG_ROW_BYTES / 1e6,
    }


def check(scenario, label: str) -> dict[str, float]:
    """:func:`estimate`, and refuse a run beyond :data:`LIMITS`.

    Parameters
    ----------
    scenario : scenarios.Scenario
        The validated scenario.
    label : str
        Its file, for the message.

    Returns
    -------
    dict
        The estimate.

    Raises
    ------
    BudgetError
        Naming each estimate over its limit, where it comes from, and ``--force``.
    """
    cost = estimate(scenario)
    over = [f"{name} = {cost[name]:.3g} > {limit:.3g} ({KEYS[name]})"
            for name, limit in LIMITS.items() if cost[name] > limit]
    if over:
        raise BudgetError(f"{label}: this run would not finish sensibly: {'; '.join(over)}; "
                          f"log about {cost['log_mb']:.3g} MB. Change the settings, or "
                          "--force to run it anyway")
    return cost
