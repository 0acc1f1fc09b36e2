"""Validation of an identified model on data not used to fit it (docs/design.md §6).

The model is run free (simulation, not one-step prediction) with the logged torques from
the first sample of the validation data where the Savitzky-Golay estimates are centred
(half a window in): initial body velocity from the encoder speeds, initial pose from the
smoothed measured pose. Fit per channel (wheel speeds w1..w4 from the encoders, pose x, y,
phi as measured):

    NRMSE fit = 100 (1 - ||y - yhat|| / ||y - mean(y)||)   [%]

100 % is a perfect fit, 0 % is no better than the mean; the pose, an integral of the speeds,
accumulates every error of the free run and is the stricter test.

Bounded cost. The free run is a loop over the log steps, so validation data longer than
MAX_FREE_RUN_S is validated on MAX_WINDOWS free runs of WINDOW_S each, spread evenly over
it and simulated in one batch (each started like the single run); the fit is over the
windows one after the other (docs/design.md §6.10).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from identification.data import IdentData
from identification.derivatives import sg, sg_window
from identification.holds import step_polynomials
from identification.output_error import BodySimulator, substeps
from identification.regression import PARAM_NAMES, default_values
from plant_fmu.reference import RobotParams, body_jacobian

CHANNELS = ("w1", "w2", "w3", "w4", "x", "y", "phi")
CHANNEL_UNITS = ("rad/s",) * 4 + ("m", "m", "rad")
MAX_FREE_RUN_S = 120.0
"""Longest validation data [s] run free in one piece."""
WINDOW_S = 30.0
"""Length [s] of each free run on longer validation data."""
MAX_WINDOWS = 4
"""Free runs on longer validation data."""


def nrmse(y: np.ndarray, yhat: np.ndarray) -> float:
    """NRMSE fit [%] of ``yhat`` to ``y`` (1-D).

    Parameters
    ----------
    y : ndarray, shape (N,)
        Measured channel.
    yhat : ndarray, shape (N,)
        Simulated channel.

    Returns
    -------
    float
        ``100 (1 - ||y - yhat|| / ||y - mean(y)||)`` [%]; nan when ``y`` is constant.
    """
    spread = float(np.linalg.norm(y - np.mean(y)))
    if spread == 0.0:
        return float("nan")
    return 100.0 * (1.0 - float(np.linalg.norm(y - yhat)) / spread)


@dataclass
class ValidationResult:
    """Measured and simulated channels (CHANNELS order) on the validation data.

    Attributes
    ----------
    description : str
        Which data (held-out tail or second log).
    time : ndarray, shape (N,)
        Sample instants [s].
    measured, simulated : ndarray, shape (N, 7)
        The channels (units CHANNEL_UNITS).
    nrmse : dict of str to float
        Fit per channel [%].
    """

    description: str
    time: np.ndarray
    measured: np.ndarray
    simulated: np.ndarray
    nrmse: dict[str, float]

    @property
    def samples(self) -> int:
        """Number of compared samples."""
        return len(self.time)


def free_run(params: RobotParams, data: IdentData, starts: np.ndarray | int,
             length: int | None = None, n_sub: int | None = None,
             fw: np.ndarray | None = None, hold: str = "zoh"
             ) -> tuple[np.ndarray, np.ndarray]:
    """Simulate ``params`` with the torques of ``data`` from each sample of ``starts`` on.

    The initial state of each run comes from the SG-smoothed encoder speeds and pose at its
    start; the runs are simulated in one batch.

    Parameters
    ----------
    params : RobotParams
        The model to run.
    data : IdentData
        The validation data.
    starts : int or ndarray of int, shape (S,)
        First sample of each free run.
    length : int, optional
        Samples per run (default: from the single start to the end of ``data``).
    n_sub : int, optional
        RK4 substeps per log step (default: :func:`~identification.output_error.substeps`).
    fw : ndarray, shape (N,), optional
        Estimated yaw-rate disturbance at the samples of ``data``, if any (the translation
        disturbance is unknown, so a disturbed pose drifts away from the free run).
    hold : str
        How the torques act between samples (:data:`identification.data.INPUT_HOLDS`).

    Returns
    -------
    simulated, measured : ndarray, shape (S * length, 7)
        In CHANNELS order, the runs one after the other; the measured wheel speeds are the
        SG estimates from the encoders, the measured pose is the logged one.
    """
    starts = np.atleast_1d(np.asarray(starts, dtype=int))
    length = length or data.n - int(starts[0])
    idx = starts[:, None] + np.arange(length)[None, :]                       # (S, L)
    window = sg_window(data.dt)
    w_meas = sg(data.theta, data.dt, window, 1)
    pose_s = sg(data.pose, data.dt, window, 0)
    u0 = w_meas[starts] @ body_jacobian(params.r, params.a).T                # (S, 3)
    values = default_values(params)
    if n_sub is None:
        n_sub = substeps(data.dt, dict(zip(PARAM_NAMES, values, strict=True)), params)
    sim = BodySimulator(params)
    fw_steps = None
    if fw is not None:
        fw_steps = (0.5 * (fw[idx[:, :-1]] + fw[idx[:, 1:]])).T                # (L-1, S)
    tau = np.transpose(step_polynomials(data.tau, hold, idx[:, :-1]), (1, 2, 3, 0))
    states = sim.simulate(values[None], u0.T[:, None, :], tau, data.dt, n_sub,
                          fw_steps)[:, :, 0, :]                               # (L, 9, S)
    states = np.transpose(states, (2, 0, 1)).reshape(-1, 9)                   # (S L, 9)
    first = np.repeat(starts, length)
    w_sim = states[:, 0:3] @ sim.dynamics.f0_r.T
    phi0 = pose_s[first, 2]
    c, s = np.cos(phi0), np.sin(phi0)
    x = pose_s[first, 0] + c * states[:, 6] - s * states[:, 7]
    y = pose_s[first, 1] + s * states[:, 6] + c * states[:, 7]
    phi = phi0 + states[:, 8]
    simulated = np.column_stack([w_sim, x, y, phi])
    measured = np.column_stack([w_meas[idx.ravel()], data.pose[idx.ravel()]])
    return simulated, measured


def windows(data: IdentData) -> tuple[np.ndarray, int]:
    """Starts and length of the free runs on ``data`` (module docstring).

    Parameters
    ----------
    data : IdentData
        The validation data.

    Returns
    -------
    starts : ndarray of int, shape (S,)
        First sample of each run: half an SG window in for one run over all of ``data``,
        else MAX_WINDOWS spread evenly.
    length : int
        Samples per run.
    """
    start = sg_window(data.dt) // 2
    if (data.n - start) * data.dt <= MAX_FREE_RUN_S:
        return np.array([start]), data.n - start
    length = int(round(WINDOW_S / data.dt))
    return np.linspace(start, data.n - length, MAX_WINDOWS).round().astype(int), length


def validate(params: RobotParams, data: IdentData, description: str,
             fw: np.ndarray | None = None, hold: str = "zoh") -> ValidationResult:
    """Free-run fit of ``params`` on ``data`` (module docstring); fw, hold as for free_run.

    Parameters
    ----------
    params : RobotParams
        The identified model.
    data : IdentData
        The validation data.
    description : str
        Which data it is (held-out tail or second log); the windows are added for longer
        data.
    fw : ndarray, shape (N,), optional
        As for :func:`free_run`.
    hold : str
        As for :func:`free_run`.

    Returns
    -------
    ValidationResult
        The channels and their NRMSE fit.
    """
    starts, length = windows(data)
    simulated, measured = free_run(params, data, starts, length, fw=fw, hold=hold)
    fits = {name: nrmse(measured[:, i], simulated[:, i]) for i, name in enumerate(CHANNELS)}
    if len(starts) > 1:
        description += (f"; {len(starts)} free runs of {length * data.dt:g} s spread over "
                        "it")
    time = data.time[(starts[:, None] + np.arange(length)[None, :]).ravel()]
    return ValidationResult(description=description, time=time, measured=measured,
                            simulated=simulated, nrmse=fits)
