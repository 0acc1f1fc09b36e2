"""End-to-end cost of the 160 s lemniscate per controller and MPC solve path (one process).

Usage: python bench/bench_e2e.py [--repeat 3] [--solvers CLARABEL DAQP] [--controllers ...]
[--clarabel-tol 1e-12] [--set controller.discretization=zoh-closed]

Per controller and ``controller.solver`` (CLARABEL, through CVXPY: the reference and anchor;
DAQP: the condensed QP, docs/design.md §4.2a), medians over the repeats of: wall time,
controller CPU (``controller_cpu_s``), the controller's CPU per step without and with a solve
(every ``TrackingController.step`` timed), the master's bookkeeping per step (wall time of
the loop, from the header's write to the last row's, minus the controller and the FMU calls:
sensors, log row, torque delay; not the start-up and the metrics after the loop) and the
median solver time. Goals (issue 11): SMO-HETMPC <= 0.4 s and periodic MPC <= 0.8 s
controller CPU; <= 50 us per step without a solve; a step with a solve <= 3x the solver.

Then the Table 1 check of each fast path against CLARABEL on the same runs: the same trigger
instants and IAE within 1e-6 per axis (the suite checks a shorter horizon,
tests/test_condensed.py).

``obs us`` is the observer's CPU per update (``observer_cpu_s`` over the updates, a mean over
all steps). The master's figure includes the timer's own wrappers around the FMU calls, the
step and the log write (about 1 us). ``--parts`` adds one run per controller and solver with
wall-time wrappers on the parts of a step without a solve (observer update, trigger decision,
friction feed-forward, the rest of the controller step; the sensor model and the log write of
the master) and prints their medians over those steps: where the time goes, at the cost of
~0.3 us per wrapper.
"""

from __future__ import annotations

import argparse
import functools
import statistics
import time

import numpy as np

import controller.compose as compose
import mwmr.master as master
import plant_fmu.instance as instance
from controller.mpc import MPC
from controller.names import PAPER_CONTROLLERS
from mwmr.master import run_scenario
from plant_fmu.build import fmu_path
from scenarios.loader import load_scenario, scenario_path

IAE_TOLERANCE = 1e-6


class StepTimer:
    """Times every controller step (CPU, split by whether it solved), every FMU call (wall)
    and the loop (first to last log write), by wrapping ``TrackingController.step``,
    ``PlantInstance``'s calls and ``RowWriter.write``."""

    def __init__(self) -> None:
        self.idle: list[float] = []
        self.solving: list[float] = []
        self.solver: list[float] = []
        self.controller_wall = 0.0
        self.fmu_wall = 0.0
        self.writes: list[float] = []
        step, outputs, fmu_step = (compose.TrackingController.step,
                                   instance.PlantInstance.outputs, instance.PlantInstance.step)
        write = master.RowWriter.write
        #: the unwrapped step and log write (``parts`` wraps these, not the timer's wrappers)
        self.step, self.write = step, write
        timer = self

        def timed_write(writer, row):
            write(writer, row)
            timer.writes.append(time.perf_counter())

        def timed_step(ctrl, k, meas):
            w0, c0 = time.perf_counter(), time.process_time()
            res = step(ctrl, k, meas)
            cpu = time.process_time() - c0
            timer.controller_wall += time.perf_counter() - w0
            (timer.solving if res.triggered else timer.idle).append(cpu)
            if res.solve_ms is not None:
                timer.solver.append(res.solve_ms * 1e-3)
            return res

        def timed(fn):
            def wrapper(*args, **kwargs):
                w0 = time.perf_counter()
                try:
                    return fn(*args, **kwargs)
                finally:
                    timer.fmu_wall += time.perf_counter() - w0
            return wrapper

        compose.TrackingController.step = timed_step
        instance.PlantInstance.outputs = timed(outputs)
        instance.PlantInstance.step = timed(fmu_step)
        master.RowWriter.write = timed_write

    def reset(self) -> None:
        self.idle.clear()
        self.solving.clear()
        self.solver.clear()
        self.writes.clear()
        self.controller_wall = self.fmu_wall = 0.0

    def loop_wall(self) -> float:
        """Wall time from the header's write to the last row's [s] (steps - 1 steps and a
        row)."""
        return self.writes[-1] - self.writes[0]


def tighten(tol: float) -> None:
    """Every CVXPY solve of the MPC with Clarabel gap and feasibility tolerances ``tol``."""
    init = MPC.__init__

    def tight(self, *args, **kwargs):
        init(self, *args, **kwargs)
        self.problem.solve = functools.partial(self.problem.solve, tol_gap_abs=tol,
                                               tol_gap_rel=tol, tol_feas=tol,
                                               tol_ktratio=100 * tol)

    MPC.__init__ = tight


def median_us(values: list[float]) -> float:
    return float(np.median(values)) * 1e6 if values else float("nan")


