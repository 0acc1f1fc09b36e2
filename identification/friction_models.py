"""The friction model ladder of identification (docs/design.md §6.8).

Three friction laws of :class:`plant_fmu.reference.Friction`, each a restriction of the next:

* ``viscous``: ``D_theta w`` (``fc1..fc4 = fs = 0``);
* ``coulomb``: ``D_theta w + fc_i tanh(w / w_eps)`` (``fs = 0``), the paper's model;
* ``stribeck``: ``D_theta w + (fc_i + fs exp(-(w / w_s)^2)) tanh(w / w_eps)``.

Each is fitted by the linear stage (:func:`identification.regression.fit_linear`) on the
same rows; ``w_s`` enters nonlinearly and is profiled first: the weighted residual of the
Coulomb model's columns plus the ``fs`` column (plain least squares, rows weighted as in
the Coulomb fit) on a grid of ``w_s``, refined by a parabola through the best three points
(in ``log w_s``). On a long log the profile uses PROFILE_CHUNKS pieces spread evenly
over it, PROFILE_SAMPLES samples in all (``profile_samples`` in the block; all of a shorter
log), so its cost stays bounded; the models are then fitted on all rows. ``w_s`` enters
only the ``fs`` column, so the rows are built once (the viscous and Coulomb models share
them) and the profile and the Stribeck model only put in the ``fs`` column of their ``w_s``
(:func:`identification.regression.stribeck_column`).
The models are compared by the Gaussian log-likelihood of the two row types' residuals,
``-2 log L = sum over row types of n_type log(sigma_type^2)``. The residuals of the filtered
equations are correlated over one Savitzky-Golay window (the lag of the HAC covariance), so
the likelihood counts ``n_eff = samples / window`` independent observations:
``AIC = (n_eff / samples) (-2 log L) + 2 k``, ``BIC = ... + k log(n_eff)``, ``k`` the number
of fitted parameters (``w_s`` counted for the Stribeck model). The choice is the model of
least BIC (AIC, which over-fits at large ``n``, is reported beside it); a Stribeck model
whose ``fs`` could not be estimated is not a candidate. A Stribeck model chosen so carries
the Coulomb one as its ``fallback``: identification takes it when the output-error fit
cannot tell ``fs`` from 0 (on a long log, errors in the measured wheel speeds near zero
can make BIC prefer a Stribeck term that is not there, docs/design.md §6.9).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from identification.data import IdentData, IdentificationError
from identification.regression import (
    PARAM_NAMES,
    LinearEstimate,
    Regressor,
    build_regressor,
    fit_linear,
    stribeck_column,
)
from plant_fmu.reference import RobotParams

#: The ladder, simplest first: model name -> the friction parameters it leaves out (fixed 0).
FRICTION_MODELS: dict[str, tuple[str, ...]] = {
    "viscous": ("fc1", "fc2", "fc3", "fc4", "fs"),
    "coulomb": ("fs",),
    "stribeck": (),
}
W_S_GRID = np.geomspace(0.05, 5.0, 13)
"""Stribeck speeds [rad/s] of the profile (then refined between grid points)."""
PROFILE_SAMPLES = 60_000
"""Most samples of the ``w_s`` profile (10 min at 100 Hz), in PROFILE_CHUNKS pieces."""
PROFILE_CHUNKS = 8
"""Pieces of a long log that the ``w_s`` profile uses (spread evenly over it)."""


@dataclass(frozen=True)
class FrictionModel:
    """The friction model identification goes on with, and how it was chosen.

    Attributes
    ----------
    name : str
        One of :data:`FRICTION_MODELS`.
    fix : dict of str to float
        Friction parameters the model leaves out, fixed at 0 (the user's fixes win).
    geometry : RobotParams
        The geometry for the fit: ``w_s`` the profiled Stribeck speed and ``fs`` the linear
        estimate as its starting value (the Stribeck model), else the given geometry.
    selection : dict
        The ``model_selection`` block of the JSON report.
    regressor : Regressor
        The rows of the chosen model (for its ``geometry``).
    fallback : FrictionModel or None
        The Coulomb model, when BIC chose the Stribeck one (not forced): identification
        goes on with it if the linear stage did not determine ``fs`` or the output-error
        fit cannot tell it from 0 (§6.9); its ``selection`` then says so under
        ``fallback``.
    """

    name: str
    fix: dict[str, float]
    geometry: RobotParams
    selection: dict
    regressor: Regressor
    fallback: FrictionModel | None = None


def _rows(fit: IdentData, geometry: RobotParams, window: int, fw: np.ndarray | None,
          hold: str) -> Regressor:
    return build_regressor(fit.theta, fit.tau, fit.dt, geometry, window, fw=fw, hold=hold)


def _fit(reg: Regressor, geometry: RobotParams, fixed: Mapping[str, float], window: int,
         source: str) -> LinearEstimate:
    # fs defaults to 0, which would make its column look unexcited: judge it at the
    # scale of the Coulomb torques
    base = geometry.with_values({"fs": float(np.mean(geometry.fc))})
    return fit_linear(reg, fixed=fixed, base=base, source=source, lag=window)


def _profile_pieces(fit: IdentData, fw: np.ndarray | None
                    ) -> list[tuple[IdentData, np.ndarray | None]]:
    """The parts of ``fit`` (and of ``fw``) the ``w_s`` profile uses (module docstring)."""
    if fit.n <= PROFILE_SAMPLES:
        return [(fit, fw)]
    length = PROFILE_SAMPLES // PROFILE_CHUNKS
    starts = np.linspace(0, fit.n - length, PROFILE_CHUNKS).round().astype(int)
    return [(fit.slice(a, a + length), None if fw is None else fw[a: a + length])
            for a in starts]
def _m2ll(lin: LinearEstimate) -> float:
    """``-2 log L`` of the rows (two translation rows and one yaw row per sample)."""
    n = lin.rows // 3
    return float(2 * n * np.log(lin.sigma[0] ** 2) + n * np.log(lin.sigma[1] ** 2))


def _stribeck(fit: IdentData, geometry: RobotParams, coulomb: LinearEstimate, window: int,
              fw: np.ndarray | None, hold: str) -> tuple[float, int]:
    """The profiled ``w_s`` and the samples it used: least weighted residual of the Coulomb
    model's fitted columns plus ``fs``, solved without bounds (its parameters held as in
    ``coulomb``, rows weighted by its residual levels), on the grid, then at the vertex of
    the parabola through the best point and its neighbours in ``log w_s`` (kept if
    better), over the pieces of :func:`_profile_pieces`."""
    j = PARAM_NAMES.index("fs")
    free = coulomb.estimated.copy()
    free[j] = True
    sig_t, sig_r = (max(sig, 1e-12) for sig in coulomb.sigma)
    pieces = _profile_pieces(fit, fw)

    regs = [_rows(piece, geometry, window, fw_p, hold) for piece, fw_p in pieces]
    A = np.concatenate([reg.A for reg in regs])
    b = np.concatenate([reg.b for reg in regs])

    def cost(w_s: float) -> float:
        # only the fs column depends on w_s
        geom = geometry.with_values({"w_s": w_s})
        A[:, j] = np.concatenate([stribeck_column(piece.theta, piece.dt, geom, window)
                                  for piece, _ in pieces])
        weights = np.tile([1.0 / sig_t, 1.0 / sig_t, 1.0 / sig_r], len(b) // 3)
        rhs = (b - A[:, ~free] @ coulomb.values[~free]) * weights
        a = A[:, free] * weights[:, None]
        x = np.linalg.lstsq(a, rhs, rcond=None)[0]
        return float(np.sum((rhs - a @ x) ** 2))

    costs = np.array([cost(w) for w in W_S_GRID])
    i = int(np.argmin(costs))
    w_s = float(W_S_GRID[i])
    if 0 < i < len(W_S_GRID) - 1:
        a2, a1, _ = np.polyfit(np.log(W_S_GRID[i - 1: i + 2]), costs[i - 1: i + 2], 2)
        if a2 > 0:
            vertex = float(np.exp(-a1 / (2 * a2)))
            if cost(vertex) < costs[i]:
                w_s = vertex
    return w_s, sum(piece.n for piece, _ in pieces)


def select_friction(fit: IdentData, geometry: RobotParams, fixed: Mapping[str, float],
                    window: int, fw: np.ndarray | None = None,
                    forced: str | None = None, hold: str = "zoh") -> FrictionModel:
    """Fit the ladder on ``fit`` and choose by BIC (module docstring), or take ``forced``.

    Parameters
    ----------
    fit : IdentData
        The fit part of the log.
    geometry : RobotParams
        ``r, L, l, w_eps`` and the defaults of the linear stage.
    fixed : mapping of str to float
        The user's fixed parameters (they hold in every model).
    window : int
        Savitzky-Golay window [samples] of the rows.
    fw : ndarray, shape (N,), optional
        Yaw-rate disturbance of the fit part, as for
        :func:`~identification.regression.build_regressor`.
    forced : str, optional
        Fit only this model (``--friction``).
    hold : {"zoh", "foh", "cubic"}
        How the torques act between samples (docs/design.md §6.1).

    Returns
    -------
    FrictionModel
        The chosen model, its fixes and geometry, and the ``model_selection`` block:
        ``chosen``, ``forced``, ``criterion``, ``effective_samples`` and per model ``k``,
        ``aic``, ``bic``, ``residual_sd_N``, ``candidate`` (and ``w_s``, ``fs``,
        ``fs_estimated`` for the Stribeck model).

    Raises
    ------
    IdentificationError
        For an unknown ``forced`` model.
    """
    if forced is not None and forced not in FRICTION_MODELS:
        raise IdentificationError(f"{fit.source}: friction model {forced!r}: expected one of "
                                  f"{', '.join(FRICTION_MODELS)}")
    names = [forced] if forced else list(FRICTION_MODELS)
    samples = fit.n
    n_eff = max(samples / window, 2.0)
    models: dict[str, dict] = {}
    fits: dict[str, tuple[dict[str, float], RobotParams, Regressor]] = {}
    coulomb = None
    base_rows = None
    profile_samples = None
    for name in names:
        fix = {**{p: 0.0 for p in FRICTION_MODELS[name]}, **fixed}
        if name == "stribeck":
            base_rows = base_rows or _rows(fit, geometry, window, fw, hold)
            coulomb = coulomb or _fit(base_rows, geometry, {"fs": 0.0, **fixed}, window,
                                      fit.source)
            w_s, profile_samples = _stribeck(fit, geometry, coulomb, window, fw, hold)
            A = base_rows.A.copy()                      # w_s enters the fs column only
            A[:, PARAM_NAMES.index("fs")] = stribeck_column(
                fit.theta, fit.dt, geometry.with_values({"w_s": w_s}), window)
            rows = dataclasses.replace(base_rows, A=A)
            lin = _fit(rows, geometry.with_values({"w_s": w_s}), fix, window, fit.source)
            fs = float(lin.values[PARAM_NAMES.index("fs")])
            fs_fitted = bool(lin.estimated[PARAM_NAMES.index("fs")])
            geom = geometry.with_values({"w_s": w_s, "fs": fs if fs > 0 else geometry.fs})
            extra = {"w_s": w_s, "fs": fs, "fs_estimated": fs_fitted}
            k = int(lin.estimated.sum()) + 1
        else:
            rows = base_rows = base_rows or _rows(fit, geometry, window, fw, hold)
            lin = _fit(rows, geometry, fix, window, fit.source)
            geom, extra, k = geometry, {}, int(lin.estimated.sum())
            fs_fitted = True
            if name == "coulomb":
                coulomb = lin
        scaled = n_eff / samples * _m2ll(lin)
        models[name] = {"k": k, "aic": scaled + 2 * k, "bic": float(scaled + k * np.log(n_eff)),
                        "residual_sd_N": {"translation": lin.sigma[0],
                                          "yaw_over_a": lin.sigma[1]},
                        **extra, "candidate": fs_fitted}
        fits[name] = (fix, geom, rows)
    candidates = [n for n in names if models[n]["candidate"]] or names
    chosen = forced or min(candidates, key=lambda n: models[n]["bic"])
    fix, geom, rows = fits[chosen]
    selection = {"chosen": chosen, "forced": forced is not None, "criterion": "BIC",
                 "effective_samples": n_eff, "models": models}
    if profile_samples is not None:
        selection["profile_samples"] = profile_samples
    fallback = None
    if chosen == "stribeck" and forced is None and models["coulomb"]["candidate"]:
        c_fix, c_geom, c_rows = fits["coulomb"]
        fallback = FrictionModel("coulomb", {p: v for p, v in c_fix.items() if p not in fixed},
                                 c_geom, {**selection, "chosen": "coulomb"}, c_rows)
    return FrictionModel(chosen, {p: v for p, v in fix.items() if p not in fixed}, geom,
                         selection, rows, fallback)
