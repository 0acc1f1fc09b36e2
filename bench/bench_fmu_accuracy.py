"""Accuracy and cost of the plant FMU's Co-Simulation integrator against a tight reference.

For each integrator setting (``rel_tol``, ``h_max``; ``rel_tol = 0`` is the fixed-step RK4;
``rel_tol > 0`` the error-controlled Dormand-Prince 5(4), switching to the Rosenbrock method
ROS4 while the friction is stiff) and each motion, the FMU runs 20 s of T = 0.1 s steps
through FMPy and is compared with ``plant_fmu.reference.simulate`` (DOP853 restarted at every
input step, rtol = 1e-12, atol = 1e-13). Motions: the tests' excitation (sinusoidal torques
within 2 N m, small disturbances, wheels reversing 8+ times) for four seeds; a creep (0.05 N m
per wheel, below Coulomb friction: the moving robot comes to creep with its wheels in the
steep zone of the friction); and seed 1 with two 4 s windows of torques below friction
(stick, creep, move again: both switches, twice). Printed: the largest pose error [m, rad],
velocity error and the median time of doStep alone, beside the target (1e-6 m at the default
settings). Also the relative energy drift of a torque-free, frictionless spin over 60 s
(eq. 10, variant 1). The figures back docs/design.md §3.3.

Usage: python bench/bench_fmu_accuracy.py
"""

from __future__ import annotations

import tempfile
import time

import numpy as np
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from plant_fmu.build import build_fmu
from plant_fmu.instance import INPUTS
from plant_fmu.reference import (
    PARAMETER,
    RobotParams,
    kinetic_energy,
    simulate,
    sinusoidal_inputs,
    stick_and_go_inputs,
)

T = 0.1
STEPS = 200
TARGET_M = 1e-6
STATES = ("x", "y", "phi", "vx", "vy", "vphi", "theta1", "theta2", "theta3", "theta4")
STATE0 = np.array([0.5, -0.2, 0.3, 0.4, -0.3, 0.6, 0.0, 0.0, 0.0, 0.0])
SETTINGS = [
    {"rel_tol": 0.0, "h_max": 1e-3},
    {"rel_tol": 0.0, "h_max": 1e-4},
    *({"rel_tol": tol} for tol in (1e-9, 1e-10, 1e-11, 1e-12)),
    {"rel_tol": PARAMETER["rel_tol"].default, "h_max": 0.1},
]


def creep() -> np.ndarray:
    """(STEPS, 7): 0.05 N m per wheel, no disturbance."""
    u = np.zeros((STEPS, 7))
    u[:, :4] = 0.05
    return u


class Runner:
    """FMU instances from one extracted FMU."""

    def __init__(self, tmp: str) -> None:
        path = build_fmu()
        self.md = read_model_description(str(path))
        self.vr = {v.name: v.valueReference for v in self.md.modelVariables}
        self.unzip = extract(str(path), tmp)

    def run(self, u: np.ndarray, params: dict[str, float], variant: int = 0
            ) -> tuple[np.ndarray, float]:
        """States at the N+1 points and the median doStep time [us]."""
        fmu = FMU2Slave(guid=self.md.guid, unzipDirectory=self.unzip, modelIdentifier="MWMR",
                        instanceName="accuracy")
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.setReal([self.vr[k] for k in params], list(params.values()))
        fmu.setInteger([self.vr["model_variant"]], [variant])
        fmu.exitInitializationMode()
        ivr, svr = [self.vr[n] for n in INPUTS], [self.vr[n] for n in STATES]
        out, times, t = [fmu.getReal(svr)], [], 0.0
        for row in u:
            fmu.setReal(ivr, list(row))
            t0 = time.perf_counter_ns()
            fmu.doStep(t, T)
            times.append(time.perf_counter_ns() - t0)
            t += T
            out.append(fmu.getReal(svr))
        fmu.terminate()
        fmu.freeInstance()
        return np.array(out), float(np.median(times)) / 1e3


def _label(s: dict[str, float]) -> str:
    if s["rel_tol"] == 0.0:
        return f"RK4 h_max={s['h_max']:g}"
    h_max = s.get("h_max", PARAMETER["h_max"].default)
    return f"DP5(4)/ROS4 rel_tol={s['rel_tol']:g} h_max={h_max:g}"


def main() -> None:
    start = dict(zip(("x0", "y0", "phi0", "vx0", "vy0", "vphi0"), STATE0[:6], strict=True))
    motions = {f"excitation seed {s}": sinusoidal_inputs(STEPS, T, s) for s in (1, 2, 3, 4)}
    motions["creep"] = creep()
    motions["stick and go"] = stick_and_go_inputs(STEPS, T)
    p = RobotParams()
    with tempfile.TemporaryDirectory() as tmp:
        runner = Runner(tmp)
        print(f"plant FMU vs DOP853 rtol 1e-12, {STEPS * T:g} s; target: pose error <= "
              f"{TARGET_M:g} m at the defaults (rel_tol = {PARAMETER['rel_tol'].default:g}, "
              f"h_max = {PARAMETER['h_max'].default:g} s)")
        for name, u in motions.items():
            ref = simulate(p, np.arange(STEPS + 1) * T, u[:, :4], u[:, 4:], STATE0,
                           rtol=1e-12, atol=1e-13)
            print(f"  {name}:")
            for s in SETTINGS:
                states, med = runner.run(u, {**start, **s})
                err = np.abs(states - ref).max(axis=0)
                print(f"    {_label(s):<41} pose {err[:3].max():8.1e}  velocity "
                      f"{err[3:6].max():8.1e}  doStep median {med:6.1f} us")
        spin = RobotParams(model_variant=1, fc=(0.0,) * 4, D_theta=0.0)
        physical = {k: v for k, v in spin.values().items() if k != "model_variant"}
        print("  energy drift, torque-free frictionless spin (variant 1), 60 s:")
        for s in SETTINGS:
            states, _ = runner.run(np.zeros((600, 7)), {**physical, "vx0": 0.8, "vy0": -0.5,
                                                        "vphi0": 1.3, "phi0": 0.4, **s}, 1)
            energy = np.array([kinetic_energy(x, spin) for x in states])
            print(f"    {_label(s):<41} {np.abs(energy / energy[0] - 1).max():8.1e}")


if __name__ == "__main__":
    main()
