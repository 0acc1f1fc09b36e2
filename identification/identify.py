"""``mwmr identify``: from a log to identified parameters and a parameter file (docs/design.md §6).

Pipeline (each step in its own module):

1. :mod:`identification.data` reads and checks the log;
2. the fit part (the first ``1 - holdout`` of the log, or all of it when a second log is
   given for validation) goes to :mod:`identification.regression`: Savitzky-Golay
   derivatives of the encoder angles, the projected equations of docs/design.md §6,
   bounded weighted least squares, covariance and collinearity checks;
3. :mod:`identification.output_error` refines the estimate by output error;
4. :mod:`identification.residuals` analyses its residuals (whiteness, correlation with the
   inputs, fit %) and gives the verdict ``model_adequate``;
5. :mod:`identification.validate` runs the model free on the held-out data (NRMSE %).

The input hold (``zoh``, ``foh`` or ``cubic``, :data:`identification.data.INPUT_HOLDS`) says how the
logged torques act between samples; it is used by the regression, the output-error
simulation and the validation alike.

Verdicts. A parameter is reported ``identifiable: false`` (with the reason) when its column
is not excited or nearly dependent on others (then it is held at its default, docs/design.md
§2.1, for the fit and the parameters it is confounded with are flagged too), or when its final 95 %
interval is wider than its value. Fixed parameters (``fix``) are reported with their value,
an interval of zero width and ``fixed: true``. All-zero torques are an error (nothing can be
identified from a log without excitation), as is a log where no parameter appears at all;
partial rank deficiency (e.g. a log with translation only, which leaves Jz and Jw, and the
split between m and Jw, undetermined) is reported through the verdicts.

Intervals (clipped below at 0, all parameters are >= 0): ``ci95`` is the wider of the
nominal interval ``ci95_nominal`` (white residuals or simulated encoder quantization) and
the cluster-robust one over the output-error segments, which holds when the residuals are
correlated (docs/design.md §6.6).

Disturbances and notes. Identification experiments have no disturbance, but a log from a
closed-loop run may: its yaw part ``fw`` turns the body under the wheel-driven velocity and
so changes the wheel speeds too. It is estimated from the measured heading against the
encoders' (:func:`identification.derivatives.yaw_drift`) and, when it stands out of the
noise, put into the regression and the simulations. The result carries notes (printed by
:func:`format_table`, in the JSON under ``validation.notes``) for: a detected yaw
disturbance, a pose inconsistent with the wheels (translation disturbance or slip: the pose
then gets little weight), an output-error fit that did not improve on the linear estimate
(the linear values are reported), and a poor validation fit of the wheel speeds.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from identification.bag import DEFAULT_LAYOUT, TopicMap, load_bag
from identification.data import (
    MIN_SAMPLES,
    IdentData,
    IdentificationError,
    check_hold,
    load_log,
)
from identification.derivatives import sg_window, yaw_drift
from identification.friction_models import FrictionModel, select_friction
from identification.output_error import (
    MAX_SEGMENTS,
    OE_NAMES,
    SIGMA_FLOOR,
    OEResult,
    fit_output_error,
    robust_quantile,
    step_test,
)
from identification.regression import (
    PARAM_NAMES,
    LinearEstimate,
    default_values,
    fit_linear,
)
from identification.residuals import ResidualAnalysis, analyse
from identification.validate import ValidationResult, validate
from plant_fmu.reference import PARAMETER, RobotParams

MIN_VALIDATION_SAMPLES = 50
"""Fewest samples of validation data (held-out tail or second log)."""
POOR_FIT = 90.0
"""Validation NRMSE fit [%] of the wheel speeds below which the result carries a warning."""
POSE_DRIFT = 3.0
"""Pose residual / pose noise level above which the pose is reported as inconsistent."""
PROGRESS_MIN_SAMPLES = 50_000
"""Logs from this many samples on show a progress bar of the stages (on stderr, with
``progress``): their stages take seconds each (docs/design.md §6.10)."""
STAGES = ("friction models + linear fit", "output error", "residual analysis",
          "validation")
"""The stages of the progress bar."""


@dataclass
class ParameterEstimate:
    """One identified parameter: the final value, its 95 % interval and the verdict.

    Attributes
    ----------
    name : str
        Parameter name (PARAM_NAMES, or ``w_s``).
    value : float
        Final value (SI unit, :attr:`unit`).
    ci95 : tuple of (float or None, float or None)
        95 % interval, clipped below at 0; ``(None, None)`` for one the linear stage did
        not estimate, ``(value, value)`` for a fixed one.
    identifiable : bool
        The verdict.
    reason : str or None
        Why it is fixed or not identifiable.
    fixed : bool
        Held at a known value given by the user.
    linear_value : float or None
        Estimate of the linear stage (None when it did not estimate the parameter).
    linear_ci95 : tuple of (float or None, float or None)
        Its 95 % interval, clipped below at 0.
    ci95_nominal : tuple of (float or None, float or None)
        The nominal interval of the final value (white residuals or simulated encoder
        quantization), clipped below at 0; ``ci95`` when the value is not from the
        output-error fit.
    """

    name: str
    value: float
    ci95: tuple[float | None, float | None]
    identifiable: bool
    reason: str | None = None
    fixed: bool = False
    linear_value: float | None = None
    linear_ci95: tuple[float | None, float | None] = (None, None)
    ci95_nominal: tuple[float | None, float | None] = (None, None)

    @property
    def unit(self) -> str:
        """SI unit of the parameter."""
        return PARAMETER[self.name].unit


@dataclass
class IdentResult:
    """Everything :func:`identify` found (``mwmr.identify.write_results`` writes the files).

    Attributes
    ----------
    source : str
        The identification log.
    parameters : dict of str to ParameterEstimate
        The results, in PARAM_NAMES order, then ``w_s`` when the output-error fit of the
        Stribeck model refined it (docs/design.md §6.9).
    linear : LinearEstimate
        The linear stage.
    output_error : OEResult or None
        The output-error stage (None when not run).
    validation : ValidationResult or None
        The free-run validation (None without validation data).
    validation_note : str
        Which data validated the model.
    geometry : RobotParams
        The given geometry and defaults.
    fit_samples : int
        Samples of the fit part.
    timings : dict of str to float
        Wall-clock time per stage [s].
    notes : list of str
        Warnings for the report (module docstring).
    model_selection : dict
        The friction model ladder (:func:`identification.friction_models.select_friction`).
    diagnostics : ResidualAnalysis or None
        The residual analysis of the output-error fit (None when not run).
    input_hold : str
        How the torques were taken to act between samples.
    """

    source: str
    parameters: dict[str, ParameterEstimate]
    linear: LinearEstimate
    output_error: OEResult | None
    validation: ValidationResult | None
    validation_note: str
    geometry: RobotParams
    fit_samples: int
    timings: dict[str, float] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    model_selection: dict = field(default_factory=dict)
    diagnostics: ResidualAnalysis | None = None
    input_hold: str = "zoh"

    def params(self) -> RobotParams:
        """The identified robot (non-identifiable parameters at their held value).

        Returns
        -------
        RobotParams
            ``geometry`` with the final values.
        """
        return self.geometry.with_values({n: p.value for n, p in self.parameters.items()})


def identify(log_path: str | Path, *, columns: Mapping[str, str] | None = None,
             fix: Mapping[str, float] | None = None,
             validation_log: str | Path | None = None, holdout: float = 0.25,
             geometry: RobotParams | None = None, refine: bool = True,
             time_unit: str = "s", angle_unit: str = "rad",
             friction: str | None = None, input_hold: str = "zoh",
             topics: TopicMap | None = None, progress: bool = False) -> IdentResult:
    """Identify ``m, Jz, Jw, D_theta, fc1..fc4`` from the log at ``log_path``.

    Parameters
    ----------
    log_path : str or Path
        The identification log: a CSV file, or a ROS 2 bag folder
        (:func:`identification.bag.load_bag`).
    columns : mapping of str to str, optional
        ``{their name: our name}`` for logs written elsewhere (also applied to the
        validation log).
    fix : mapping of str to float, optional
        Parameters held at known values.
    validation_log : str or Path, optional
        A second log to validate on (then all of ``log_path`` is fitted).
    holdout : float
        Without ``validation_log``, the last ``holdout`` fraction of the log is held out
        (0: no validation).
    geometry : RobotParams, optional
        ``r, L, l, w_eps`` (and the defaults used for parameters that cannot be estimated),
        docs/design.md §2 by default.
    refine : bool
        Run the output-error stage (else report the linear estimate).
    time_unit, angle_unit : str
        Units of the logs' time and angle columns (``s``/``ms``/``us``, ``rad``/``deg``).
    friction : {"viscous", "coulomb", "stribeck"}, optional
        Force this friction model (default: chosen by the ladder).
    input_hold : str
        ``zoh`` (torques held between samples) or ``foh`` (samples of a continuous
        torque, linear between them); see docs/design.md §6.1.
    topics : TopicMap, optional
        Where a bag keeps the wheels and the pose (default: the layout of
        ``mwmr run --bag``); also used for a validation bag.
    progress : bool
        Show a progress bar of the stages on stderr for a long log (PROGRESS_MIN_SAMPLES).

    Returns
    -------
    IdentResult
        Parameters, verdicts, the stages' details and the validation.

    Raises
    ------
    IdentificationError
        For unusable logs or arguments (including units that look wrong).
    """
    def load(path: str | Path) -> IdentData:
        if Path(path).is_dir():
            return load_bag(path, topics or DEFAULT_LAYOUT)
        return load_log(path, columns, time_unit=time_unit, angle_unit=angle_unit)

    data = load(log_path)
    val = load(validation_log) if validation_log is not None else None
    return identify_data(data, fix=fix, validation=val, holdout=holdout, geometry=geometry,
                         refine=refine, friction=friction,
                         input_hold=input_hold, progress=progress)


def _check_fix(fix: Mapping[str, float] | None, source: str) -> dict[str, float]:
    out = {}
    for name, value in (fix or {}).items():
        if name not in PARAM_NAMES:
            raise IdentificationError(
                f"{source}: cannot fix {name!r}: not an identified parameter; allowed: "
                f"{', '.join(PARAM_NAMES)} (r, L, l, w_eps are given, not fitted)")
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise IdentificationError(f"{source}: fixed {name} = {value!r} is not a number")\
                from None
        if not math.isfinite(v) or v < 0:
            raise IdentificationError(f"{source}: fixed {name} = {value!r}: expected a "
                                      "finite number >= 0")
        out[name] = v
    if len(out) == len(PARAM_NAMES):
        raise IdentificationError(f"{source}: every parameter is fixed; nothing to identify")
    return out


def identify_data(data: IdentData, *, fix: Mapping[str, float] | None = None,
                  validation: IdentData | None = None, holdout: float = 0.25,
                  geometry: RobotParams | None = None, refine: bool = True,
                  friction: str | None = None, input_hold: str = "zoh",
                  progress: bool = False) -> IdentResult:
    """:func:`identify` on an already loaded log (and optional validation log).

    Parameters
    ----------
    data : IdentData
        The identification log.
    fix : mapping of str to float, optional
        Parameters held at known values (names in PARAM_NAMES, finite and >= 0).
    validation : IdentData, optional
        A second log to validate on (then all of ``data`` is fitted).
    holdout : float
        Without ``validation``, the held-out fraction at the end of ``data``, in [0, 1).
    geometry : RobotParams, optional
        As for :func:`identify`.
    refine : bool
        Run the output-error stage.
    friction : {"viscous", "coulomb", "stribeck"}, optional
    input_hold : str
        As for :func:`identify`.
    progress : bool
        As for :func:`identify`.

    Returns
    -------
    IdentResult
        As :func:`identify`.

    Raises
    ------
    IdentificationError
        For a bad ``fix`` or ``holdout``, too few samples to fit or to validate, all-zero
        torques, or a log where no parameter can be estimated.
    """
    geometry = geometry or RobotParams()
    hold = check_hold(input_hold, data.source)
    fixed = _check_fix(fix, data.source)
    if validation is not None:
        fit, val = data, validation
        note = f"second log {validation.source}"
    else:
        if not 0.0 <= holdout < 1.0:
            raise IdentificationError(f"{data.source}: holdout = {holdout!r}: expected a "
                                      "fraction in [0, 1)")
        n_fit = int(round(data.n * (1.0 - holdout)))
        fit = data.slice(0, n_fit)
        val = data.slice(n_fit, label=f"{data.source} (held-out tail)") if holdout else None
        note = (f"held-out last {100 * holdout:g} % of {data.source} "
                f"(t >= {data.time[n_fit]:g} s)" if holdout else "none (holdout = 0)")
        if fit.n < MIN_SAMPLES:
            raise IdentificationError(
                f"{data.source}: too few samples to fit: {fit.n} after holding out "
                f"{100 * holdout:g} %, identification needs at least {MIN_SAMPLES}")
    if val is not None and val.n < MIN_VALIDATION_SAMPLES:
        raise IdentificationError(
            f"{val.source}: validation data too short: {val.n} samples, need at least "
            f"{MIN_VALIDATION_SAMPLES}")
    if not np.any(fit.tau != 0.0):
        raise IdentificationError(
            f"{data.source}: no excitation: all torques tau1..tau4 are zero, so no parameter "
            "can be identified; record a log with an excitation (scenarios/excitation.toml)")

    bar = _Progress(progress and data.n >= PROGRESS_MIN_SAMPLES)
    try:
        result = _stages(data, fit, val, note, fixed, geometry, hold, refine, friction, bar)
        bar.finish()
        return result
    finally:
        bar.bar.close()


class _Progress:
    """A progress bar over STAGES on stderr (or nothing, when not ``show``)."""

    def __init__(self, show: bool) -> None:
        self.bar = tqdm(total=len(STAGES), desc="identify", unit="stage", file=sys.stderr,
                        disable=not show)

    def stage(self, name: str) -> None:
        """Show ``name``, the stages before it done (a stage run again, as the output error
        of a second friction model, leaves the count as it is)."""
        self.bar.update(max(STAGES.index(name) - self.bar.n, 0))
        self.bar.set_description_str(f"identify: {name}")

    def finish(self) -> None:
        """Complete the bar (stages not run count as done)."""
        self.bar.update(self.bar.total - self.bar.n)


@dataclass
class _ModelFit:
    """The linear and output-error stages of one friction model (:func:`_linear_stage`,
    :func:`_refined`)."""

    lin: LinearEstimate
    uncertain: set[str]
    fitted: list[str]
    oe: OEResult | None
    diagnostics: ResidualAnalysis | None
    final_values: np.ndarray
    final_ci: np.ndarray
    nominal_ci: np.ndarray


def _linear_stage(model: FrictionModel, data: IdentData, fixed: dict[str, float],
                  window: int, timings: dict[str, float], t0: float) -> _ModelFit:
    """The linear fit of ``model``'s rows and the output-error start it gives (``w_s``
    fitted too for a Stribeck model that determined ``fs``); its time goes to ``timings``
    from ``t0``."""
    fixed, geometry = {**fixed, **model.fix}, model.geometry
    lin = fit_linear(model.regressor, fixed=fixed, base=geometry, source=data.source,
                     lag=window)
    timings["linear_s"] = timings.get("linear_s", 0.0) + time.perf_counter() - t0

    # Parameters the linear stage cannot determine at all (interval wider than the value)
    # are held at their default for the output-error fit: its simulation would otherwise
    # run with a meaningless value (e.g. a near-zero inertia makes it stiff).
    defaults = default_values(geometry)
    uncertain = set(lin.uncertain())
    start = lin.values.copy()
    for name in uncertain:
        start[PARAM_NAMES.index(name)] = defaults[PARAM_NAMES.index(name)]
    fitted = [n for n, e in zip(PARAM_NAMES, lin.estimated, strict=True)
              if e and n not in uncertain]
    if model.name == "stribeck" and "fs" in fitted:   # w_s refined (§6.9)
        fitted.append("w_s")
    return _ModelFit(lin, uncertain, fitted, None, None, start, lin.ci95.copy(),
                     lin.ci95.copy())


def _refined(stage: _ModelFit, model: FrictionModel, fit: IdentData, fw: np.ndarray | None,
             hold: str, bar: _Progress, timings: dict[str, float]) -> _ModelFit:
    """``stage`` (of ``model``) with the output-error fit from its linear start and that
    fit's residual analysis (nothing to fit: unchanged); stage timings go to ``timings``."""
    if not stage.fitted:
        return stage
    geometry = model.geometry
    oe_start = dict(zip(PARAM_NAMES, stage.final_values, strict=True))
    if "w_s" in stage.fitted:
        oe_start["w_s"] = geometry.w_s
    bar.stage(STAGES[1])
    oe = fit_output_error(fit, geometry, oe_start, stage.fitted, fw=fw, hold=hold)
    timings["output_error_s"] = timings.get("output_error_s", 0.0) + oe.wall_s
    bar.stage(STAGES[2])
    t1 = time.perf_counter()
    idx = oe.segment_index
    stage.oe = oe
    stage.diagnostics = analyse(
        oe.residuals, fit.tau[idx], np.concatenate([fit.theta[idx], fit.pose[idx]],
                                                   axis=-1),
        encoder_step=oe.encoder_step)
    timings["residual_analysis_s"] = (timings.get("residual_analysis_s", 0.0)
                                      + time.perf_counter() - t1)
    if oe.improved:
        stage.final_values, stage.final_ci = oe.values.copy(), oe.ci95.copy()
        stage.nominal_ci = oe.ci95_nominal
    return stage


