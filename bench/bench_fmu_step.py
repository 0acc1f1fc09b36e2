"""Cost of one co-simulation step of the plant FMU through fmpy.fmi2.FMU2Slave.

One iteration = setReal of the 7 inputs + doStep (T = 0.1 s, h_max = 1 ms, i.e. 100 RK4
sub-steps, docs/design.md §3) + getReal of the 14 outputs, timed with perf_counter_ns.
Two ways of calling are measured:

* ``api``: FMU2Slave.setReal / doStep / getReal (fmpy builds ctypes arrays on every call);
* ``raw``: FMU2Slave.fmi2SetReal / fmi2DoStep / fmi2GetReal on preallocated ctypes arrays,
  the cheapest a Python master can do;
* ``doStep``: the doStep call alone (the C integration plus one ctypes call).

Usage: python bench/bench_fmu_step.py [--steps 2000] [--warmup 200] [--h-max 0.001]
"""

from __future__ import annotations

import argparse
import ctypes
import math
import tempfile
import time

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from plant_fmu.build import build_fmu
from plant_fmu.instance import INPUTS, OUTPUTS

T = 0.1


def _inputs(k: int) -> list[float]:
    """Torques within 2 N m that keep the robot moving, small disturbances."""
    t = k * T
    return [1.5 * math.sin(0.3 * t + i) for i in range(4)] + [0.02, -0.01, 0.005]


def _stats(ns: list[int]) -> tuple[float, float]:
    us = np.asarray(ns, dtype=float) / 1e3
    return float(np.median(us)), float(np.percentile(us, 95))


def run(steps: int, warmup: int, h_max: float) -> dict[str, tuple[float, float]]:
    """Time the three variants; returns {variant: (median_us, p95_us)}."""
    path = build_fmu()
    md = read_model_description(str(path))
    vr = {v.name: v.valueReference for v in md.modelVariables}
    results: dict[str, tuple[float, float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        unzip = extract(str(path), tmp)
        for variant in ("api", "raw", "doStep"):
            fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier="MWMR",
                            instanceName=f"bench-{variant}")
            fmu.instantiate()
            fmu.setupExperiment(startTime=0.0)
            fmu.enterInitializationMode()
            fmu.setReal([vr["h_max"], vr["vx0"]], [h_max, 0.2])
            fmu.exitInitializationMode()
            ivr, ovr = [vr[n] for n in INPUTS], [vr[n] for n in OUTPUTS]
            c_ivr = (ctypes.c_uint * len(ivr))(*ivr)
            c_ovr = (ctypes.c_uint * len(ovr))(*ovr)
            c_in = (ctypes.c_double * len(ivr))()
            c_out = (ctypes.c_double * len(ovr))()
            comp = fmu.component
            t = 0.0
            samples: list[int] = []
            for k in range(warmup + steps):
                u = _inputs(k)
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
            fmu.terminate()
            fmu.freeInstance()
            results[variant] = _stats(samples)
    return results


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--warmup", type=int, default=200)
    ap.add_argument("--h-max", type=float, default=1e-3)
    args = ap.parse_args()
    res = run(args.steps, args.warmup, args.h_max)
    substeps = math.ceil(T / args.h_max * (1 - 1e-12))
    print(f"plant FMU step: T = {T} s, h_max = {args.h_max} s ({substeps} RK4 sub-steps), "
          f"{args.steps} iterations after {args.warmup} warm-up")
    labels = {"api": "setReal+doStep+getReal (FMU2Slave API)",
              "raw": "setReal+doStep+getReal (preallocated ctypes)",
              "doStep": "doStep alone"}
    for key, (med, p95) in res.items():
        print(f"  {labels[key]:<46} median {med:7.1f} us   p95 {p95:7.1f} us")
    print("  target: median <= 50 us (FMU2Slave API)")


if __name__ == "__main__":
    main()
