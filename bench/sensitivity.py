"""Sensitivity of triggers and tracking to the trigger thresholds and the norm.

Runs the paper's lemniscate for each setting (in parallel on a local Dask cluster) and
prints triggers and IAE. Usage: python bench/sensitivity.py [--workers 2] [--duration 160]
"""

from __future__ import annotations

import argparse

from mwmr.parallel import Job, run_many
from scenarios.loader import load_scenario, scenario_path

SWEEPS = {
    "etmpc_epsilon": ("trigger.etmpc.epsilon", [0.02, 0.01, 0.005, 0.002],
                      ["mpc", "etmpc", "eso-etmpc"]),
    "epsilon": ("trigger.hetmpc.epsilon", [0.1, 0.05, 0.02, 0.01], ["hetmpc", "smo-hetmpc"]),
    "sigma": ("trigger.hetmpc.sigma", [0.01, 0.005, 0.002, 0.001], ["hetmpc", "smo-hetmpc"]),
    "norm": ("trigger.norm", [1, 2, "inf"], ["etmpc", "hetmpc", "smo-hetmpc"]),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--duration", type=float, default=160.0)
    ap.add_argument("--only", choices=list(SWEEPS))
    args = ap.parse_args()
    base = load_scenario(scenario_path("lemniscate"),
                         [f"simulation.duration={args.duration}"])
    for name, (key, values, controllers) in SWEEPS.items():
        if args.only and name != args.only:
            continue
        cases = [(v, c) for v in values for c in controllers]
        jobs = [Job(base.with_overrides(**{key: v}), c) for v, c in cases]
        results = run_many(jobs, workers=args.workers, progress=False)
        print(f"\n{key}")
        print(f"{'value':>8} {'controller':<12}{'triggers':>9}{'IAE x':>8}{'IAE y':>8}"
              f"{'IAE phi':>8}")
        for (v, c), r in zip(cases, results, strict=True):
            m = r["metrics"]
            print(f"{v!s:>8} {c:<12}{m['triggers']:>9d}{m['iae']['x']:>8.3f}"
                  f"{m['iae']['y']:>8.3f}{m['iae']['phi']:>8.3f}")


if __name__ == "__main__":
    main()