def parts(scenario, name: str, fmu, timer: StepTimer) -> dict[str, float]:
    """Median wall time [us] of the parts of the steps without a solve, from one run with
    wrappers (the ``--parts`` table); ``step rest`` is the step minus its timed parts."""
    times: dict[str, list[float]] = {}
    pc = time.perf_counter

    def timed(fn, label):
        acc = times.setdefault(label, [])

        def wrapper(*args, **kwargs):
            t0 = pc()
            result = fn(*args, **kwargs)
            acc.append(pc() - t0)
            return result
        return wrapper

    class Friction:  # the frozen dataclass's feed-forward, timed
        def __init__(self, friction):
            self.feedforward = timed(friction.feedforward, "feed-forward")

    build, measure = master.build_controller, master.Sensors.measure
    step, write = timer.step, timer.write  # the originals, not the timer's wrappers
    installed = compose.TrackingController.step, master.RowWriter.write
    solved: list[bool] = []

    def instrumented(*args, **kwargs):
        ctrl = build(*args, **kwargs)
        if ctrl.observer is not None:
            ctrl.observer.update = timed(ctrl.observer.update, "observer update")
        ctrl.trigger.decide = timed(ctrl.trigger.decide, "trigger")
        ctrl._friction = Friction(ctrl._friction)
        return ctrl

    def timed_step(ctrl, k, meas):
        t0 = pc()
        result = step(ctrl, k, meas)
        times.setdefault("step", []).append(pc() - t0)
        solved.append(result.triggered)
        return result

    master.build_controller = instrumented
    compose.TrackingController.step = timed_step
    master.Sensors.measure = timed(measure, "sensors")
    master.RowWriter.write = timed(write, "log write")
    try:
        run_scenario(scenario, name, progress=False, fmu=fmu)
    finally:
        master.build_controller, master.Sensors.measure = build, measure
        compose.TrackingController.step, master.RowWriter.write = installed
    idle = [k for k, s in enumerate(solved) if not s and k > 0]
    first = {"observer update": 1, "log write": -1}  # no update at k = 0; the header row
    result = {label: median_us([v[k - first.get(label, 0)] for k in idle])
              for label, v in times.items()}
    result["step rest"] = result["step"] - sum(
        result.get(label, 0.0) for label in ("observer update", "trigger", "feed-forward"))
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--solvers", nargs="+", default=["CLARABEL", "DAQP"])
    ap.add_argument("--controllers", nargs="+", default=list(PAPER_CONTROLLERS))
    ap.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE",
                    help="scenario override for every run, e.g. "
                    "controller.discretization=zoh-closed")
    ap.add_argument("--parts", action="store_true",
                    help="also time the parts of a step without a solve (one more run each)")
    ap.add_argument("--clarabel-tol", type=float, default=None,
                    help="solve CLARABEL at this gap and feasibility tolerance instead of its "
                    "defaults (1e-8), e.g. 1e-12: the reference to the rounding level")
    args = ap.parse_args()
    if args.clarabel_tol is not None:
        tighten(args.clarabel_tol)
    fmu = fmu_path()
    timer = StepTimer()
    logs: dict[tuple[str, str], object] = {}
    print(f"{'controller':<12}{'solver':>9}{'wall s':>8}{'ctrl cpu s':>11}{'solves':>7}"
          f"{'idle us':>9}{'obs us':>8}{'solve-step us':>14}{'solver us':>10}{'ratio':>7}"
          f"{'master us':>10}{'idle+master':>12}")
    breakdowns = {}
    for name in args.controllers:
        for solver in args.solvers:
            scenario = load_scenario(scenario_path("lemniscate"),
                                     [*args.set, f"controller.solver={solver}"])
            rows = []
            for _ in range(args.repeat):
                timer.reset()
                result = run_scenario(scenario, name, progress=False, fmu=fmu)
                m = result.metrics
                steps = m["steps"]
                bookkeeping = (timer.loop_wall() - timer.controller_wall
                               - timer.fmu_wall) / steps
                observer = m["observer_cpu_s"] / (steps - 1) * 1e6  # 0 without one
                rows.append((m["wall_s"], m["controller_cpu_s"], median_us(timer.idle),
                             observer, median_us(timer.solving), median_us(timer.solver),
                             bookkeeping * 1e6))
                logs[name, solver] = result.log
            wall, cpu, idle, observer, solving, solver_us, master_us = (
                statistics.median(r[i] for r in rows) for i in range(7))
            print(f"{name:<12}{solver:>9}{wall:>8.2f}{cpu:>11.3f}{m['triggers']:>7d}"
                  f"{idle:>9.0f}{observer:>8.0f}{solving:>14.0f}{solver_us:>10.0f}"
                  f"{solving / solver_us:>7.1f}{master_us:>10.0f}{idle + master_us:>12.0f}")
            if args.parts:
                breakdowns[name, solver] = parts(scenario, name, fmu, timer)
    if breakdowns:
        labels = ("observer update", "trigger", "feed-forward", "step rest", "step",
                  "sensors", "log write")
        print("\nParts of the steps without a solve, wall us (medians, one run each):")
        print(f"{'controller':<12}{'solver':>9}" + "".join(f"{label:>16}" for label in labels))
        for (name, solver), b in breakdowns.items():
            print(f"{name:<12}{solver:>9}"
                  + "".join(f"{b.get(label, float('nan')):>16.1f}" for label in labels))
    reference = args.solvers[0]
    step = load_scenario(scenario_path("lemniscate")).simulation.step
    print(f"\nTable 1 check against {reference}: same trigger instants, IAE within "
          f"{IAE_TOLERANCE:g} per axis")
    for name in args.controllers:
        ref = logs[name, reference]
        for solver in args.solvers[1:]:
            log = logs[name, solver]
            same = bool((log.triggered.to_numpy() == ref.triggered.to_numpy()).all())
            diff = {axis: abs(np.abs(log[f"{axis}_true"] - log[f"{axis}_ref"]).sum()
                              - np.abs(ref[f"{axis}_true"] - ref[f"{axis}_ref"]).sum()) * step
                    for axis in ("x", "y", "phi")}
            ok = same and max(diff.values()) <= IAE_TOLERANCE
            print(f"{name:<12}{solver:>9}  same instants {same!s:5}  |dIAE| x {diff['x']:.1e} "
                  f"y {diff['y']:.1e} phi {diff['phi']:.1e}  {'ok' if ok else 'NOT REACHED'}")


if __name__ == "__main__":
    main()
