"""Reading and checking an identification log (docs/design.md §6).

The input is a CSV with at least ``time tau1..tau4 theta1..theta4 x y phi``; the
co-simulation master's ``log.csv`` is one (its other columns are ignored). Row k holds the
outputs measured at ``t_k`` and the torques at ``t_k``: applied on ``[t_k, t_k+1)``
(zero-order hold, the default) or samples of a continuous torque (first-order hold or
cubic, :data:`INPUT_HOLDS`).
Logs written elsewhere can be used through a column mapping ``{their name: our name}``.

Every problem is an :class:`IdentificationError` whose message names the file and what is
wrong, so the command line can print it on one line and exit with status 2 (docs/design.md §5a).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from identification.holds import HOLD_TERMS

TORQUE_COLUMNS = ("tau1", "tau2", "tau3", "tau4")
ANGLE_COLUMNS = ("theta1", "theta2", "theta3", "theta4")
POSE_COLUMNS = ("x", "y", "phi")
REQUIRED_COLUMNS = ("time", *TORQUE_COLUMNS, *ANGLE_COLUMNS, *POSE_COLUMNS)

MIN_SAMPLES = 200
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6}
"""``--time-unit``: seconds per unit of the log's time column."""
ANGLE_UNITS = {"rad": 1.0, "deg": np.pi / 180.0}
"""``--angle-unit``: radians per unit of the log's angle columns (theta1..4, phi)."""
DT_RANGE = (1e-4, 1.0)
"""Sample times [s] a robot log can have; outside, the time column is in another unit."""
MAX_WHEEL_SPEED = 300.0
"""Fastest plausible wheel speed [rad/s] (about 2900 rpm): faster angles are not radians."""
MAX_YAW_RATE = 20.0
"""Fastest plausible turn of a mobile robot [rad/s]."""
"""Fewest rows accepted: the derivative windows (~0.15 s), the 8 parameters and a held-out
validation part all need data; 200 rows are 2 s at 100 Hz."""

TIME_JITTER = 1e-3
"""Largest accepted deviation of a time step from the median step, relative to it."""

INPUT_HOLDS = tuple(HOLD_TERMS)
"""``--input-hold``: how the logged torques act between samples (docs/design.md §6.1,
:mod:`identification.holds`). ``zoh``: held on ``[t_k, t_k+1)`` (what the co-simulation
master and most motor drivers apply); ``foh``: samples of a continuous signal, linear
between them; ``cubic``: samples of a smooth signal, the cubic through the four nearest."""



class IdentificationError(ValueError):
    """A log that cannot be used for identification; the message says which file and why."""


def check_hold(hold: str, source: str) -> str:
    """``hold`` if it is one of :data:`INPUT_HOLDS`, else an IdentificationError.

    Parameters
    ----------
    hold : str
        The input hold asked for.
    source : str
        Where it was asked for (for the message).

    Returns
    -------
    str
        ``hold``.
    """
    if hold not in INPUT_HOLDS:
        raise IdentificationError(f"{source}: --input-hold {hold!r}: expected one of "
                                  f"{', '.join(INPUT_HOLDS)}")
    return hold


@dataclass(frozen=True)
class IdentData:
    """A checked identification log on a uniform time grid.

    Attributes
    ----------
    time : ndarray, shape (N,)
        Sample instants [s].
    tau : ndarray, shape (N, 4)
        Torques [N m] at the samples (how they act between samples is the input hold of
        :data:`INPUT_HOLDS`, chosen by the caller).
    theta : ndarray, shape (N, 4)
        Cumulative encoder angles [rad].
    pose : ndarray, shape (N, 3)
        Measured ``x, y`` [m] and ``phi`` [rad] (unwrapped).
    dt : float
        The sampling step [s].
    source : str
        Where the data came from (for messages).
    """

    time: np.ndarray
    tau: np.ndarray
    theta: np.ndarray
    pose: np.ndarray
    dt: float
    source: str

    @property
    def n(self) -> int:
        """Number of samples."""
        return len(self.time)

    def slice(self, start: int, stop: int | None = None, label: str | None = None) -> IdentData:
        """The samples ``start:stop`` as a new IdentData (e.g. the fit part or a held-out tail).

        Parameters
        ----------
        start : int
            First sample.
        stop : int, optional
            One past the last sample (default: to the end).
        label : str, optional
            The new ``source`` (default: this log's).

        Returns
        -------
        IdentData
            The slice, with the same ``dt``.
        """
        sl = slice(start, stop)
        return IdentData(self.time[sl], self.tau[sl], self.theta[sl], self.pose[sl], self.dt,
                         label or self.source)

    def error(self, message: str) -> IdentificationError:
        """An IdentificationError prefixed with this log's source.

        Parameters
        ----------
        message : str
            What is wrong.

        Returns
        -------
        IdentificationError
            The error (returned, not raised), its message ``"<source>: <message>"``.
        """
        return IdentificationError(f"{self.source}: {message}")


