"""Benchmark of ``mwmr identify`` (docs/design.md §6) on a 60 s, 100 Hz excitation log.

Run by hand: ``python bench/bench_identify.py [--noise] [--seconds 60] [--tracemalloc]``.
Prints the wall time of each stage (reading the log, linear regression, output error,
validation), the process' peak resident memory (``resource.getrusage``) and the accuracy
against the parameters the log was simulated with. ``--tracemalloc`` adds a second, untimed
run under tracemalloc for the peak Python heap (tracemalloc slows the many small numpy
allocations of the RK4 loop about threefold, so it is not used for the timings). The log
is co-simulated with the plant FMU from ``scenarios/excitation.toml`` played open loop (not
timed). Target: the whole fit under 30 s.
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path

import pandas as pd

from identification.data import load_log
from identification.identify import format_table, identify_data
from identification.regression import PARAM_NAMES, default_values
from mwmr.master import run_scenario
from plant_fmu.reference import RobotParams
from scenarios import SCENARIO_DIR, load_scenario

TRUE = RobotParams(m=23.0, Jz=1.9, Jw=0.004, D_theta=0.03, fc=(0.08, 0.13, 0.10, 0.12))


def make_log(seconds: float, step: float, noise: bool) -> pd.DataFrame:
    """The excitation experiment on the TRUE robot, co-simulated with the real FMU by the
    master (open loop), optionally with noisy sensors; the log as ``mwmr run`` writes it."""
    overrides = [f"simulation.duration={seconds}", f"simulation.step={step}"]
    overrides += [f"plant.{k}={v}" for k, v in TRUE.values().items()
                  if k in PARAM_NAMES]
    if noise:
        overrides += ["sensors.pose_noise=[0.001, 0.001, 0.002]", "sensors.encoder_counts=4096"]
    scenario = load_scenario(SCENARIO_DIR / "excitation.toml", overrides)
    return run_scenario(scenario, "open-loop", progress=False).log


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--step", type=float, default=0.01)
    ap.add_argument("--noise", action="store_true", help="1 mm / 2 mrad pose noise and "
                    "4096-count encoders")
    ap.add_argument("--tracemalloc", action="store_true", help="also measure the peak "
                    "Python heap (separate run)")
    args = ap.parse_args(argv)
    t0 = time.perf_counter()
    frame = make_log(args.seconds, args.step, args.noise)
    print(f"co-simulated {args.seconds:g} s at {1 / args.step:g} Hz ({len(frame)} rows) in "
          f"{time.perf_counter() - t0:.1f} s (not part of the fit)")
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "log.csv"
        frame.to_csv(path, index=False, float_format="%.12g")
        rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
        t0 = time.perf_counter()
        data = load_log(path)
        t_load = time.perf_counter() - t0
        result = identify_data(data)
        total = time.perf_counter() - t0
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
        peak = None
        if args.tracemalloc:
            tracemalloc.start()
            identify_data(load_log(path))
            _, peak = tracemalloc.get_traced_memory()
            tracemalloc.stop()
    tm = result.timings
    oe = result.output_error
    print(f"load {t_load:.2f} s | linear {tm['linear_s']:.2f} s | output error "
          f"{tm.get('output_error_s', 0.0):.2f} s ({oe.nfev} batched simulations, "
          f"{oe.n_segments} segments x {oe.segment_samples} samples, {oe.n_substeps} RK4 "
          f"substeps/sample) | validation {tm.get('validation_s', 0.0):.2f} s | total "
          f"{total:.2f} s")
    heap = f", peak Python heap (tracemalloc) {peak / 2**20:.1f} MiB" if peak else ""
    print(f"peak RSS {rss:.0f} MiB (before the fit {rss0:.0f} MiB){heap}")
    truth = default_values(TRUE)
    print(f"{'param':<8} {'true':>9} {'linear':>11} {'err %':>8} {'final':>11} {'err %':>8} "
          f"{'ci half %':>9}")
    for j, name in enumerate(PARAM_NAMES):
        p = result.parameters[name]
        half = (p.ci95[1] - p.ci95[0]) / 2 if p.ci95[0] is not None else float("nan")
        print(f"{name:<8} {truth[j]:>9.5g} {result.linear.values[j]:>11.6g} "
              f"{100 * (result.linear.values[j] / truth[j] - 1):>+8.3f} {p.value:>11.6g} "
              f"{100 * (p.value / truth[j] - 1):>+8.4f} {100 * half / truth[j]:>9.4f}")
    print(format_table(result))
    return 0 if total < 30.0 else 1


if __name__ == "__main__":
    sys.exit(main())
