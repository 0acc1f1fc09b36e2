"""Figures: the paper's Figs. 2-6 from run logs, disturbance estimates, identification.

Every figure function returns a :class:`matplotlib.figure.Figure` (no pyplot state, usable
in a notebook); :func:`save` writes one atomically. The run figures take ``runs``:
controller name -> log DataFrame (``log.csv`` of :mod:`mwmr.master`), so one run and a
comparison of several share the same code.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

from identification.residuals import INPUTS, ResidualAnalysis
from identification.validate import CHANNEL_UNITS, CHANNELS, ValidationResult
from plant_fmu.files import write_atomic

AXES = (("x", "m"), ("y", "m"), ("phi", "rad"))


def save(fig: Figure, path: Path, dpi: int = 110) -> Path:
    """Write ``fig`` as a PNG at ``path``, atomically; returns the path.

    Parameters
    ----------
    fig : Figure
        The figure.
    path : Path
        The PNG file.
    dpi : int
        Resolution.

    Returns
    -------
    Path
        ``path``.
    """
    write_atomic(path, lambda tmp: fig.savefig(tmp, format="png", dpi=dpi))
    return path


def trajectory(runs: dict[str, pd.DataFrame]) -> Figure:
    """Fig. 2: the path in the plane against the reference.

    Parameters
    ----------
    runs : dict of str to pandas.DataFrame
        Controller name -> log; the reference is taken from the first.

    Returns
    -------
    Figure
    """
    fig = Figure(figsize=(6.5, 4.5))
    ax = fig.subplots()
    first = next(iter(runs.values()))
    ax.plot(first["x_ref"], first["y_ref"], "k--", lw=1.5, label="reference")
    for name, log in runs.items():
        ax.plot(log["x_true"], log["y_true"], lw=1, label=name)
    ax.set(xlabel="x [m]", ylabel="y [m]", title="Trajectory tracking", aspect="equal")
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.18), ncol=4)
    fig.tight_layout()
    return fig


def errors(runs: dict[str, pd.DataFrame]) -> Figure:
    """Fig. 3: tracking errors over time, per axis.

    Parameters
    ----------
    runs : dict of str to pandas.DataFrame
        Controller name -> log.

    Returns
    -------
    Figure
        One panel per axis x, y, phi.
    """
    fig = Figure(figsize=(7, 6.5))
    axes = fig.subplots(3, 1, sharex=True)
    for ax, (axis, unit) in zip(axes, AXES, strict=True):
        for name, log in runs.items():
            ax.plot(log["time"], log[f"{axis}_true"] - log[f"{axis}_ref"], lw=0.9, label=name)
        ax.set_ylabel(f"e_{axis} [{unit}]")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, ncol=3)
    axes[-1].set_xlabel("time [s]")
    return fig


def iae(runs: dict[str, pd.DataFrame]) -> Figure:
    """Fig. 4: integral of the absolute tracking error over time, per axis.

    Parameters
    ----------
    runs : dict of str to pandas.DataFrame
        Controller name -> log.

    Returns
    -------
    Figure
        One panel per axis x, y, phi.
    """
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
    return fig


def disturbance_estimates(times: np.ndarray, truth: np.ndarray,
                          estimates: dict[str, np.ndarray], title: str = "") -> Figure:
    """Disturbance estimates (name -> (N, 3) array of fx, fy, fw) against the truth (N, 3).

    Parameters
    ----------
    times : ndarray, shape (N,)
        Sample instants [s].
    truth : ndarray, shape (N, 3)
        True ``fx, fy, fw`` [m/s, m/s, rad/s].
    estimates : dict of str to ndarray
        Name -> (N, 3) estimates.
    title : str
        Title of the top panel (none if empty).

    Returns
    -------
    Figure
        One panel per component.
    """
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
    return fig


def disturbance(runs: dict[str, pd.DataFrame]) -> Figure:
    """Fig. 5: the estimates of the runs that have an observer against the true disturbance.

    Parameters
    ----------
    runs : dict of str to pandas.DataFrame
        Controller name -> log; the truth is taken from the first.

    Returns
    -------
    Figure
        As :func:`disturbance_estimates`.
    """
    first = next(iter(runs.values()))
    hats = ["fx_hat", "fy_hat", "fw_hat"]
    estimates = {name: log[hats].to_numpy() for name, log in runs.items()
                 if np.any(log[hats].to_numpy() != 0)}
    return disturbance_estimates(first["time"].to_numpy(), first[["fx", "fy", "fw"]].to_numpy(),
                                 estimates)


def triggers(runs: dict[str, pd.DataFrame]) -> Figure:
    """Fig. 6: trigger instants (top) and the intervals between them (bottom).

    Parameters
    ----------
    runs : dict of str to pandas.DataFrame
        Controller name -> log.

    Returns
    -------
    Figure
    """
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
    return fig


RUN_FIGURES = {"fig2_trajectory.png": trajectory, "fig3_errors.png": errors,
               "fig4_iae.png": iae, "fig6_triggers.png": triggers,
               "fig5_disturbance.png": disturbance}
"""The figures of a run (Fig. 5 only with an observer), by file name."""


def has_estimates(runs: dict[str, pd.DataFrame]) -> bool:
    """Whether any run has a disturbance estimate (an observer), i.e. a Fig. 5.

    Parameters
    ----------
    runs : dict of str to pandas.DataFrame
        Controller name -> log.

    Returns
    -------
    bool
        True if some ``fx_hat``, ``fy_hat`` or ``fw_hat`` is non-zero.
    """
    return any(np.any(log[["fx_hat", "fy_hat", "fw_hat"]].to_numpy() != 0)
               for log in runs.values())


def all_figures(runs: dict[str, pd.DataFrame], out_dir: Path) -> list[Path]:
    """Write Figs. 2-6 into ``out_dir`` (Fig. 5 only with an observer); returns the paths.

    Parameters
    ----------
    runs : dict of str to pandas.DataFrame
        Controller name -> log.
    out_dir : Path
        Where the PNG files go.

    Returns
    -------
    list of Path
        The files written.
    """
    out_dir = Path(out_dir)
    figures = {name: make for name, make in RUN_FIGURES.items()
               if make is not disturbance or has_estimates(runs)}
    return [save(make(runs), out_dir / name) for name, make in figures.items()]


def montecarlo(rows: pd.DataFrame, names: list[str]) -> Figure:
    """Fig. 7: IAE and ISE per axis across the trials, one box per controller.

    Parameters
    ----------
    rows : pandas.DataFrame
        Successful trial rows with ``controller`` and ``iae_*``, ``ise_*`` per axis.
    names : list of str
        The controllers, in order; one without rows (every trial failed) gets an empty
        place labelled "failed".

    Returns
    -------
    Figure
    """
    fig = Figure(figsize=(11, 6))
    axes = fig.subplots(2, 3)
    counts = rows["controller"].value_counts()
    labels = [n if counts.get(n, 0) else f"{n}\n(failed)" for n in names]
    for col, axis in enumerate(("x", "y", "phi")):
        for row_i, kind in enumerate(("iae", "ise")):
            ax = axes[row_i, col]
            data = [rows.loc[rows.controller == n, f"{kind}_{axis}"].to_numpy(dtype=float)
                    for n in names]
            ax.boxplot(data, tick_labels=labels)
            ax.set_title(f"{kind.upper()} {axis}")
            ax.tick_params(axis="x", rotation=45, labelsize=7)
            ax.grid(alpha=0.3)
    fig.tight_layout()
    return fig


def pareto(rows: pd.DataFrame, fronts: dict[str, pd.DataFrame]) -> Figure:
    """Triggers against ``iae_x + iae_y`` of every run (dots) and each controller's front.

    Parameters
    ----------
    rows : pandas.DataFrame
        The successful runs of ``mwmr pareto`` (``controller``, ``triggers``, ``iae_x``,
        ``iae_y``).
    fronts : dict of str to pandas.DataFrame
        Controller -> its non-dominated rows (with an ``iae`` column), sorted by triggers.
        ``NAME+...`` variants share ``NAME``'s colour, dashed.

    Returns
    -------
    matplotlib.figure.Figure
    """
    fig = Figure(figsize=(8, 5.5))
    ax = fig.subplots()
    bases = list(dict.fromkeys(label.split("+")[0] for label in fronts))
    for label, f in fronts.items():
        # one colour per controller; its "+..." variant (past the horizon) dashed, squares
        base, variant = label.split("+")[0], "+" in label
        color = f"C{bases.index(base) % 10}"
        mine = rows[rows["controller"] == label]
        ax.plot(mine["triggers"], mine["iae_x"] + mine["iae_y"], "s" if variant else ".",
                color=color, alpha=0.25, ms=3)
        ax.plot(f["triggers"], f["iae"], "--s" if variant else "-o", color=color, ms=4,
                lw=1.2, label=f"{label} ({len(f)})")
    ax.set(xscale="log", yscale="log", xlabel="MPC solves (triggers)",
           ylabel="IAE x + IAE y [m s]", title="Solves against tracking: fronts per controller")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    return fig


def validation(result: ValidationResult) -> Figure:
    """Identification: measured against simulated channels of a free run, one panel each.

    Parameters
    ----------
    result : ValidationResult
        The validation of :func:`identification.validate.validate`.

    Returns
    -------
    Figure
    """
    fig = Figure(figsize=(9, 12))
    axes = fig.subplots(len(CHANNELS), 1, sharex=True)
    for i, (ax, name) in enumerate(zip(axes, CHANNELS, strict=True)):
        ax.plot(result.time, result.measured[:, i], "k-", lw=1.0, label="measured")
        ax.plot(result.time, result.simulated[:, i], "r--", lw=1.0, label="simulated")
        ax.set_ylabel(f"{name} [{CHANNEL_UNITS[i]}]")
        ax.set_title(f"{name}: NRMSE fit {result.nrmse[name]:.1f} %", fontsize=9, loc="right")
        ax.grid(True, alpha=0.3)
    axes[0].legend(loc="upper left", fontsize=8)
    axes[-1].set_xlabel("time [s]")
    fig.suptitle(f"Validation (free run): {result.description}", fontsize=10)
    fig.tight_layout()
    return fig


def residuals(diag: ResidualAnalysis) -> Figure:
    """Identification: residual analysis, one row per output (MATLAB ``resid`` style).

    Left: autocorrelation of the output-error residual at lags 0..25; right: its
    cross-correlation with tau1..tau4 at lags -25..25 (positive: the input leads). Grey:
    the 99 % band of white residuals; dashed red: the limit of the verdict (docs/design.md
    §6.8).

    Parameters
    ----------
    diag : ResidualAnalysis
        The analysis of :func:`identification.residuals.analyse`.

    Returns
    -------
    Figure
    """
    names = list(diag.whiteness_p)
    fig = Figure(figsize=(11, 2.0 * len(names)))
    axes = fig.subplots(len(names), 2, sharex="col")
    lags = diag.lags
    auto_lags = lags[lags >= 0]
    for c, name in enumerate(names):
        left, right = axes[c]
        left.axhspan(-diag.band, diag.band, color="0.85")
        left.vlines(auto_lags, 0.0, diag.autocorrelation[c], color="k", lw=1.2)
        left.axhline(0.0, color="k", lw=0.5)
        verdict = "" if diag.judged[name] else " (below resolution, not judged)"
        left.set_title(f"{name}: whiteness p = {diag.whiteness_p[name]:.2g}, fit "
                       f"{diag.fit_percent[name]:.3f} %{verdict}", fontsize=8, loc="left")
        left.set_ylabel(f"{name}\nautocorr.", fontsize=8)
        right.axhspan(-diag.band, diag.band, color="0.85")
        for i, inp in enumerate(INPUTS):
            right.plot(lags, diag.cross_correlation[c, i], lw=1.0, label=inp)
        for sign in (-1.0, 1.0):
            right.axhline(sign * diag.cross_limit[name], color="r", ls="--", lw=0.8)
        right.set_title(f"max |r| = {diag.cross_correlation_max[name]:.3f} (limit "
                        f"{diag.cross_limit[name]:.3f})", fontsize=8, loc="left")
        for ax in (left, right):
            ax.grid(True, alpha=0.3)
            ax.tick_params(labelsize=7)
    axes[0, 1].legend(loc="upper right", fontsize=7, ncol=4)
    axes[-1, 0].set_xlabel("lag [samples]")
    axes[-1, 1].set_xlabel("lag [samples] (input leads for > 0)")
    verdict = "model adequate" if diag.adequate else "model NOT adequate"
    fig.suptitle(f"Residual analysis of the output-error fit ({diag.samples} samples): "
                 f"{verdict}", fontsize=10)
    fig.tight_layout()
    return fig