def load_log(path: str | Path, columns: Mapping[str, str] | None = None, *,
             min_samples: int = MIN_SAMPLES, time_unit: str = "s",
             angle_unit: str = "rad") -> IdentData:
    """Read and check the CSV log at ``path``.

    Parameters
    ----------
    path : str or Path
        The CSV file.
    columns : mapping of str to str, optional
        Mapping ``{name in the file: our name}`` (our names: REQUIRED_COLUMNS).
    min_samples : int
        Fewest rows accepted.
    time_unit, angle_unit : str
        What the log's time and angle columns use (keys of :data:`TIME_UNITS`,
        :data:`ANGLE_UNITS`); converted to seconds and radians.

    Returns
    -------
    IdentData
        The checked log (heading unwrapped).

    Raises
    ------
    IdentificationError
        Naming the file, when the file cannot be read, columns are missing, a value is
        NaN/inf or not a number, there are fewer than ``min_samples`` rows, or the time is
        not strictly increasing on a uniform grid (the checks of :func:`from_frame`).
    """
    path = Path(path)
    try:
        # only the columns used: a 1e6-row log.csv has some 35 (docs/design.md §6.10)
        wanted = {*REQUIRED_COLUMNS, *(columns or {})}
        frame = pd.read_csv(path, usecols=lambda name: name in wanted)
    except FileNotFoundError:
        raise IdentificationError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError, pd.errors.ParserError,
            pd.errors.EmptyDataError) as exc:
        raise IdentificationError(f"{path}: cannot read as CSV: {exc}") from None
    return from_frame(frame, source=str(path), columns=columns, min_samples=min_samples,
                      time_unit=time_unit, angle_unit=angle_unit)


