"""The one-time tuning of the SMO for noisy poses (the ``smo-tuned`` row of mwmr estimators).

Logs one HETMPC run of the paper's lemniscate with 1 mm / 0.002 rad pose noise and 4096-count
encoders, replays the SMO on it for linearized rates K1 K2 in {0.5, 1, 2, 5, 10, 25} /s
(K1 = 5, K2 = rate / 5, K3 negligible) and prints the estimate RMSE after 5 s.
Usage: python bench/tune_smo.py
"""

from __future__ import annotations

import numpy as np

from controller.observers import build_observer
from mwmr.estimators import COMPONENTS, case_scenario, estimate_stats, replay
from mwmr.master import run_scenario
from scenarios.loader import load_scenario, scenario_path


def main() -> None:
    base = load_scenario(scenario_path("lemniscate"), ["sensors.encoder_counts=4096"])
    scenario = case_scenario(base, "1mm", "paper")
    log = run_scenario(scenario, "hetmpc", progress=False).log
    times = log["time"].to_numpy()
    truth = log[list(COMPONENTS)].to_numpy()
    params = scenario.controller_model()
    print(f"{'K1 K2 [1/s]':>12}" + "".join(f"{c + ' RMSE':>12}" for c in COMPONENTS))
    for rate in (0.5, 1.0, 2.0, 5.0, 10.0, 25.0):
        sc = scenario.with_overrides(**{"observer.smo.k1": 5.0, "observer.smo.k2": rate / 5.0,
                                        "observer.smo.k3": 1e-9})
        observer = build_observer("smo", params, sc.observer, sc.sensors.pose_noise)
        est, _ = replay(observer, log, sc.simulation.step)
        stats = estimate_stats(times, est, truth)
        print(f"{rate:>12g}" + "".join(f"{stats[c]['rmse']:>12.4f}" for c in COMPONENTS))
    print("mean |f|:", np.abs(truth).mean(axis=0).round(3))


if __name__ == "__main__":
    main()