def _fs_undetermined(stage: _ModelFit) -> str | None:
    """Why the linear stage of the Stribeck model did not determine ``fs`` (held, or too
    uncertain to fit), or None."""
    if "fs" in stage.fitted:
        return None
    why = stage.lin.reasons.get("fs")
    return "the linear stage could not determine fs" + (f" ({why})" if why else "")


def _fs_from_zero(coulomb: _ModelFit, fit: IdentData, geometry: RobotParams,
                  fw: np.ndarray | None) -> str | None:
    """Why the output error cannot tell ``fs`` from 0, or None: one Gauss-Newton step with
    ``fs`` (Stribeck speed ``geometry.w_s``) from the Coulomb model's output-error fit,
    whose 95 % interval must exclude 0 (docs/design.md §6.9). None as well when that fit did
    not improve on its linear estimate (nothing to test from)."""
    oe = coulomb.oe
    if oe is None or not oe.improved:
        return None
    fs, (lo, hi) = step_test(fit, geometry, oe, "fs", fw=fw)
    if lo > 0.0:
        return None
    return (f"the output-error fit could not tell fs = {fs:.3g} N.m from 0 (95 % interval "
            f"[{max(lo, 0.0):.3g}, {hi:.3g}], one Gauss-Newton step from the Coulomb fit)")


