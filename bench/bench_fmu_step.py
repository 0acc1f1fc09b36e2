"""Cost of one co-simulation step of the plant FMU through fmpy.fmi2.FMU2Slave.

One iteration = setReal of the 7 inputs + doStep (T = 0.1 s) + getReal of the 14 outputs,
timed with perf_counter_ns. Three ways of calling are measured:

* ``api``: FMU2Slave.setReal / doStep / getReal (fmpy builds ctypes arrays on every call);
* ``raw``: FMU2Slave.fmi2SetReal / fmi2DoStep / fmi2GetReal on preallocated ctypes arrays,
  the cheapest a Python master can do;
* ``doStep``: the doStep call alone (the C integration plus one ctypes call).

Each is measured for the FMU's default integrator (Dormand-Prince 5(4) with step-size
control, switching to a Rosenbrock method while the friction is stiff, docs/design.md §3.3)
and, in the same run, for the anchor: the former fixed-step RK4 with h_max = 1 ms
(``rel_tol = 0``). Two motions: ``moving`` (torques within 2 N m that keep the robot moving,
wheels reversing now and then) and ``creeping`` (0.05 N m on every wheel, below Coulomb
friction: the wheels sit in the stiff zone of tanh(w / w_eps), where an explicit integrator is
held to its stability limit). A further run of each with logging on reads what doStep reports
under logEvents: steps (Rosenbrock ones among them), rejected steps, right-hand-side
evaluations and Jacobians per doStep.

Usage: python bench/bench_fmu_step.py [--steps 2000] [--warmup 200]
"""

from __future__ import annotations

import argparse
import ctypes
import math
import tempfile
import time
from collections.abc import Callable

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from plant_fmu.build import build_fmu
from plant_fmu.instance import DOSTEP_COUNTS, INPUTS, OUTPUTS, recording_callbacks
from plant_fmu.reference import PARAMETER

T = 0.1
TARGET_US = 20.0
#: integrator settings: the default and the anchor (fixed-step RK4, the FMU before rel_tol)
SETTINGS = {
    "default": {},
    "RK4 1 ms": {"rel_tol": 0.0, "h_max": 1e-3},
}


def moving(k: int) -> list[float]:
    """Torques within 2 N m that keep the robot moving, small disturbances."""
    t = k * T
    return [1.5 * math.sin(0.3 * t + i) for i in range(4)] + [0.02, -0.01, 0.005]


def creeping(_k: int) -> list[float]:
    """0.05 N m per wheel, below every wheel's Coulomb torque: the wheels barely turn."""
    return [0.05] * 4 + [0.0] * 3


MOTIONS: dict[str, Callable[[int], list[float]]] = {"moving": moving, "creeping": creeping}


def _stats(ns: list[int]) -> tuple[float, float]:
    us = np.asarray(ns, dtype=float) / 1e3
    return float(np.median(us)), float(np.percentile(us, 95))


def _time(fmu: FMU2Slave, vr: dict[str, int], variant: str, inputs: Callable[[int], list[float]],
          steps: int, warmup: int) -> list[int]:
    ivr, ovr = [vr[n] for n in INPUTS], [vr[n] for n in OUTPUTS]
    c_ivr = (ctypes.c_uint * len(ivr))(*ivr)
    c_ovr = (ctypes.c_uint * len(ovr))(*ovr)
    c_in = (ctypes.c_double * len(ivr))()
    c_out = (ctypes.c_double * len(ovr))()
    comp = fmu.component
    t = 0.0
    samples: list[int] = []
    for k in range(warmup + steps):
        u = inputs(k)
        if variant == "api":
            t0 = time.perf_counter_ns()
            fmu.setReal(ivr, u)
            fmu.doStep(t, T)
            fmu.getReal(ovr)
            dt = time.perf_counter_ns() - t0
        elif variant == "raw":
            t0 = time.perf_counter_ns()
            c_in[:] = u
            fmu.fmi2SetReal(comp, c_ivr, len(ivr), c_in)
            fmu.fmi2DoStep(comp, t, T, 1)
            fmu.fmi2GetReal(comp, c_ovr, len(ovr), c_out)
            dt = time.perf_counter_ns() - t0
        else:
            c_in[:] = u
            fmu.fmi2SetReal(comp, c_ivr, len(ivr), c_in)
            t0 = time.perf_counter_ns()
            fmu.fmi2DoStep(comp, t, T, 1)
            dt = time.perf_counter_ns() - t0
            fmu.fmi2GetReal(comp, c_ovr, len(ovr), c_out)
        t += T
        if k >= warmup:
            samples.append(dt)
    return samples


