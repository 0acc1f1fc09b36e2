"""``mwmr montecarlo`` wall time with 1 worker and with 2 Dask workers, in one run.

Usage: python bench/bench_montecarlo.py [--trials 30] [--repeat 1] [--set
controller.solver=DAQP]. Runs the trials of eq. (36) for the six controllers serially
(--workers 1) and on a 2-worker local Dask cluster, checks that the summaries are identical,
and prints both wall times, their ratio (issue 11's target: >= 1.8, and <= 60 s on 2 workers)
and the peak resident memory of this process and of its children (the Dask workers). With
``--repeat N`` the pair runs N times, serial and parallel alternating, and each pair's ratio
is printed with their median: this host's speed drifts within minutes, and a pair run back
to back shares the drift.
"""

from __future__ import annotations

import argparse
import resource
import statistics
import tempfile
import time
from pathlib import Path

from mwmr.montecarlo import montecarlo
from scenarios.loader import load_scenario, scenario_path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--trials", type=int, default=30)
    ap.add_argument("--repeat", type=int, default=1, help="pairs of runs, alternating")
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="scenario override, e.g. controller.solver=DAQP")
    args = ap.parse_args()
    scenario = load_scenario(scenario_path("lemniscate"), args.set)
    pairs, summaries = [], []
    print(f"{args.trials} trials x 6 controllers {' '.join(args.set)}")
    with tempfile.TemporaryDirectory() as tmp:
        for k in range(args.repeat):
            walls = {}
            for workers in (1, 2):
                t0 = time.perf_counter()
                summaries.append(montecarlo(scenario, Path(tmp) / f"{k}w{workers}",
                                            trials=args.trials, workers=workers,
                                            progress=False))
                walls[workers] = time.perf_counter() - t0
            pairs.append(walls)
            print(f"pair {k + 1}: 1 worker {walls[1]:.1f} s, 2 workers {walls[2]:.1f} s, "
                  f"speed-up {walls[1] / walls[2]:.2f}x", flush=True)
    self_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    child_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    ratios = [w[1] / w[2] for w in pairs]
    print(f"1 worker : median {statistics.median(w[1] for w in pairs):.1f} s")
    print(f"2 workers: median {statistics.median(w[2] for w in pairs):.1f} s   speed-up "
          f"median {statistics.median(ratios):.2f}x (pairs {min(ratios):.2f}-{max(ratios):.2f}x)")
    print(f"identical summaries: {all(s == summaries[0] for s in summaries)}")
    print(f"peak RSS: master {self_mb:.0f} MB, largest worker {child_mb:.0f} MB")


if __name__ == "__main__":
    main()
