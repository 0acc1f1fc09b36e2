"""Residual analysis of the output-error fit, as system identification tools do it
(MATLAB's ``resid``; docs/design.md §6.8).

A model that explains the data leaves residuals that are white (nothing predictable is
left in them) and uncorrelated with the inputs (nothing in the torques is left
unexplained). Per output channel (theta1..4, x, y, phi) of the output-error fit:

* the autocorrelation of the residuals at lags 0..MAX_LAG and the Ljung-Box test of
  whiteness over lags 1..MAX_LAG (``statsmodels``): ``whiteness_p`` is its p-value;
* the cross-correlation with each input (tau1..tau4) at lags -MAX_LAG..MAX_LAG,
  ``r(k) = sum_t e(t) u(t - k) / (N sd_e sd_u)`` (positive k: the input leads);
  ``cross_correlation_max`` is the largest ``|r(k)|`` over inputs and lags;
* the fit ``100 (1 - ||e|| / ||y - mean y||)`` [%] of the simulated channel (means per
  segment, as the fit eliminates them).

Both correlations have, for white residuals independent of the inputs, a standard
deviation of ``1 / sqrt(N)``: the plotted 99 % band is ``+-2.576 / sqrt(N)``, and the
Ljung-Box statistic ``Q`` is chi-squared with MAX_LAG degrees of freedom. Quantized
encoders (step detected by the fit) leave an error that is not white where a wheel creeps
(it stays put for several samples), so a correct model would fail the plain test on many
logs; their channels are calibrated instead on simulated quantization errors of the fitted
angles (:func:`identification.output_error.quantization_errors`, NULL_DRAWS draws): ``Q``
against the scaled chi-squared with the draws' mean and variance, the cross-correlations
against the draws' standard deviation. The series of a
channel is its segments one after the other (a few lag products straddle a join; the
segments are re-initialized, so the residuals there are as independent as elsewhere).

Verdict ``model_adequate``: no channel fails either test at the family-wise level ALPHA,
split evenly (Bonferroni) over the channels, the two tests and, for the cross-correlation,
the inputs and lags; so a correct model is flagged in about ALPHA of the logs. A channel
whose residual RMS is below RESOLUTION (the integration accuracy of the fit's simulation,
e.g. every channel of a noise-free log of the FMU) is not judged: there is nothing left
to explain at that level.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.stats import chi2, norm
from statsmodels.stats.diagnostic import acorr_ljungbox
from statsmodels.tsa.stattools import acf

from identification.output_error import CHANNELS, SIGMA_FLOOR, quantization_errors

INPUTS = ("tau1", "tau2", "tau3", "tau4")
MAX_LAG = 25
"""Largest lag [samples] of the correlations and of the Ljung-Box test."""
Z99 = float(norm.isf(0.005))
"""Half-width of the 99 % band of one correlation, times sqrt(N)."""
ALPHA = 0.01
"""Family-wise false-alarm rate of the verdict for a correct model."""
RESOLUTION = SIGMA_FLOOR
"""Residual RMS [rad or m] below which a channel is not judged (module docstring)."""
NULL_DRAWS = 100
"""Simulated quantization errors that calibrate the tests of quantized encoder channels."""


@dataclass
class ResidualAnalysis:
    """Correlations, tests and verdict of the residuals (module docstring).

    Attributes
    ----------
    samples : int
        Residual samples N per channel.
    lags : ndarray of int, shape (2 MAX_LAG + 1,)
        ``-MAX_LAG..MAX_LAG`` (the autocorrelation uses the non-negative half).
    autocorrelation : ndarray, shape (7, MAX_LAG + 1)
        Per channel (CHANNELS order), lags 0..MAX_LAG.
    cross_correlation : ndarray, shape (7, 4, 2 MAX_LAG + 1)
        Channel, input (INPUTS order), lag.
    band : float
        The 99 % band ``Z99 / sqrt(N)`` of one correlation.
    whiteness_p, cross_correlation_max, fit_percent, rms : dict of str to float
        Per channel: Ljung-Box p-value, largest ``|r|`` with the inputs, fit [%] and
        residual RMS [rad or m].
    judged : dict of str to bool
        Whether the channel's residual is above RESOLUTION.
    p_limit : float
        The per-test threshold on ``whiteness_p`` (Bonferroni, module docstring).
    cross_limit : dict of str to float
        Per channel, the threshold on ``cross_correlation_max``.
    calibrated : bool
        Whether the encoder channels were calibrated on simulated quantization errors.
    adequate : bool
        The verdict.
    findings : list of str
        One line per failed test (empty when adequate).
    """

    samples: int
    lags: np.ndarray
    autocorrelation: np.ndarray
    cross_correlation: np.ndarray
    band: float
    whiteness_p: dict[str, float]
    cross_correlation_max: dict[str, float]
    fit_percent: dict[str, float]
    rms: dict[str, float]
    judged: dict[str, bool]
    p_limit: float
    cross_limit: dict[str, float]
    calibrated: bool
    adequate: bool
    findings: list[str] = field(default_factory=list)


def cross_correlation(e: np.ndarray, u: np.ndarray, max_lag: int = MAX_LAG) -> np.ndarray:
    """Normalized cross-correlations ``r(k) = sum_t e(t) u(t - k) / (N sd_e sd_u)``.

    Parameters
    ----------
    e : ndarray, shape (N, c)
        Residuals, one channel per column.
    u : ndarray, shape (N, i)
        Inputs, one per column.
    max_lag : int
        Lags ``-max_lag..max_lag``.

    Returns
    -------
    ndarray, shape (c, i, 2 max_lag + 1)
        The correlations (0 for a constant series).
    """
    n = len(e)
    e = e - e.mean(axis=0)
    u = u - u.mean(axis=0)
    out = np.empty((e.shape[1], u.shape[1], 2 * max_lag + 1))
    for j, k in enumerate(range(-max_lag, max_lag + 1)):
        if k >= 0:
            out[:, :, j] = e[k:].T @ u[: n - k]
        else:
            out[:, :, j] = e[: n + k].T @ u[-k:]
    scale = n * np.outer(e.std(axis=0), u.std(axis=0))
    return np.divide(out, scale[:, :, None], out=np.zeros_like(out),
                     where=scale[:, :, None] > 0)


def _ljung_box(x: np.ndarray) -> float:
    """Ljung-Box statistic of ``x`` over lags 1..MAX_LAG (statsmodels)."""
    return float(acorr_ljungbox(x, lags=[MAX_LAG])["lb_stat"].iloc[0])


def analyse(residuals: np.ndarray, inputs: np.ndarray, measured: np.ndarray,
            encoder_step: float | None = None, seed: int = 0) -> ResidualAnalysis:
    """Residual analysis of an output-error fit (module docstring).

    Parameters
    ----------
    residuals : ndarray, shape (S, L, 7)
        Measured minus simulated channels per segment (CHANNELS order).
    inputs : ndarray, shape (S, L, 4)
        The torques at the same samples [N m].
    measured : ndarray, shape (S, L, 7)
        The measured channels at the same samples.
    encoder_step : float, optional
        Step [rad] of quantized encoders (their channels are then calibrated on simulated
        quantization errors).
    seed : int
        Seed of those simulations.

    Returns
    -------
    ResidualAnalysis
        Correlations, tests and the verdict.
    """
    n_seg, seg_len, n_ch = residuals.shape
    e = residuals.reshape(-1, n_ch)
    u = inputs.reshape(-1, inputs.shape[-1])
    n = len(e)
    centred = measured - measured.mean(axis=1, keepdims=True)
    rms = np.sqrt(np.mean(e**2, axis=0))
    spread = np.linalg.norm(centred.reshape(-1, n_ch), axis=0)
    fit = 100.0 * (1.0 - np.linalg.norm(e, axis=0) / np.where(spread > 0, spread, np.nan))
    judged = rms > RESOLUTION
    auto = np.zeros((n_ch, MAX_LAG + 1))
    q_stat = np.zeros(n_ch)
    for c in range(n_ch):
        if np.ptp(e[:, c]) > 0:
            auto[c] = acf(e[:, c], nlags=MAX_LAG, fft=True)
            q_stat[c] = _ljung_box(e[:, c])
    p = chi2.sf(q_stat, MAX_LAG)
    cross = cross_correlation(e, u)
    cross_max = np.abs(cross).max(axis=(1, 2))
    cross_sd = np.full(n_ch, 1.0 / np.sqrt(n))
    calibrated = encoder_step is not None
    if calibrated:
        rng = np.random.default_rng(seed)
        theta_fit = measured[..., :4] - residuals[..., :4]
        null_q = np.empty((NULL_DRAWS, 4))
        null_r = np.empty((NULL_DRAWS, 4))
        for b in range(NULL_DRAWS):
            draw = quantization_errors(theta_fit, encoder_step, rms[:4], rng)
            draw = (draw - draw.mean(axis=1, keepdims=True)).reshape(-1, 4)
            null_q[b] = [_ljung_box(draw[:, c]) for c in range(4)]
            null_r[b] = np.sqrt(np.mean(cross_correlation(draw, u) ** 2, axis=(1, 2)))
        mean, var = null_q.mean(axis=0), null_q.var(axis=0, ddof=1)
        scale, dof = var / (2.0 * mean), 2.0 * mean**2 / var        # scaled chi-squared
        p[:4] = chi2.sf(q_stat[:4] / scale, dof)
        cross_sd[:4] = np.sqrt(np.mean(null_r**2, axis=0))
    tests = max(int(judged.sum()), 1)
    p_limit = ALPHA / (2 * tests)
    z_cross = float(norm.isf(p_limit / (2 * cross[0].size)))
    limits = z_cross * cross_sd
    findings = []
    for c, name in enumerate(CHANNELS):
        if not judged[c]:
            continue
        if p[c] < p_limit:
            findings.append(f"{name}: residuals not white (Ljung-Box p = {p[c]:.2g} < "
                            f"{p_limit:.2g})")
        if cross_max[c] > limits[c]:
            i, k = np.unravel_index(np.argmax(np.abs(cross[c])), cross[c].shape)
            findings.append(f"{name}: residuals correlated with {INPUTS[i]} at lag "
                            f"{k - MAX_LAG} (|r| = {cross_max[c]:.2g} > {limits[c]:.2g})")

    def by_channel(x: np.ndarray) -> dict:
        return {name: float(v) for name, v in zip(CHANNELS, x, strict=True)}

    return ResidualAnalysis(
        samples=n, lags=np.arange(-MAX_LAG, MAX_LAG + 1), autocorrelation=auto,
        cross_correlation=cross, band=Z99 / np.sqrt(n), whiteness_p=by_channel(p),
        cross_correlation_max=by_channel(cross_max), fit_percent=by_channel(fit),
        rms=by_channel(rms), judged={n_: bool(j) for n_, j in zip(CHANNELS, judged,
                                                                   strict=True)},
        p_limit=p_limit, cross_limit=by_channel(limits), calibrated=calibrated,
        adequate=not findings, findings=findings)
