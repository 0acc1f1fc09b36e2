"""Coverage of the 95 % intervals of ``mwmr identify`` over noise seeds (docs/design.md §6.6).

Run by hand: ``python bench/bench_coverage.py [--seeds 40] [--jobs 2] [--cases ...]``
(``--rows FILE`` saves the rows as they come, ``--tally FILE...`` prints saved ones).
For each case and seed a 60 s, 100 Hz excitation log (``scenarios/excitation.toml``) with
1 mm / 0.002 rad pose noise and 4096-count encoders is identified; printed per case and
parameter: how often ``ci95`` and ``ci95_nominal`` contain the truth, the mean relative
error, and how often the residual analysis found the model adequate. Targets: ``fmu`` and
``continuous-cubic`` 85-100 % per parameter; the mild mismatches ``continuous-zoh`` and
``jitter`` >= 80 % per parameter, or the verdict flags the model inadequate;
``stribeck-coulomb`` likewise.

Cases:

* ``fmu``: the real FMU co-simulated by the master (robot TRUE, held torques, fitted with
  ``zoh``); per seed the sensor seed and a small random start velocity (|v| <= 2 cm/s,
  so the encoder quantization falls differently; it is a nuisance the fit eliminates);
* ``continuous-zoh`` / ``continuous-foh`` / ``continuous-cubic``: an independent simulator,
  :func:`plant_fmu.reference.simulate_continuous` (DOP853 on the reference equations),
  of robot OTHER driven by the excitation as a continuous torque (a cubic spline through
  its 1 ms samples), logged at 100 Hz and fitted with ``zoh`` (a mild mismatch), ``foh``
  (linear interpolation misses the torque's curvature, docs/design.md §6.1) or ``cubic``
  (target as ``fmu``); per seed the pose noise and a random encoder zero;
* ``jitter``: robot OTHER with held torques whose sampling instants jitter: row k is
  measured, and its torque applied, at ``t_k + d_k`` with ``d_k`` uniform in +-2 ms, but
  logged at ``t_k`` (:func:`plant_fmu.reference.simulate` at the true instants); fitted
  with ``zoh``;
* ``stribeck-coulomb`` / ``stribeck-ladder``: the FMU as in ``fmu`` on robot STRIBECK (TRUE
  plus a mild Stribeck term, fs = 0.04 N m, w_s = 0.3 rad/s), fitted with ``zoh`` and the
  friction model forced to ``coulomb`` (the model without Stribeck: a mild mismatch) or
  chosen by the ladder (which should pick ``stribeck``; its ``fs`` and ``w_s``, refined by
  output error, are tallied too).
  Mild: fs is a third of the mean Coulomb torque but acts only near rest; along the
  noise-free 60 s run the Stribeck torque has an RMS of 0.008 N m, 2 % of the RMS wheel
  torque (0.43 N m), as the wheels are slower than w_s in 8 % of the samples (printed by
  the run, :func:`stribeck_share`).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
from scipy.interpolate import CubicSpline

from identification.data import IdentData, load_log
from identification.identify import identify_data
from identification.regression import PARAM_NAMES, default_values
from mwmr.master import run_scenario
from plant_fmu.reference import RobotParams, simulate, simulate_continuous
from scenarios import SCENARIO_DIR, load_scenario

TRUE = RobotParams(m=23.0, Jz=1.9, Jw=0.004, D_theta=0.03, fc=(0.08, 0.13, 0.10, 0.12))
OTHER = RobotParams(m=31.0, Jz=2.6, Jw=0.006, D_theta=0.045, fc=(0.11, 0.09, 0.14, 0.10))
POSE_NOISE = np.array([1e-3, 1e-3, 2e-3])
COUNTS = 4096
STEP = 0.01
JITTER = 2e-3
STRIBECK = TRUE.with_values({"fs": 0.04, "w_s": 0.3})
CASES = ("fmu", "continuous-zoh", "continuous-foh", "continuous-cubic", "jitter",
         "stribeck-coulomb", "stribeck-ladder")
MISMATCHES = ("continuous-zoh", "jitter", "stribeck-coulomb")
"""The mild mismatches: coverage >= 80 % per parameter, or the verdict flags the model."""


def excitation(t: np.ndarray) -> np.ndarray:
    """The torques of scenarios/excitation.toml at ``t`` (N, 4) [N m]."""
    exc = load_scenario(SCENARIO_DIR / "excitation.toml").excitation
    return np.column_stack([exc.tau1(t), exc.tau2(t), exc.tau3(t), exc.tau4(t)])


def sensed(times: np.ndarray, tau: np.ndarray, states: np.ndarray, seed: int,
           label: str) -> IdentData:
    """The log a 4096-count encoder (random zero) and a noisy pose sensor give."""
    rng = np.random.default_rng(seed)
    q = 2 * np.pi / COUNTS
    zero = rng.uniform(0.0, q, 4)
    theta = np.round((states[:, 6:10] + zero) / q) * q - zero
    pose = states[:, 0:3] + rng.standard_normal((len(times), 3)) * POSE_NOISE
    return IdentData(times, tau, theta, pose, STEP, label)


def fmu_data(seed: int, seconds: float, robot: RobotParams = TRUE) -> IdentData:
    """The excitation co-simulated with the FMU on ``robot``, noisy sensors (module
    docstring)."""
    rng = np.random.default_rng(1000 + seed)
    vx0, vy0 = rng.uniform(-0.02, 0.02, 2)
    overrides = [f"plant.{k}={v}" for k, v in robot.values().items()
                 if k in (*PARAM_NAMES, "w_s")]
    overrides += [f"simulation.duration={seconds}", f"simulation.seed={seed}",
                  f"plant.vx0={vx0}", f"plant.vy0={vy0}",
                  f"sensors.pose_noise={POSE_NOISE.tolist()}",
                  f"sensors.encoder_counts={COUNTS}"]
    scenario = load_scenario(SCENARIO_DIR / "excitation.toml", overrides)
    with tempfile.TemporaryDirectory() as tmp:
        run_scenario(scenario, "open-loop", Path(tmp), progress=False)
        return load_log(Path(tmp) / "log.csv")


_CONTINUOUS: dict[float, tuple] = {}


def continuous_states(seconds: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Times, sampled torques and states of the continuous-torque run (computed once)."""
    if seconds not in _CONTINUOUS:
        fine = np.arange(0.0, seconds + 1.5e-3, 1e-3)
        torque = CubicSpline(fine, excitation(fine))
        times = np.arange(int(round(seconds / STEP))) * STEP
        _CONTINUOUS[seconds] = (times, torque(times),
                                simulate_continuous(OTHER, times, torque, np.zeros(10)))
    return _CONTINUOUS[seconds]


