"""Benchmark of the MPC solve (eq. 17-18) along a closed loop, per solve path.

Runs the MPC in closed loop on the numpy reference plant (``plant_fmu.reference``) along the
paper's lemniscate (eq. 34) from (2.5, 0, 0), one solve per 0.1 s step, and prints per-solve
wall times (median, p95, max) for the euler (eq. 16) and zoh discretizations and each
``controller.solver``: CLARABEL through CVXPY (the reference, ``problem.solve``) and DAQP on
the condensed QP (docs/design.md §4.2a; the solver's own time is the ``daqp.solve`` call).
The ratio ``MPC.solve / solver`` is the project's cost around the solver (goal <= 3x for
DAQP), both medians over the same closed-loop QPs in one run (the plant's integrator runs
between solves, as in a run: caches are cold; only the ``MPC.solve`` call is timed, its
reference evaluated before). For DAQP the time of ``MPC.solve`` is then split, re-solving
the same QPs back to back (warm caches): the parameters (inputs copied, the model, the C
kernel writing the parameter vector), the condensing and mapping back
(``CondensedQP.solve_written`` without its ``daqp.solve`` calls: the C kernel, the copies
of DAQP's results, the solution), DAQP, and the rest (shape checks, ``MPCSolution``). Then
the time of ``linearize`` + ``discretize`` alone (c2d, expm, closed form) and the
constructor (canonicalization) time.

    /work/venv/bin/python bench/bench_mpc_solve.py [--solves 500] [--sensitivity]

``--sensitivity`` adds a sweep over the choices the paper leaves open (R, du_max, the
horizon) with the tracking IAE of each setting.
"""

from __future__ import annotations

import argparse
import time

import control
import numpy as np
import scipy.linalg
from scipy.integrate import solve_ivp
from threadpoolctl import threadpool_limits

from controller.model import DiscreteModel, discretize, linearize
from controller.mpc import DAQP_PRIMAL_TOL, KERNEL_MODELS, MPC
from controller.settings import MPCSettings
from plant_fmu.reference import RobotParams, state_derivative, wheel_matrix
from scenarios.loader import load_scenario, scenario_path

TAU_MAX = 2.0


#: eq. (34) and its time derivative, rows [x, y, phi, vx, vy, vphi], from the scenario file
lemniscate = load_scenario(scenario_path("lemniscate")).reference.state


def closed_loop(params: RobotParams, settings: MPCSettings, solves: int,
                T: float = 0.1) -> dict[str, object]:
    """Run ``solves`` steps; return solve times, MPC.solve times, errors and failures."""
    n = settings.horizon
    t0 = time.perf_counter()
    mpc = MPC(params, settings, T)
    build_ms = (time.perf_counter() - t0) * 1e3
    state = np.zeros(10)
    state[0] = 2.5
    u_prev = np.zeros(4)
    solve_ms, call_ms, errors, failures, inputs = [], [], [], 0, []
    for k in range(solves):
        t = k * T
        reference = lemniscate(t + T * np.arange(1, n + 1))
        inputs.append((state[:6].copy(), reference, u_prev))
        c0 = time.perf_counter()  # the reference is evaluated before: only MPC.solve is timed
        sol = mpc.solve(state[:6], reference, u_prev)
        call_ms.append((time.perf_counter() - c0) * 1e3)
        if sol.ok and sol.u is not None:
            solve_ms.append(sol.solve_ms)
            u = sol.u[0]
        else:
            failures += 1
            u = u_prev
        w = wheel_matrix(state[2], params.a) @ state[3:6] / params.r
        tau = np.clip(u + params.friction.feedforward(w), -TAU_MAX, TAU_MAX)
        step = solve_ivp(lambda _t, s, tau=tau: state_derivative(s, tau, np.zeros(3), params),
                         (t, t + T), state, method="LSODA", rtol=1e-8, atol=1e-10)
        state = step.y[:, -1]
        u_prev = u
        errors.append(state[:3] - lemniscate(t + T)[:3])
    return {"build_ms": build_ms, "solve_ms": np.array(solve_ms), "call_ms": np.array(call_ms),
            "errors": np.array(errors), "failures": failures, "mpc": mpc, "inputs": inputs}


def breakdown(mpc: MPC, inputs: list[tuple]) -> None:
    """Median wall time per part of ``MPC.solve`` on the fast path, re-solving ``inputs``
    back to back (warm caches): the parameters (inputs copied, the model, the kernel's
    parameter writing), the condensed QP (kernel condensing, ``daqp.solve``, mapping back)
    and the rest (checks, ``MPCSolution``)."""
    assert mpc.condensed is not None
    parts: dict[str, list[float]] = {"MPC.solve": [], "parameters": [], "condensed": [],
                                     "daqp": []}
    for x0, reference, u_prev in inputs:
        t0 = time.perf_counter()
        mpc.solve(x0, reference, u_prev)
        t1 = time.perf_counter()
        mpc._fast.write(x0, reference, u_prev, None)
        t2 = time.perf_counter()
        out = mpc.condensed.solve_written(primal_tol=DAQP_PRIMAL_TOL)
        t3 = time.perf_counter()
        for key, value in (("MPC.solve", t1 - t0), ("parameters", t2 - t1),
                           ("condensed", t3 - t2), ("daqp", out.solve_ms * 1e-3)):
            parts[key].append(value * 1e6)
    med = {key: float(np.median(v)) for key, v in parts.items()}
    where = ("in the kernel" if mpc.settings.discretization in KERNEL_MODELS
             else "DiscreteModel in Python")
    print(f"  split (us, medians, warm): parameters {med['parameters']:.1f} (model: {where}), "
          f"condensing + mapping back {med['condensed'] - med['daqp']:.1f}, daqp.solve "
          f"{med['daqp']:.1f}, rest {med['MPC.solve'] - med['parameters'] - med['condensed']:.1f}"
          f" (MPC.solve {med['MPC.solve']:.1f})")


