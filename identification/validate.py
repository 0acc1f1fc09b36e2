"""Validation of an identified model on data not used to fit it (docs/design.md §6).

The model is run free (simulation, not one-step prediction) with the logged torques from
the first sample of the validation data where the Savitzky-Golay estimates are centred
(half a window in): initial body velocity from the encoder speeds, initial pose from the
smoothed measured pose. Fit per channel (wheel speeds w1..w4 from the encoders, pose x, y,
phi as measured):

    NRMSE fit = 100 (1 - ||y - yhat|| / ||y - mean(y)||)   [%]

100 % is a perfect fit, 0 % is no better than the mean; the pose, an integral of the speeds,
accumulates every error of the free run and is the stricter test.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from identification.data import IdentData
from identification.derivatives import sg, sg_window
from identification.output_error import BodySimulator, substeps
from identification.regression import PARAM_NAMES, default_values
from plant_fmu.reference import RobotParams, body_jacobian

CHANNELS = ("w1", "w2", "w3", "w4", "x", "y", "phi")
CHANNEL_UNITS = ("rad/s",) * 4 + ("m", "m", "rad")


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


def free_run(params: RobotParams, data: IdentData, start: int,
             n_sub: int | None = None, fw: np.ndarray | None = None, hold: str = "zoh"
             ) -> tuple[np.ndarray, np.ndarray]:
    """Simulate ``params`` with the torques of ``data`` from sample ``start`` on.

    The initial state comes from the SG-smoothed encoder speeds and pose at ``start``.

    Parameters
    ----------
    params : RobotParams
        The model to run.
    data : IdentData
        The validation data.
    start : int
        First sample of the free run.
    n_sub : int, optional
        RK4 substeps per log step (default: :func:`~identification.output_error.substeps`).
    fw : ndarray, shape (N,), optional
        Estimated yaw-rate disturbance at the samples of ``data``, if any (the translation
        disturbance is unknown, so a disturbed pose drifts away from the free run).
    hold : str
        How the torques act between samples (:data:`identification.data.INPUT_HOLDS`).

    Returns
    -------
    simulated, measured : ndarray, shape (N - start, 7)
        In CHANNELS order; the measured wheel speeds are the SG estimates from the encoders,
        the measured pose is the logged one.
    """
    window = sg_window(data.dt)
    w_meas = sg(data.theta, data.dt, window, 1)
    pose_s = sg(data.pose, data.dt, window, 0)
    u0 = w_meas[start] @ body_jacobian(params.r, params.a).T
    values = default_values(params)
    if n_sub is None:
        n_sub = substeps(data.dt, dict(zip(PARAM_NAMES, values, strict=True)), params)
    sim = BodySimulator(params)
    fw_steps = None
    if fw is not None:
        fw_steps = (0.5 * (fw[start:-1] + fw[start + 1:]))[:, None]
    tau_end = data.tau[start + 1:, :, None] if hold == "foh" else None
    states = sim.simulate(values[None], u0[:, None, None], data.tau[start:-1, :, None],
                          data.dt, n_sub, fw_steps, tau_end)[:, :, 0, 0]  # (N, 9)
    w_sim = states[:, 0:3] @ sim.dynamics.f0_r.T
    phi0 = pose_s[start, 2]
    c, s = np.cos(phi0), np.sin(phi0)
    x = pose_s[start, 0] + c * states[:, 6] - s * states[:, 7]
    y = pose_s[start, 1] + s * states[:, 6] + c * states[:, 7]
    phi = phi0 + states[:, 8]
    simulated = np.column_stack([w_sim, x, y, phi])
    measured = np.column_stack([w_meas[start:], data.pose[start:]])
    return simulated, measured


def validate(params: RobotParams, data: IdentData, description: str,
             fw: np.ndarray | None = None, hold: str = "zoh") -> ValidationResult:
    """Free-run fit of ``params`` on ``data`` (module docstring); fw, hold as for free_run.

    The run starts half an SG window into ``data``.

    Parameters
    ----------
    params : RobotParams
        The identified model.
    data : IdentData
        The validation data.
    description : str
        Which data it is (held-out tail or second log).
    fw : ndarray, shape (N,), optional
        As for :func:`free_run`.
    hold : str
        As for :func:`free_run`.

    Returns
    -------
    ValidationResult
        The channels and their NRMSE fit.
    """
    start = sg_window(data.dt) // 2
    simulated, measured = free_run(params, data, start, fw=fw, hold=hold)
    fits = {name: nrmse(measured[:, i], simulated[:, i]) for i, name in enumerate(CHANNELS)}
    return ValidationResult(description=description, time=data.time[start:],
                            measured=measured, simulated=simulated, nrmse=fits)