def jitter_data(seed: int, seconds: float) -> IdentData:
    """Robot OTHER sampled (and driven) at instants jittered by +-2 ms (module docstring)."""
    rng = np.random.default_rng(2000 + seed)
    times = np.arange(int(round(seconds / STEP))) * STEP
    tau = excitation(times)
    actual = times + rng.uniform(-JITTER, JITTER, len(times))
    actual[0] = 0.0
    states = simulate(OTHER, actual, tau[:-1], np.zeros((len(times) - 1, 3)), np.zeros(10),
                      rtol=1e-10, atol=1e-12)
    return sensed(times, tau, states, seed, f"jitter seed {seed}")


def stribeck_share(seconds: float) -> str:
    """How large the Stribeck term of STRIBECK is along the noise-free excitation run."""
    times = np.arange(int(round(seconds / STEP)) + 1) * STEP
    tau = excitation(times)
    states = simulate(STRIBECK, times, tau[:-1], np.zeros((len(times) - 1, 3)), np.zeros(10),
                      rtol=1e-9, atol=1e-11)
    w = np.gradient(states[:, 6:10], times, axis=0)
    term = (STRIBECK.friction.feedforward(w)
            - STRIBECK.with_values({"fs": 0.0}).friction.feedforward(w))
    return (f"Stribeck term along the noise-free run: RMS {np.sqrt(np.mean(term ** 2)):.4f} "
            f"N m (RMS wheel torque {np.sqrt(np.mean(tau ** 2)):.3f} N m); wheels slower than "
            f"w_s = {STRIBECK.w_s:g} rad/s in {100 * np.mean(np.abs(w) < STRIBECK.w_s):.1f} % "
            "of the samples")


def one(case: str, seed: int, seconds: float) -> dict:
    """Identify one log; inside/outside per parameter, errors, verdict, wall time.

    Per parameter ``(in ci95, in ci95_nominal, relative error, fixed)``: a parameter the
    friction model leaves out (or not estimated) has the interval ``(value, value)``
    (``ci95``, also as the nominal one); its relative error is NaN where the truth is 0.
    """
    t0 = time.perf_counter()
    friction = None
    if case == "fmu":
        data, robot, hold = fmu_data(seed, seconds), TRUE, "zoh"
    elif case == "jitter":
        data, robot, hold = jitter_data(seed, seconds), OTHER, "zoh"
    elif case.startswith("stribeck"):
        data, robot, hold = fmu_data(seed, seconds, STRIBECK), STRIBECK, "zoh"
        friction = "coulomb" if case == "stribeck-coulomb" else None
    else:
        data = sensed(*continuous_states(seconds), seed, f"{case} seed {seed}")
        robot, hold = OTHER, case.split("-")[1]
    result = identify_data(data, input_hold=hold, friction=friction)
    truth = {**dict(zip(PARAM_NAMES, default_values(robot), strict=True)), "w_s": robot.w_s}
    selection = result.model_selection
    row = {"case": case, "seed": seed, "adequate": bool(result.diagnostics.adequate),
           "chosen": selection["chosen"],
           "w_s_profiled": float(selection["models"].get("stribeck", {}).get("w_s", np.nan)),
           "wall_s": time.perf_counter() - t0}
    for name, p in result.parameters.items():
        ci = p.ci95 if p.ci95[0] is not None else (p.value, p.value)
        nominal = p.ci95_nominal if p.ci95_nominal[0] is not None else ci
        row[name] = (bool(ci[0] <= truth[name] <= ci[1]),
                     bool(nominal[0] <= truth[name] <= nominal[1]),
                     float(p.value / truth[name] - 1.0) if truth[name] else np.nan, p.fixed)
    return row


