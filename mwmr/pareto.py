"""``mwmr pareto``: each controller's trade-off between MPC solves and tracking error.

An event trigger trades solves for tracking, so one threshold per method says little about
which rule is better. For each controller this sweeps its trigger's thresholds (every number
in its ``[trigger.NAME]`` table, ``points`` values each, geometrically from a quarter to four
times the scenario's value), and for the extended variants ``NAME+lqr`` (the terminal-LQR
continuation of docs/design.md §4.6) also ``trigger.max_interval`` from 2 to 8 horizons;
``horizons`` adds ``controller.horizon`` as an axis. Every run is one point (triggers,
``iae_x + iae_y``); a controller's front is its non-dominated points (docs/design.md §5.5).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from controller.names import PAPER_CONTROLLERS, parse_controller
from controller.triggers import TRIGGERS
from mwmr import plots
from mwmr.parallel import Job, run_many
from plant_fmu.files import write_atomic, write_json_atomic

EXTENDED = "+lqr"
"""Suffix of a controller run with the terminal-LQR continuation past the horizon."""
IAE_TARGETS = (0.5, 1.0, 1.5, 2.0, 3.0, 5.0, 10.0, 20.0, 30.0)
"""Default targets of ``iae_x + iae_y`` [m s] for ``fewest_triggers_at``."""
METRICS = ("triggers", "controller_cpu_s", "iae_x", "iae_y", "ise_x", "ise_y",
           "mean_interval_steps")


def default_variants() -> list[str]:
    """The paper's controllers and their extended variants (periodic MPC has none)."""
    return [*PAPER_CONTROLLERS, *(f"{c}{EXTENDED}" for c in PAPER_CONTROLLERS if c != "mpc")]


def parse_variant(label: str) -> tuple[str, bool]:
    """``(controller name, extended)`` of ``smo-hetmpc`` or ``smo-hetmpc+lqr``.

    Raises ``ValueError`` for an unknown controller, or an extended periodic MPC.
    """
    name, extended = label.removesuffix(EXTENDED), label.endswith(EXTENDED)
    trigger, _ = parse_controller(name)
    if extended and not TRIGGERS[trigger].Settings.model_fields:
        raise ValueError(f"{label}: {name} solves at every step; it has no {EXTENDED} variant")
    return name, extended


def geometric(value: float, points: int, low: float = 0.25, high: float = 4.0) -> list[float]:
    """``points`` values from ``low * value`` to ``high * value``, geometric (``value`` for 1)."""
    if points == 1:
        return [value]
    return [float(v) for v in value * np.geomspace(low, high, points)]


@dataclass(frozen=True)
class Point:
    """One run of the sweep: a controller variant and its settings (``--set`` keys)."""

    label: str
    controller: str
    settings: dict


def grid(scenario, labels: Sequence[str], points: int,
         horizons: Sequence[int] | None = None) -> list[Point]:
    """Every run of the sweep (module docstring).

    Parameters
    ----------
    scenario : scenarios.Scenario
        The base scenario; its thresholds are the centres of the grids.
    labels : sequence of str
        Controller names, ``NAME+lqr`` for the extended variants.
    points : int
        Values per swept setting (>= 1).
    horizons : sequence of int, optional
        Values of ``controller.horizon`` (default: the scenario's).

    Returns
    -------
    list of Point
    """
    out = []
    for label in labels:
        name, extended = parse_variant(label)
        trigger = parse_controller(name)[0]
        own = getattr(scenario.trigger, trigger, None)
        axes: dict[str, list] = {}
        if own is not None:
            for key, value in own.model_dump().items():
                if isinstance(value, float):
                    axes[f"trigger.{trigger}.{key}"] = geometric(value, points)
        for horizon in horizons or [scenario.controller.horizon]:
            base = {"controller.horizon": horizon}
            if extended:
                base["trigger.continuation"] = "terminal-lqr"
                lengths = sorted({int(round(v)) for v in geometric(
                    4.0 * horizon, points, 0.5, 2.0)})
                axes_h = {**axes, "trigger.max_interval": lengths}
            else:
                base["trigger.max_interval"] = None
                axes_h = axes
            keys = list(axes_h)
            for values in itertools.product(*(axes_h[k] for k in keys)):
                out.append(Point(label, name, {**base, **dict(zip(keys, values, strict=True))}))
    return out


