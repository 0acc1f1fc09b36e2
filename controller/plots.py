"""Figures of the paper (Figs. 2-6) from one or several run logs.

Every function takes ``runs``: controller name -> log DataFrame (``controller.master``'s
``log.csv``), so one run and a comparison of several share the same code.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from mwmr.files import write_atomic

AXES = (("x", "m"), ("y", "m"), ("phi", "rad"))


def _save(fig: Figure, path: Path) -> Path:
    write_atomic(path, lambda tmp: fig.savefig(tmp, format="png", dpi=110))
    return path


def trajectory(runs: dict[str, pd.DataFrame], path: Path) -> Path:
    """Fig. 2: the path in the plane against the reference."""
    fig = Figure(figsize=(6.5, 4.5))
    ax = fig.subplots()
    first = next(iter(runs.values()))
    ax.plot(first["x_ref"], first["y_ref"], "k--", lw=1.5, label="reference")
    for name, log in runs.items():
        ax.plot(log["x_true"], log["y_true"], lw=1, label=name)
    ax.set(xlabel="x [m]", ylabel="y [m]", title="Trajectory tracking", aspect="equal")
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.18), ncol=4)
    fig.tight_layout()
    return _save(fig, path)


def errors(runs: dict[str, pd.DataFrame], path: Path) -> Path:
    """Fig. 3: tracking errors over time, per axis."""
    fig = Figure(figsize=(7, 6.5))
    axes = fig.subplots(3, 1, sharex=True)
    for ax, (axis, unit) in zip(axes, AXES, strict=True):
        for name, log in runs.items():
            ax.plot(log["time"], log[f"{axis}_true"] - log[f"{axis}_ref"], lw=0.9, label=name)
        ax.set_ylabel(f"e_{axis} [{unit}]")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, ncol=3)
    axes[-1].set_xlabel("time [s]")
    return _save(fig, path)


def iae(runs: dict[str, pd.DataFrame], path: Path) -> Path:
    """Fig. 4: integral of the absolute tracking error over time, per axis."""
    fig = Figure(figsize=(10, 3.4))
    axes = fig.subplots(1, 3)
    for ax, (axis, unit) in zip(axes, AXES, strict=True):
        for name, log in runs.items():
            step = float(log["time"].diff().median())
            err = np.abs(log[f"{axis}_true"] - log[f"{axis}_ref"])
            ax.plot(log["time"], np.cumsum(err) * step, lw=1, label=name)
        ax.set(xlabel="time [s]", ylabel=f"IAE {axis} [{unit} s]")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def disturbance_estimates(times: np.ndarray, truth: np.ndarray,
                          estimates: dict[str, np.ndarray], path: Path, title: str = "") -> Path:
    """Disturbance estimates (name -> (N, 3) array of fx, fy, fw) against the truth (N, 3)."""
    fig = Figure(figsize=(7, 6.5))
    axes = fig.subplots(3, 1, sharex=True)
    for j, (ax, comp, unit) in enumerate(zip(axes, ("fx", "fy", "fw"), ("m/s", "m/s", "rad/s"),
                                             strict=True)):
        ax.plot(times, truth[:, j], "k", lw=1.5, label="true")
        for name, est in estimates.items():
            ax.plot(times, est[:, j], lw=0.9, label=name)
        ax.set_ylabel(f"{comp} [{unit}]")
        ax.grid(alpha=0.3)
    if title:
        axes[0].set_title(title)
    axes[0].legend(fontsize=8, ncol=3)
    axes[-1].set_xlabel("time [s]")
    return _save(fig, path)


def disturbance(runs: dict[str, pd.DataFrame], path: Path) -> Path:
    """Fig. 5: the estimates of the runs that have an observer against the true disturbance."""
    first = next(iter(runs.values()))
    hats = ["fx_hat", "fy_hat", "fw_hat"]
    estimates = {name: log[hats].to_numpy() for name, log in runs.items()
                 if np.any(log[hats].to_numpy() != 0)}
    return disturbance_estimates(first["time"].to_numpy(), first[["fx", "fy", "fw"]].to_numpy(),
                                 estimates, path)


def triggers(runs: dict[str, pd.DataFrame], path: Path) -> Path:
    """Fig. 6: trigger instants (top) and the intervals between them (bottom)."""
    fig = Figure(figsize=(7, 5.5))
    (top, bottom) = fig.subplots(2, 1, sharex=True)
    for row, (name, log) in enumerate(runs.items()):
        instants = log["time"][log["triggered"] == 1].to_numpy()
        top.vlines(instants, row + 0.6, row + 1.4, lw=0.5)
        if instants.size > 1:
            bottom.plot(instants[1:], np.diff(instants), ".", ms=3,
                        label=f"{name} ({instants.size})")
    top.set_yticks(range(1, len(runs) + 1), list(runs))
    top.set_title("Trigger instants")
    bottom.set(xlabel="time [s]", ylabel="interval [s]")
    bottom.legend(fontsize=8, ncol=3)
    bottom.grid(alpha=0.3)
    return _save(fig, path)


def all_figures(runs: dict[str, pd.DataFrame], out_dir: Path) -> list[Path]:
    """Write Figs. 2-6 into ``out_dir``; returns the paths."""
    out_dir = Path(out_dir)
    paths = [
        trajectory(runs, out_dir / "fig2_trajectory.png"),
        errors(runs, out_dir / "fig3_errors.png"),
        iae(runs, out_dir / "fig4_iae.png"),
        triggers(runs, out_dir / "fig6_triggers.png"),
    ]
    if any(np.any(log[["fx_hat", "fy_hat", "fw_hat"]].to_numpy() != 0) for log in runs.values()):
        paths.append(disturbance(runs, out_dir / "fig5_disturbance.png"))
    return paths
