"""Benchmark of ``mwmr identify`` at scale (docs/design.md §6.10): a 1e6-row log.

Run by hand: ``python bench/bench_identify_scale.py [--long LOG.csv] [--keep DIR]``.

Both logs are ``scenarios/excitation.toml`` played open loop on the plant FMU at 100 Hz
(the 1e6-row one with ``simulation.duration = 10000``, co-simulated by the master, some
5-8 minutes, not timed; ``--long`` reuses one, ``--keep DIR`` keeps the generated one).
Each is identified by ``mwmr identify --quiet`` in its own process, and that process' wall
time, CPU time (user + system) and peak resident memory (``os.wait4``) are printed beside
the targets of issue 14 (1e6 rows in at most 60 s and 1 GB), the 6000-row log (60 s) as the
anchor of the same run, with the stage timings of the JSON report (``--reports DIR`` keeps
the reports, ``DIR/fit_short`` and ``DIR/fit_long``, to compare runs).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from mwmr.master import run_scenario
from scenarios import SCENARIO_DIR, load_scenario

TARGET_S = 60.0
TARGET_MIB = 1024.0
LONG_SECONDS = 10_000.0


def make_log(seconds: float, out: Path) -> Path:
    """The excitation log of ``seconds`` at 100 Hz in ``out`` (co-simulated, not timed)."""
    scenario = load_scenario(SCENARIO_DIR / "excitation.toml",
                             [f"simulation.duration={seconds}"])
    run_scenario(scenario, "open-loop", out, progress=False)
    return out / "log.csv"


def identify(log: Path, out: Path) -> tuple[float, float, float, dict]:
    """Wall time [s], CPU time (user + system) [s], peak RSS [MiB] and the JSON report of
    ``mwmr identify`` on ``log``."""
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "mwmr.cli", "identify", str(log),
                             "--out", str(out / "fit.json"), "--quiet"],
                            stdout=subprocess.DEVNULL)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"mwmr identify {log} failed")
    return (wall, usage.ru_utime + usage.ru_stime, usage.ru_maxrss / 1024.0,
            json.loads((out / "fit.json").read_text()))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--long", type=Path, help="an existing 1e6-row excitation log")
    ap.add_argument("--keep", type=Path, help="folder to keep the generated long log in")
    ap.add_argument("--reports", type=Path, help="folder to keep the identify reports in")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        short = make_log(60.0, tmp / "short")
        if args.long:
            long_log = args.long
        else:
            t0 = time.perf_counter()
            long_log = make_log(LONG_SECONDS, args.keep or tmp / "long")
            print(f"co-simulated {LONG_SECONDS:g} s in {time.perf_counter() - t0:.0f} s "
                  "(not timed)")
        rows = {}
        for name, log in (("short", short), ("long", long_log)):
            out = (args.reports or tmp) / f"fit_{name}"
            out.mkdir(parents=True)
            rows[name] = (sum(1 for _ in log.open()) - 1, *identify(log, out))
    print(f"{'log':<6} {'rows':>8} {'wall s':>8} {'CPU s':>8} {'peak MiB':>9}  stages [s]")
    for name, (n, wall, cpu, rss, doc) in rows.items():
        fit = doc["validation"]["fit"]
        oe = fit.get("output_error", {})
        stages = ", ".join(f"{k.removesuffix('_s')} {v:.1f}" for k, v in
                           fit["timings_s"].items())
        sel = doc.get("model_selection", {})
        print(f"{name:<6} {n:>8} {wall:>8.1f} {cpu:>8.1f} {rss:>9.0f}  {stages}; output error on "
              f"{oe.get('segments')} of {oe.get('segments_available')} segments; friction "
              f"model {sel.get('chosen')}"
              + (f" ({sel['fallback']}: not the BIC's stribeck)" if "fallback" in sel else ""))
    n, wall, cpu, rss, _ = rows["long"]
    ok = wall <= TARGET_S and rss <= TARGET_MIB
    print(f"target for 1e6 rows: <= {TARGET_S:g} s and <= {TARGET_MIB:g} MiB: "
          f"{'met' if ok else 'NOT met'} ({wall:.1f} s wall, {cpu:.1f} s CPU, {rss:.0f} MiB; "
          f"ratio to the 6000-row log {wall / rows['short'][1]:.1f}x in time for "
          f"{n / rows['short'][0]:.0f}x the rows)")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
