"""Event triggering past the forced-solve floor: solves, tracking and controller CPU.

Runs on the paper lemniscate (160 s) in one process: periodic MPC, SMO-HETMPC as in the
paper (intervals at most Np = 5), and SMO-HETMPC with the terminal-LQR continuation up to
``--max-interval`` steps; prints each beside the goal (<= 80 solves, IAE x / y <= 1.1 /
0.75, controller CPU <= 10 % of periodic MPC's). With ``--pareto N`` it also times
``mwmr pareto`` at N points per axis on ``--workers`` workers and prints the fronts' sizes.

    python bench/bench_triggers.py [--max-interval 25] [--pareto 5 --workers 2 --out DIR]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from mwmr.master import run_scenario
from mwmr.pareto import pareto
from scenarios import load_scenario


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="lemniscate")
    parser.add_argument("--max-interval", type=int, default=25)
    parser.add_argument("--pareto", type=int, default=0, metavar="POINTS")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=None, help="pareto output folder")
    args = parser.parse_args()
    base = load_scenario(args.scenario)
    extended = base.with_overrides(**{"trigger.max_interval": args.max_interval,
                                      "trigger.continuation": "terminal-lqr"})
    runs = [("mpc", base, "mpc"), ("smo-hetmpc (Np floor)", base, "smo-hetmpc"),
            (f"smo-hetmpc + lqr, max {args.max_interval}", extended, "smo-hetmpc")]
    print(f"{args.scenario}, 160 s: solves, IAE x / y, controller CPU (one process)")
    results = {}
    for label, scenario, name in runs:
        m = run_scenario(scenario, name, progress=False).metrics
        results[label] = m
        print(f"  {label:<28} {m['triggers']:>5} solves  IAE {m['iae']['x']:.3f} / "
              f"{m['iae']['y']:.3f}  CPU {m['controller_cpu_s']:.3f} s (solves "
              f"{m['solve_cpu_s']:.3f}, observer {m['observer_cpu_s']:.3f})  mean interval "
              f"{m['mean_interval_steps']:.1f} steps")
    mpc_cpu = results["mpc"]["controller_cpu_s"]
    ext = results[runs[-1][0]]
    print(f"goal: <= 80 solves -> {ext['triggers']}; IAE <= 1.1 / 0.75 -> "
          f"{ext['iae']['x']:.3f} / {ext['iae']['y']:.3f}; CPU <= 10 % of MPC's -> "
          f"{100 * ext['controller_cpu_s'] / mpc_cpu:.1f} %")
    if args.pareto:
        out = args.out or Path(tempfile.mkdtemp(prefix="mwmr-pareto-"))
        t0 = time.perf_counter()
        summary = pareto(base, out, points=args.pareto, workers=args.workers, progress=True)
        wall = time.perf_counter() - t0
        sizes = {k: len(v) for k, v in summary["fronts"].items()}
        print(f"mwmr pareto {args.scenario}, {args.pareto} points, {args.workers} workers: "
              f"{summary['runs']} runs in {wall:.0f} s ({summary['failed_runs']} failed); "
              f"front sizes {sizes}; files in {out}")


if __name__ == "__main__":
    main()