def _instance(md, unzip: str, motion: str, params: dict[str, float], vr: dict[str, int],
              messages: list | None = None) -> FMU2Slave:
    """An initialized instance; with ``messages``, logging doStep's counts into it."""
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier="MWMR",
                    instanceName="bench")
    if messages is None:
        fmu.instantiate()
    else:
        fmu.callbacks = recording_callbacks(messages)   # kept alive with the instance
        fmu.instantiate(callbacks=fmu.callbacks, loggingOn=True)
        fmu.setDebugLogging(True, ["logEvents"])
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    start = {"vx0": 0.2 if motion == "moving" else 0.0, **params}
    fmu.setReal([vr[n] for n in start], list(start.values()))
    fmu.exitInitializationMode()
    return fmu


def _counts(messages: list[tuple[int, str, str]]) -> np.ndarray:
    """(n_doSteps, 5): accepted, Rosenbrock, rejected, evaluations, Jacobians per doStep."""
    rows = [m.groups()[:5] for _s, _c, text in messages
            if (m := DOSTEP_COUNTS.search(text))]
    return np.array(rows, dtype=float)


def run(steps: int, warmup: int) -> tuple[dict, dict]:
    """Time every (motion, setting, variant) and count the work per doStep.

    Returns
    -------
    times : dict
        ``{(motion, setting, variant): (median_us, p95_us)}``.
    counts : dict
        ``{(motion, setting): (mean, median)}``, each an array of (steps, Rosenbrock steps,
        rejected, evaluations, Jacobians) per doStep after the warm-up.
    """
    path = build_fmu()
    md = read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    times: dict[tuple[str, str, str], tuple[float, float]] = {}
    counts: dict[tuple[str, str], tuple[np.ndarray, np.ndarray]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        unzip = extract(str(path), tmp)
        for motion, inputs in MOTIONS.items():
            for variant in ("api", "raw", "doStep"):
                for setting, params in SETTINGS.items():
                    fmu = _instance(md, unzip, motion, params, vr)
                    samples = _time(fmu, vr, variant, inputs, steps, warmup)
                    fmu.terminate()
                    fmu.freeInstance()
                    times[motion, setting, variant] = _stats(samples)
            for setting, params in SETTINGS.items():
                messages: list[tuple[int, str, str]] = []
                fmu = _instance(md, unzip, motion, params, vr, messages)
                _time(fmu, vr, "raw", inputs, steps, warmup)
                fmu.terminate()
                fmu.freeInstance()
                c = _counts(messages)[warmup:]
                c[:, 0] += c[:, 2]   # steps tried: accepted and rejected
                counts[motion, setting] = (c.mean(axis=0), np.median(c, axis=0))
    return times, counts


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--warmup", type=int, default=200)
    args = ap.parse_args()
    res, counts = run(args.steps, args.warmup)
    print(f"plant FMU step: T = {T} s, {args.steps} iterations after {args.warmup} warm-up; "
          f"default: Dormand-Prince 5(4) / Rosenbrock ROS4 where stiff, rel_tol = "
          f"{PARAMETER['rel_tol'].default:g}, h_max = {PARAMETER['h_max'].default:g} s; "
          f"anchor: RK4 1 ms (rel_tol = 0)")
    labels = {"api": "setReal+doStep+getReal (FMU2Slave API)",
              "raw": "setReal+doStep+getReal (preallocated ctypes)",
              "doStep": "doStep alone"}
    for motion in MOTIONS:
        print(f"  {motion}:")
        for key, label in labels.items():
            cells = "   ".join(
                f"{setting} median {res[motion, setting, key][0]:6.1f} us "
                f"p95 {res[motion, setting, key][1]:6.1f} us" for setting in SETTINGS)
            print(f"    {label:<46} {cells}")
        ratio = res[motion, "RK4 1 ms", "api"][0] / res[motion, "default", "api"][0]
        print(f"    anchor / default (API median): {ratio:.2f}x")
        for setting in SETTINGS:
            mean, med = counts[motion, setting]
            print(f"    per doStep, {setting:<8} mean (median): steps tried {mean[0]:6.1f} "
                  f"({med[0]:g}), Rosenbrock {mean[1]:5.1f} ({med[1]:g}), rejected {mean[2]:4.1f} "
                  f"({med[2]:g}), evaluations {mean[3]:6.1f} ({med[3]:g}), Jacobians "
                  f"{mean[4]:5.1f} ({med[4]:g})")
    print(f"  target: median <= {TARGET_US:g} us (FMU2Slave API, default settings)")


if __name__ == "__main__":
    main()
