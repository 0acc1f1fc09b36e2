"""End-to-end wall time of the 160 s lemniscate per controller (one process, serial).

Usage: python bench/bench_e2e.py [--repeat 3]. Prints, per controller, the median wall
time over the repeats, the MPC solves and the median per-solve time. Target:
the periodic-MPC lemniscate <= 15 s, median solve <= 5 ms.
"""

from __future__ import annotations

import argparse
import statistics

from controller.names import PAPER_CONTROLLERS
from mwmr.master import run_scenario
from plant_fmu.build import fmu_path
from scenarios.loader import load_scenario, scenario_path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    scenario = load_scenario(scenario_path("lemniscate"))
    fmu = fmu_path()
    print(f"{'controller':<12}{'wall s (median)':>16}{'solves':>8}{'solve ms median':>17}"
          f"{'p95':>7}{'ctrl cpu s':>11}")
    for name in PAPER_CONTROLLERS:
        runs = [run_scenario(scenario, name, progress=False, fmu=fmu).metrics
                for _ in range(args.repeat)]
        wall = statistics.median(m["wall_s"] for m in runs)
        solve = statistics.median(m["mpc_solve_ms"]["median"] for m in runs)
        p95 = statistics.median(m["mpc_solve_ms"]["p95"] for m in runs)
        cpu = statistics.median(m["controller_cpu_s"] for m in runs)
        print(f"{name:<12}{wall:>16.2f}{runs[0]['triggers']:>8d}{solve:>17.2f}{p95:>7.2f}"
              f"{cpu:>11.2f}")


if __name__ == "__main__":
    main()