def stats(ms: np.ndarray) -> str:
    return (f"median {np.median(ms):6.3f}  p95 {np.percentile(ms, 95):6.3f}  "
            f"max {np.max(ms):7.3f} ms")


def time_model(params: RobotParams, repeats: int = 2000) -> None:
    """Time linearize + discretize per call (and ZOH by a bare expm, for comparison)."""
    rng = np.random.default_rng(0)
    states = rng.normal(size=(repeats, 6))

    def run(fn) -> float:  # noqa: ANN001
        t0 = time.perf_counter()
        for x in states:
            fn(x)
        return (time.perf_counter() - t0) / repeats * 1e6

    def expm_zoh(x: np.ndarray) -> None:
        A, B = linearize(x, params)
        M = np.zeros((10, 10))
        M[:6, :6], M[:6, 6:] = 0.1 * A, 0.1 * B
        scipy.linalg.expm(M)

    def c2d(x: np.ndarray) -> None:
        A, B = linearize(x, params)
        control.c2d(control.ss(A, B, np.eye(6), np.zeros((6, 4))), 0.1, method="zoh")

    lin = run(lambda x: linearize(x, params))
    eul = run(lambda x: discretize(*linearize(x, params), 0.1, "euler"))
    zoh = run(lambda x: discretize(*linearize(x, params), 0.1, "zoh"))
    ex = run(expm_zoh)
    old = run(c2d)
    print(f"linearize                          {lin:7.1f} us/call")
    print(f"linearize + discretize euler       {eul:7.1f} us/call")
    print(f"linearize + discretize zoh         {zoh:7.1f} us/call   (scipy expm, used)")
    print(f"linearize + expm(augmented)        {ex:7.1f} us/call   (bare expm)")
    print(f"linearize + c2d                    {old:7.1f} us/call   (python-control, the "
          "same matrices bit for bit, used before)")
    for method in ("euler", "zoh", "zoh-closed"):
        model = DiscreteModel(params, 0.1, method)
        t = run(lambda x, model=model: model(x[2], x[5]))
        where = "CLARABEL path; DAQP: in the kernel" if method in KERNEL_MODELS else "both paths"
        print(f"DiscreteModel {method:<10}           {t:7.1f} us/call   (what MPC.solve calls: "
              f"{where})")


def sensitivity(params: RobotParams, solves: int) -> None:
    """Tracking IAE (sum |e| T) per axis for the tuning choices the paper leaves open."""
    base = MPCSettings()
    cases = [("default (R=0.1, du_max=1, Np=5)", base)]
    cases += [(f"R={r}", MPCSettings(R=r)) for r in (0.001, 0.01, 1.0, 10.0)]
    cases += [(f"du_max={d}", MPCSettings(du_max=d)) for d in (0.25, 0.5, 2.0)]
    cases += [(f"Np={n}", MPCSettings(horizon=n)) for n in (3, 10, 20)]
    cases += [("euler", MPCSettings(discretization="euler"))]
    print(f"\nsensitivity over {solves} steps (nominal plant, lemniscate from (2.5, 0, 0)):")
    print(f"{'setting':34s} {'IAE x':>8s} {'IAE y':>8s} {'IAE phi':>8s} "
          f"{'max|e| t>10s':>13s} {'median ms':>10s} {'fail':>5s}")
    for name, s in cases:
        r = closed_loop(params, s, solves)
        e = np.abs(r["errors"])  # type: ignore[arg-type]
        iae = e.sum(axis=0) * 0.1
        late = e[int(10.0 / 0.1):].max() if len(e) > 100 else float("nan")
        print(f"{name:34s} {iae[0]:8.4f} {iae[1]:8.4f} {iae[2]:8.4f} {late:13.2e} "
              f"{np.median(r['solve_ms']):10.3f} {r['failures']:5d}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--solves", type=int, default=500)
    parser.add_argument("--sensitivity", action="store_true")
    args = parser.parse_args()
    params = RobotParams()
    # one BLAS thread, as in a run (mwmr/master.py)
    threadpool_limits(limits=1, user_api="blas")
    print(f"MPC solve benchmark: {args.solves} closed-loop solves, lemniscate")
    cases = [("CLARABEL", disc, warm) for disc in ("euler", "zoh") for warm in (True, False)]
    cases += [("DAQP", disc, True) for disc in ("euler", "zoh", "zoh-closed")]
    for solver, disc, warm in cases:
        settings = MPCSettings(discretization=disc, warm_start=warm, solver=solver)
        r = closed_loop(params, settings, args.solves)
        err = np.abs(r["errors"]).max(axis=1)  # type: ignore[arg-type]
        ratio = np.median(r["call_ms"]) / np.median(r["solve_ms"])  # type: ignore[arg-type]
        print(f"\n[{solver}, {disc}, warm_start={warm}] build+compile {r['build_ms']:.1f} ms, "
              f"failures {r['failures']}, max pose error after 10 s {err[100:].max():.2e}")
        print(f"  solver         {stats(r['solve_ms'])}")  # type: ignore[arg-type]
        print(f"  MPC.solve      {stats(r['call_ms'])}   "  # type: ignore[arg-type]
              f"median ratio MPC.solve / solver {ratio:.2f}")
        if solver == "DAQP":
            breakdown(r["mpc"], r["inputs"])  # type: ignore[arg-type]
    print()
    time_model(params)
    if args.sensitivity:
        sensitivity(params, args.solves)


if __name__ == "__main__":
    main()