def from_frame(frame: pd.DataFrame, source: str = "<DataFrame>",
               columns: Mapping[str, str] | None = None, *,
               min_samples: int = MIN_SAMPLES, time_unit: str = "s",
               angle_unit: str = "rad") -> IdentData:
    """Check a log already in a DataFrame (same rules as :func:`load_log`).

    Parameters
    ----------
    frame : pandas.DataFrame
        The log; columns other than REQUIRED_COLUMNS are ignored.
    source : str
        Where the data came from, for the messages.
    columns : mapping of str to str, optional
        Mapping ``{name in the frame: our name}`` (our names: REQUIRED_COLUMNS).
    min_samples : int
        Fewest rows accepted.
    time_unit, angle_unit : str
        Units of the time and angle columns (see :func:`load_log`).

    Returns
    -------
    IdentData
        The checked log, the heading ``phi`` unwrapped; ``dt`` is the median time step.

    Raises
    ------
    IdentificationError
        When the mapping targets an unknown name, a column is missing or appears more than
        once, a value is NaN/inf or not a number, there are fewer than ``min_samples`` rows,
        the time is not strictly increasing, or a step deviates from the median step by
        more than ``TIME_JITTER`` of it, or the units look wrong: a sample time outside
        :data:`DT_RANGE`, wheels faster than :data:`MAX_WHEEL_SPEED` or a turn faster than
        :data:`MAX_YAW_RATE` (then the message names ``--time-unit`` / ``--angle-unit``).
    """
    for unit, known, option in ((time_unit, TIME_UNITS, "--time-unit"),
                                (angle_unit, ANGLE_UNITS, "--angle-unit")):
        if unit not in known:
            raise IdentificationError(f"{source}: {option} {unit!r}: expected one of "
                                      f"{', '.join(known)}")
    if columns:
        unknown = sorted(set(columns.values()) - set(REQUIRED_COLUMNS))
        if unknown:
            raise IdentificationError(
                f"{source}: column mapping targets unknown name(s) {', '.join(unknown)}; "
                f"allowed: {' '.join(REQUIRED_COLUMNS)}")
        frame = frame.rename(columns=dict(columns))
    missing = [c for c in REQUIRED_COLUMNS if c not in frame.columns]
    if missing:
        hint = " (after the column mapping)" if columns else ""
        raise IdentificationError(
            f"{source}: missing column(s){hint}: {', '.join(missing)}; the log needs "
            f"{' '.join(REQUIRED_COLUMNS)}")
    values = {}
    for name in REQUIRED_COLUMNS:
        col = frame[name]
        if isinstance(col, pd.DataFrame):
            raise IdentificationError(f"{source}: column {name!r} appears more than once")
        numeric = pd.to_numeric(col, errors="coerce").to_numpy(dtype=float)
        bad = ~np.isfinite(numeric)
        if bad.any():
            rows = np.flatnonzero(bad)
            raw = col.iloc[rows[0]]
            what = "not a number" if isinstance(raw, str) else f"{raw!r}"
            more = f" (and {len(rows) - 1} more row(s))" if len(rows) > 1 else ""
            raise IdentificationError(
                f"{source}: column {name!r} has a non-finite value ({what}) at data row "
                f"{rows[0]}{more}")
        values[name] = numeric
    n = len(values["time"])
    if n < min_samples:
        raise IdentificationError(
            f"{source}: too few samples: {n} row(s), identification needs at least "
            f"{min_samples}")
    values["time"] = values["time"] * TIME_UNITS[time_unit]
    for name in (*ANGLE_COLUMNS, "phi"):
        values[name] = values[name] * ANGLE_UNITS[angle_unit]
    time = values["time"]
    step = np.diff(time)
    if np.any(step <= 0.0):
        k = int(np.flatnonzero(step <= 0.0)[0])
        raise IdentificationError(
            f"{source}: time is not strictly increasing: row {k + 1} has t = {time[k + 1]:.9g}"
            f" after t = {time[k]:.9g} at row {k}")
    dt = float(np.median(step))
    dev = np.abs(step - dt)
    if dev.max() > TIME_JITTER * dt:
        k = int(np.argmax(dev))
        raise IdentificationError(
            f"{source}: non-uniform time step: median {dt:.6g} s but {step[k]:.6g} s between "
            f"rows {k} and {k + 1}; resample the log to a fixed step")
    if not DT_RANGE[0] <= dt <= DT_RANGE[1]:
        raise IdentificationError(
            f"{source}: the sample time is {dt:.6g} s, outside the {DT_RANGE[0]:g}..."
            f"{DT_RANGE[1]:g} s of a robot log: is the time column in another unit? "
            f"(--time-unit {' | '.join(TIME_UNITS)}; now {time_unit})")
    tau = np.column_stack([values[c] for c in TORQUE_COLUMNS])
    theta = np.column_stack([values[c] for c in ANGLE_COLUMNS])
    pose = np.column_stack([values[c] for c in POSE_COLUMNS])
    pose[:, 2] = np.unwrap(pose[:, 2])  # a heading wrapped to (-pi, pi] made continuous
    wheel = float(np.max(np.abs(np.diff(theta, axis=0)))) / dt
    yaw = float(np.max(np.abs(np.diff(pose[:, 2])))) / dt
    if wheel > MAX_WHEEL_SPEED or yaw > MAX_YAW_RATE:
        what = (f"wheel angles change by up to {wheel * dt:.4g} per sample ({wheel:.4g} "
                f"rad/s, more than {MAX_WHEEL_SPEED:g})" if wheel > MAX_WHEEL_SPEED else
                f"the heading changes by up to {yaw * dt:.4g} per sample ({yaw:.4g} rad/s, "
                f"more than {MAX_YAW_RATE:g})")
        raise IdentificationError(
            f"{source}: {what}: are the angles in another unit? (--angle-unit "
            f"{' | '.join(ANGLE_UNITS)}; now {angle_unit})")
    return IdentData(time=time, tau=tau, theta=theta, pose=pose, dt=dt, source=source)
