"""How the logged torques act between samples: the input holds (docs/design.md §6.1).

On log step k, ``t = t_k + sigma dt`` with ``0 <= sigma <= 1``, the torque is the
polynomial ``tau(sigma) = sum_p C_p sigma^p`` of :func:`step_polynomials`:

* ``zoh``: ``tau_k`` held (one coefficient);
* ``foh``: linear from ``tau_k`` to ``tau_k+1`` (two);
* ``cubic``: the cubic through the four nearest samples ``tau_k-1 .. tau_k+2`` (four; at
  the ends of the log the quadratic through the three nearest). For a smooth torque it
  errs by ``O((omega dt)^4)`` where linear interpolation errs by ``(omega dt)^2 / 12`` on
  average over a step (the amplitude of a sine of angular frequency omega is lowered by
  that much), which quantized encoders see on a 100 Hz log (docs/design.md §6.1).

The regression (docs/design.md §6.3), the output-error simulation (§6.6) and the free runs
of the validation (§6.7) all take the torque from these polynomials, so every stage uses
the same hold.
"""

from __future__ import annotations

import numpy as np

HOLD_TERMS = {"zoh": 1, "foh": 2, "cubic": 4}
"""Polynomial coefficients per step of each input hold."""

_CUBIC = np.array([[0.0, 1.0, 0.0, 0.0],
                   [-1.0 / 3.0, -0.5, 1.0, -1.0 / 6.0],
                   [0.5, -1.0, 0.5, 0.0],
                   [-1.0 / 6.0, 0.5, -0.5, 1.0 / 6.0]])
"""Coefficients of the cubic in sigma through the values at sigma = -1, 0, 1, 2
(rows: powers 0..3; columns: the four samples): Lagrange interpolation."""


def step_polynomials(tau: np.ndarray, hold: str, steps: np.ndarray | None = None
                     ) -> np.ndarray:
    """Coefficients of the torque on each log step (module docstring).

    Parameters
    ----------
    tau : ndarray, shape (N, 4)
        Torques at the samples [N m] (N >= 3 for ``cubic``).
    hold : {"zoh", "foh", "cubic"}
        The input hold.
    steps : ndarray of int, optional
        The steps wanted (step k runs from sample k to k + 1, ``0 <= k <= N - 2``), any
        shape; default all ``N - 1``.

    Returns
    -------
    ndarray, shape (*steps.shape, K, 4)
        ``C_p`` for ``p = 0..K-1`` (K of :data:`HOLD_TERMS`) [N m].
    """
    tau = np.asarray(tau, dtype=float)
    k = np.arange(len(tau) - 1) if steps is None else np.asarray(steps)
    if hold == "zoh":
        return tau[k][..., None, :]
    if hold == "foh":
        return np.stack([tau[k], tau[k + 1] - tau[k]], axis=-2)
    # the samples -1 and N continued by the quadratic through the three nearest, so that
    # the cubic of an end step is that quadratic
    first = 3.0 * tau[0] - 3.0 * tau[1] + tau[2]
    last = 3.0 * tau[-1] - 3.0 * tau[-2] + tau[-3]
    padded = np.concatenate([first[None], tau, last[None]])       # sample j at j + 1
    four = np.stack([padded[k + j] for j in range(4)], axis=-2)   # tau_k-1 .. tau_k+2
    return np.einsum("pj,...jc->...pc", _CUBIC, four)


def evaluate(coefficients: np.ndarray, sigma: float) -> np.ndarray:
    """The torque ``sum_p C_p sigma^p`` of one step (Horner).

    Parameters
    ----------
    coefficients : ndarray, shape (K, ...)
        The step's coefficients, powers first (:func:`step_polynomials`).
    sigma : float
        Position in the step, 0..1.

    Returns
    -------
    ndarray, shape (...)
        The torque [N m].
    """
    out = coefficients[-1]
    for c in coefficients[-2::-1]:
        out = c + sigma * out
    return out


def step_integrals(g0: float, g1: float, terms: int) -> np.ndarray:
    """``int_0^1 (g0 (1 - sigma) + g1 sigma) sigma^p dsigma`` for ``p = 0..terms-1``: the
    weights of the coefficients when a step's torque is integrated against a kernel linear
    on the step (the regression's ``g``, docs/design.md §6.3).

    Parameters
    ----------
    g0, g1 : float or ndarray
        The kernel at the start and the end of the step.
    terms : int
        K.

    Returns
    -------
    ndarray, shape (terms, *shape of g0)
        One weight per power.
    """
    p = np.arange(terms).reshape(-1, *([1] * np.ndim(g0)))
    return g0 / ((p + 1.0) * (p + 2.0)) + g1 / (p + 2.0)