def tally(rows: list[dict], cases: list[str]) -> bool:
    """Print the coverage table of each case in ``rows``; True if every target is met."""
    ok = True
    for case in cases:
        sel = [r for r in rows if r["case"] == case]
        if not sel:
            continue
        adequate = np.mean([r["adequate"] for r in sel])
        chosen = {m: sum(r["chosen"] == m for r in sel) for m in {r["chosen"] for r in sel}}
        print(f"\n{case}: {len(sel)} seeds, model adequate in {100 * adequate:.0f} %, friction "
              f"model {chosen}, median wall {np.median([r['wall_s'] for r in sel]):.1f} s")
        if "stribeck" in chosen:
            w_s = np.array([r["w_s_profiled"] for r in sel])
            print(f"  profiled w_s: median {np.median(w_s):.3f} rad/s, range "
                  f"{w_s.min():.3f}..{w_s.max():.3f}")
        print(f"  {'param':<8} {'ci95 %':>7} {'nominal %':>10} {'ci95 if adequate %':>19} "
              f"{'mean err %':>11} {'sd err %':>9} {'fixed':>6}")
        passed = [r for r in sel if r["adequate"]]
        for name in (*PARAM_NAMES, "w_s"):
            if not all(isinstance(r.get(name), (list, tuple)) for r in sel):
                continue     # w_s: only where every seed's Stribeck fit refined it
            inside = 100 * np.mean([r[name][0] for r in sel])
            nominal = 100 * np.mean([r[name][1] for r in sel])
            # the target for a mismatch: covered, or flagged by the verdict
            unflagged = 100 * np.mean([r[name][0] for r in passed]) if passed else np.nan
            err = 100 * np.array([r[name][2] for r in sel], dtype=float)
            fixed = sum(r[name][3] for r in sel)
            mean, sd = ((f"{np.nanmean(err):>+11.4f}", f"{np.nanstd(err):>9.4f}")
                        if np.isfinite(err).any() else (f"{'-':>11}", f"{'-':>9}"))
            print(f"  {name:<8} {inside:>7.0f} {nominal:>10.0f} {unflagged:>19.0f} "
                  f"{mean} {sd} {fixed:>6}")
            if fixed == len(sel):
                continue   # not a parameter of the fitted model (fs without Stribeck)
            if case in ("fmu", "continuous-cubic"):
                ok &= 85.0 <= inside <= 100.0
            elif case in MISMATCHES:
                ok &= inside >= 80.0 or not passed or unflagged >= 80.0
    return ok


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=40)
    ap.add_argument("--first-seed", type=int, default=0,
                    help="seeds first-seed .. first-seed + seeds - 1 (to split a sweep)")
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--jobs", type=int, default=1, help="processes (default 1)")
    ap.add_argument("--cases", nargs="+", choices=CASES, default=list(CASES))
    ap.add_argument("--rows", type=Path,
                    help="append each identification's row to this JSON-lines file")
    ap.add_argument("--tally", type=Path, nargs="+",
                    help="print the tables of saved rows (--rows files) and run nothing")
    args = ap.parse_args(argv)
    if args.tally:
        rows = [json.loads(line) for f in args.tally for line in f.read_text().splitlines()]
        print(f"{len(rows)} saved identifications")
    else:
        work = [(c, s, args.seconds) for c in args.cases
                for s in range(args.first_seed, args.first_seed + args.seeds)]
        t0 = time.perf_counter()
        rows = []
        with ProcessPoolExecutor(args.jobs) as pool:
            for row in pool.map(one, *zip(*work, strict=True)):
                rows.append(row)
                if args.rows:
                    with args.rows.open("a") as f:
                        f.write(json.dumps(row) + "\n")
        print(f"{len(rows)} identifications in {time.perf_counter() - t0:.0f} s "
              f"({args.jobs} process(es))")
    print("coverage = share of seeds whose interval contains the truth (a parameter left "
          "out of the friction model: its fixed value)")
    cases = [c for c in CASES if any(r["case"] == c for r in rows)]
    if any(c.startswith("stribeck") for c in cases):
        print(stribeck_share(args.seconds))
    return 0 if tally(rows, cases) else 1


if __name__ == "__main__":
    sys.exit(main())