def _stages(data: IdentData, fit: IdentData, val: IdentData | None, note: str,
            fixed: dict[str, float], geometry: RobotParams, hold: str, refine: bool,
            friction: str | None, bar: _Progress) -> IdentResult:
    """The stages of :func:`identify_data` after its checks (``bar`` shows them)."""
    timings: dict[str, float] = {}
    bar.stage(STAGES[0])
    t0 = time.perf_counter()
    window = sg_window(fit.dt)
    notes: list[str] = []
    drift = yaw_drift(fit.theta, fit.pose[:, 2], fit.dt, geometry)
    fw = drift.fw if drift.significant else None
    if fw is not None:
        notes.append(
            f"yaw disturbance detected: the heading turns unlike the encoders say (RMS "
            f"{np.sqrt(np.mean(fw**2)):.3g} rad/s, noise {drift.noise:.2g}); estimated as "
            "phidot - vphi and included in the model (it turns the body under the "
            "wheel-driven velocity)")
    model = select_friction(fit, geometry, fixed, window, fw, forced=friction, hold=hold)
    stage = _linear_stage(model, data, fixed, window, timings, t0)
    coulomb = None  # the Coulomb model's refined fit, when the Stribeck term was tested
    if model.fallback is not None:
        # The Stribeck term the linear stage's BIC chose (errors in the wheel speeds near
        # zero can favour it on a long log) must earn its place: the linear stage must have
        # determined fs, and the output error must tell it from 0 at the Coulomb model's fit
        # (docs/design.md §6.9). Then the Stribeck model is fitted as with --friction
        # stribeck, else the Coulomb fit is the result.
        reason = _fs_undetermined(stage)
        if reason is None and refine:
            coulomb = _refined(_linear_stage(model.fallback, data, fixed, window, timings,
                                             time.perf_counter()),
                               model.fallback, fit, fw, hold, bar, timings)
            reason = _fs_from_zero(coulomb, fit, model.geometry, fw)
        if reason is not None:
            notes.append(f"friction model: {reason}, so the Coulomb model is used")
            model = model.fallback
            model.selection["fallback"] = reason
            stage = coulomb if coulomb is not None else _linear_stage(
                model, data, fixed, window, timings, time.perf_counter())
    if refine and stage is not coulomb:
        stage = _refined(stage, model, fit, fw, hold, bar, timings)
    fixed, geometry = {**fixed, **model.fix}, model.geometry
    lin, uncertain, oe, diagnostics = stage.lin, stage.uncertain, stage.oe, stage.diagnostics
    final_values, final_ci, nominal_ci = stage.final_values, stage.final_ci, stage.nominal_ci
    if oe is not None and not oe.improved:
        notes.append("the output-error fit did not improve on the linear estimate "
                     f"(encoder residual {oe.theta_rms:.3g} rad vs "
                     f"{oe.start_theta_rms:.3g} rad): linear values reported")

    parameters: dict[str, ParameterEstimate] = {}
    for j, name in enumerate(PARAM_NAMES):
        value = float(final_values[j])
        lin_ci = (max(float(lin.ci95[j, 0]), 0.0), float(lin.ci95[j, 1]))
        if name in fixed:
            why = (f"not in the friction model {model.name!r} (model_selection)"
                   if name in model.fix else "fixed at a known value")
            parameters[name] = ParameterEstimate(name, value, (value, value), True, why,
                                                 fixed=True)
        elif not lin.estimated[j]:
            parameters[name] = ParameterEstimate(name, value, (None, None), False,
                                                 lin.reasons.get(name))
        elif name in uncertain:
            parameters[name] = ParameterEstimate(
                name, value, lin_ci, False,
                f"{lin.reasons[name]} (linear stage, estimate {lin.values[j]:.3g}); held at "
                f"the default {value:g} for the output-error fit",
                linear_value=float(lin.values[j]), linear_ci95=lin_ci)
        else:
            lo, hi = float(final_ci[j, 0]), float(final_ci[j, 1])
            half = 0.5 * (hi - lo)
            reason = lin.reasons.get(name) if name in lin.confounded else None
            if reason is None and half > abs(value):
                reason = f"95 % interval +-{half:.3g} is wider than the value {value:.3g}"
            parameters[name] = ParameterEstimate(
                name, value, (max(lo, 0.0), hi), reason is None, reason,
                linear_value=float(lin.values[j]), linear_ci95=lin_ci,
                ci95_nominal=(max(float(nominal_ci[j, 0]), 0.0), float(nominal_ci[j, 1])))

    j = OE_NAMES.index("w_s")
    if oe is not None and oe.improved and oe.fitted[j]:
        value, (lo, hi) = float(oe.values[j]), oe.ci95[j]
        half = 0.5 * (hi - lo)
        reason = (f"95 % interval +-{half:.3g} is wider than the value {value:.3g}"
                  if half > value else None)
        parameters["w_s"] = ParameterEstimate(
            "w_s", value, (max(float(lo), 0.0), float(hi)), reason is None, reason,
            linear_value=geometry.w_s,
            ci95_nominal=(max(float(oe.ci95_nominal[j, 0]), 0.0),
                          float(oe.ci95_nominal[j, 1])))
    if oe is not None and oe.noise_estimate is not None:
        pose_ratio = max(oe.sigma[c] / max(oe.noise_estimate[c], SIGMA_FLOOR)
                         for c in ("x", "y", "phi"))
        if pose_ratio > POSE_DRIFT:
            notes.append(
                f"the pose moves unlike the wheels (pose residual up to {pose_ratio:.0f} times "
                "its noise level: a disturbance or wheel slip?); it had little weight in the "
                "fit")
    result = IdentResult(source=data.source, parameters=parameters, linear=lin,
                         output_error=oe, validation=None, validation_note=note,
                         geometry=geometry, fit_samples=fit.n, timings=timings, notes=notes,
                         model_selection=model.selection,
                         diagnostics=diagnostics, input_hold=hold)
    if val is not None:
        bar.stage(STAGES[3])
        t0 = time.perf_counter()
        vdrift = yaw_drift(val.theta, val.pose[:, 2], val.dt, geometry)
        result.validation = validate(result.params(), val, note,
                                     fw=vdrift.fw if vdrift.significant else None, hold=hold)
        timings["validation_s"] = time.perf_counter() - t0
        worst = min(result.validation.nrmse[f"w{i}"] for i in range(1, 5))
        if not worst >= POOR_FIT:
            notes.append(f"poor validation fit of the wheel speeds (NRMSE down to {worst:.1f} "
                         "%): the identified model does not explain the held-out data well")
    return result