def front(rows: pd.DataFrame) -> pd.DataFrame:
    """The non-dominated rows in (``triggers``, ``iae_x + iae_y``), both minimized, sorted
    by triggers."""
    pts = rows.assign(iae=rows["iae_x"] + rows["iae_y"]).sort_values(["triggers", "iae"])
    keep, best = [], math.inf
    for index, row in pts.iterrows():
        if row["iae"] < best:
            keep.append(index)
            best = row["iae"]
    return pts.loc[keep]


def fewest_triggers(fronts: dict[str, pd.DataFrame], targets: Sequence[float]) -> dict:
    """For each IAE target, the fewest triggers each front needs to reach it (None: never)."""
    out = {}
    for target in targets:
        out[f"{target:g}"] = {
            label: (int(f.loc[f["iae"] <= target, "triggers"].min())
                    if (f["iae"] <= target).any() else None)
            for label, f in fronts.items()}
    return out


def pareto(scenario, out_dir: Path, labels: Sequence[str] | None = None, points: int = 3,
           horizons: Sequence[int] | None = None, iae_targets: Sequence[float] = IAE_TARGETS,
           workers: int | None = None, scheduler: str | None = None,
           progress: bool = True) -> dict:
    """Run the sweep; write ``pareto.csv``, ``summary.json`` and ``pareto.png``.

    Parameters
    ----------
    scenario : scenarios.Scenario
        The base scenario.
    out_dir : Path
        Output folder.
    labels : sequence of str, optional
        Controllers (``NAME`` or ``NAME+lqr``); default :func:`default_variants`.
    points : int
        Values per swept setting.
    horizons : sequence of int, optional
        ``controller.horizon`` values (default: the scenario's).
    iae_targets : sequence of float
        Targets of ``iae_x + iae_y`` for ``fewest_triggers_at``.
    workers, scheduler
        As for :func:`mwmr.parallel.run_many`.
    progress : bool
        Progress bar over the runs.

    Returns
    -------
    dict
        The summary written to ``summary.json``.
    """
    out_dir = Path(out_dir)
    labels = list(labels or default_variants())
    runs = grid(scenario, labels, points, horizons)
    jobs = [Job(scenario.with_overrides(**p.settings), p.controller) for p in runs]
    results = run_many(jobs, workers=workers, scheduler=scheduler, progress=progress,
                       desc="pareto runs")
    rows = []
    for p, r in zip(runs, results, strict=True):
        row = {"controller": p.label, **p.settings, "error": r["error"]}
        m = r["metrics"] or {}
        if m:
            row.update(triggers=m["triggers"], controller_cpu_s=m["controller_cpu_s"],
                       iae_x=m["iae"]["x"], iae_y=m["iae"]["y"], ise_x=m["ise"]["x"],
                       ise_y=m["ise"]["y"], mean_interval_steps=m["mean_interval_steps"])
        rows.append(row)
    table = pd.DataFrame(rows)
    settings = sorted({k for p in runs for k in p.settings})
    table = table.reindex(columns=["controller", *settings, *METRICS, "error"])
    good = table[table["error"].isna()]
    fronts = {label: front(good[good["controller"] == label]) for label in labels
              if (good["controller"] == label).any()}
    summary = {
        "scenario": str(scenario.source),
        "points": points,
        "runs": len(table),
        "failed_runs": int(table["error"].notna().sum()),
        "fronts": {label: _records(f) for label, f in fronts.items()},
        "fewest_triggers_at": fewest_triggers(fronts, iae_targets),
    }
    write_atomic(out_dir / "pareto.csv", lambda tmp: table.to_csv(tmp, index=False))
    write_json_atomic(out_dir / "summary.json", summary)
    figure = plots.save(plots.pareto(good, fronts), out_dir / "pareto.png")
    print(format_fronts(fronts))
    print(f"wrote {out_dir / 'pareto.csv'}, {out_dir / 'summary.json'}, {figure.name}")
    return summary


def _records(f: pd.DataFrame) -> list[dict]:
    """JSON rows of a front (NaN as null; no timings, so a summary is reproducible)."""
    return [{k: (None if isinstance(v, float) and math.isnan(v) else v)
             for k, v in row.items() if k not in ("error", "controller_cpu_s")}
            for row in f.to_dict(orient="records")]


def format_fronts(fronts: dict[str, pd.DataFrame]) -> str:
    """Each front as text: triggers and iae_x + iae_y of its points."""
    lines = []
    for label, f in fronts.items():
        pts = ", ".join(f"{int(r.triggers)}/{r.iae:.2f}" for r in f.itertuples())
        lines.append(f"{label:<18} {len(f):>2} points (triggers/IAE x+y): {pts}")
    return "\n".join(lines)