def _num(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def diagnostics_json(diag: ResidualAnalysis, plot_name: str | None = None) -> dict:
    """The ``diagnostics`` block of the JSON report (docs/design.md §6.8).

    Parameters
    ----------
    diag : ResidualAnalysis
        The residual analysis.
    plot_name : str, optional
        File name of the residual plot.

    Returns
    -------
    dict
        ``model_adequate``, the findings, the thresholds and, per output channel,
        ``whiteness_p``, ``cross_correlation_max`` (and its limit), ``fit_percent``,
        ``rms``, ``judged``.
    """
    outputs = {name: {"whiteness_p": _num(diag.whiteness_p[name]),
                      "cross_correlation_max": _num(diag.cross_correlation_max[name]),
                      "fit_percent": _num(diag.fit_percent[name]),
                      "cross_correlation_limit": _num(diag.cross_limit[name]),
                      "rms": _num(diag.rms[name]), "judged": diag.judged[name]}
               for name in diag.whiteness_p}
    return {"model_adequate": diag.adequate, "findings": list(diag.findings),
            "samples": diag.samples, "max_lag": int(diag.lags[-1]),
            "band99": _num(diag.band), "whiteness_p_limit": _num(diag.p_limit),
            "encoders_calibrated_for_quantization": diag.calibrated, "outputs": outputs,
            "plot": plot_name}


def result_json(result: IdentResult, plot_name: str | None = None,
                resid_plot: str | None = None) -> dict:
    """The JSON document of docs/design.md §5a for ``result``.

    Parameters
    ----------
    result : IdentResult
        What :func:`identify` returned.
    plot_name : str, optional
        File name of the validation plot, recorded under ``validation.plot``.
    resid_plot : str, optional
        File name of the residual plot, recorded under ``diagnostics.plot``.

    Returns
    -------
    dict
        ``{"parameters": ..., "validation": ..., "diagnostics": ...}`` (diagnostics None
        without the output-error stage); non-finite numbers as None.
    """
    params = {}
    for name, p in result.parameters.items():
        entry = {"value": _num(p.value), "ci95": [_num(p.ci95[0]), _num(p.ci95[1])],
                 "ci95_nominal": [_num(p.ci95_nominal[0]), _num(p.ci95_nominal[1])],
                 "identifiable": bool(p.identifiable), "reason": p.reason,
                 "unit": p.unit, "fixed": p.fixed}
        if p.linear_value is not None:
            entry["linear"] = {"value": _num(p.linear_value),
                               "ci95": [_num(p.linear_ci95[0]), _num(p.linear_ci95[1])]}
        params[name] = entry
    lin, oe = result.linear, result.output_error
    fit = {
        "log": result.source,
        "samples": result.fit_samples,
        "input_hold": result.input_hold,
        "linear": {"rows": lin.rows, "condition_number": _num(lin.condition_number),
                   "vif": {n: _num(v) for n, v in zip(PARAM_NAMES, lin.vif, strict=True)
                           if math.isfinite(v)},
                   "residual_sd_N": {"translation": lin.sigma[0], "yaw_over_a": lin.sigma[1]}},
        "timings_s": {k: round(v, 3) for k, v in result.timings.items()},
    }
    if oe is not None:
        fit["output_error"] = {"segments": oe.n_segments,
                               "segments_available": oe.segments_available,
                               "max_segments": MAX_SEGMENTS,
                               "segment_samples": oe.segment_samples,
                               "rk4_substeps": oe.n_substeps, "evaluations": oe.nfev,
                               "converged": oe.success, "message": oe.message,
                               "residual_rms": oe.sigma,
                               "encoder_step_rad": oe.encoder_step,
                               "covariance": "white residuals" if oe.encoder_step is None
                               else "simulated encoder quantization + white pose noise",
                               "ci95": "wider of the nominal and the cluster-robust "
                               f"(over {oe.n_segments} segments, t quantile "
                               f"{robust_quantile(oe.n_segments):.3f}) intervals"}
    val = result.validation
    validation: dict = {"data": result.validation_note, "notes": list(result.notes),
                        "fit": fit}
    if val is not None:
        validation.update(samples=val.samples,
                          nrmse_percent={k: _num(v) for k, v in val.nrmse.items()},
                          plot=plot_name)
    diag = result.diagnostics
    return {"parameters": params, "model_selection": result.model_selection,
            "validation": validation,
            "diagnostics": diagnostics_json(diag, resid_plot) if diag is not None else None}


def parameter_toml(result: IdentResult) -> str:
    """The parameter file (top-level ``m Jz Jw D_theta fc1..fc4``) for ``mwmr run --params``.

    Parameters
    ----------
    result : IdentResult
        What :func:`identify` returned.

    Returns
    -------
    str
        TOML text; parameters found not identifiable are commented out with the reason.
    """
    lines = [f"# Identified by mwmr identify from {result.source} (docs/design.md §6).",
             "# Load with: mwmr run SCENARIO --params THIS_FILE. Missing keys keep the",
             "# plant defaults; parameters found not identifiable are omitted (see below)."]
    for name, p in result.parameters.items():
        if p.identifiable and math.isfinite(p.value):
            if p.fixed:
                note = "fixed, not identified"
            else:
                note = f"95 % [{p.ci95[0]:.6g}, {p.ci95[1]:.6g}]"
            lines.append(f"{name} = {float(p.value)!r}  # {p.unit}, {note}")
        else:
            lines.append(f"# {name} omitted: not identifiable: {p.reason}")
    if result.model_selection.get("chosen") == "stribeck" and "w_s" not in result.parameters:
        lines.append(f"w_s = {result.geometry.w_s!r}  # rad/s, Stribeck speed (profiled)")
    return "\n".join(lines) + "\n"


def format_table(result: IdentResult) -> str:
    """A text table: name, value, 95 % interval, unit, identifiable (reason).

    Parameters
    ----------
    result : IdentResult
        What :func:`identify` returned.

    Returns
    -------
    str
        The table, then the validation fit and the notes, one per line.
    """
    rows = [f"{'parameter':<9} {'value':>12} {'95 % interval':>27}  {'unit':<10} identifiable"]
    for name, p in result.parameters.items():
        lo, hi = p.ci95
        ci = "" if lo is None or hi is None else f"[{lo:.6g}, {hi:.6g}]"
        verdict = "yes" if p.identifiable else "no"
        if p.fixed:
            verdict = "fixed"
        elif p.reason:
            verdict += f" ({p.reason})"
        rows.append(f"{name:<9} {p.value:>12.6g} {ci:>27}  {p.unit:<10} {verdict}")
    sel = result.model_selection
    if sel:
        bics = ", ".join(f"{n} {m['bic']:.1f}" for n, m in sel["models"].items())
        how = ("forced" if sel["forced"] else
               "stribeck had the least BIC, see the note" if "fallback" in sel else "least BIC")
        rows.append(f"friction model: {sel['chosen']} ({how}; BIC {bics})")
    if result.validation is not None:
        fits = ", ".join(f"{k} {v:.1f}" for k, v in result.validation.nrmse.items())
        rows.append(f"validation ({result.validation_note}), NRMSE fit %: {fits}")
    else:
        rows.append(f"validation: {result.validation_note}")
    diag = result.diagnostics
    if diag is not None:
        rows.append(f"residuals (input hold {result.input_hold}, {diag.samples} samples, "
                    f"lags <= {diag.lags[-1]}): {'output':<7} {'whiteness p':>11} "
                    f"{'max |xcorr|':>11} {'limit':>6} {'fit %':>9}")
        for name, p in diag.whiteness_p.items():
            judged = "" if diag.judged[name] else "  (below resolution, not judged)"
            rows.append(f"  {name:<7} {p:>11.3g} {diag.cross_correlation_max[name]:>11.3f} "
                        f"{diag.cross_limit[name]:>6.3f} {diag.fit_percent[name]:>9.4f}"
                        f"{judged}")
        verdict = "yes" if diag.adequate else "NO: " + "; ".join(diag.findings)
        rows.append(f"model adequate (whiteness p >= {diag.p_limit:.2g}, |xcorr| <= limit): "
                    f"{verdict}")
    rows += [f"note: {n}" for n in result.notes]
    return "\n".join(rows)
