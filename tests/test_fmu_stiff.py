"""The Co-Simulation step where the friction is stiff (docs/design.md §3.3).

While a wheel torque stays below its Coulomb torque the wheel sits in the steep zone of
fc tanh(w / w_eps), whose slope fc / w_eps puts an eigenvalue near -1300 1/s: Dormand-Prince
is held to ~3 ms steps by its stability limit there, so doStep switches to a Rosenbrock
method with the analytic Jacobian of model.c (model_jacobian) and back when the stiffness is
gone. These tests check that Jacobian against finite differences, the accuracy of runs that
switch, that the switch really happens (the per-doStep counts doStep logs under logEvents), and
that the integrator's mode travels with the FMU state.
"""

from __future__ import annotations

import ctypes
import struct
import subprocess

import numpy as np
import pytest

import plant_fmu.build as build
from plant_fmu.instance import DOSTEP_COUNTS
from plant_fmu.reference import STICKING_INPUTS, RobotParams, simulate, stick_and_go_inputs

T = 0.1
STATE0 = np.array([0.5, -0.2, 0.3, 0.4, -0.3, 0.6, 0.0, 0.0, 0.0, 0.0])
START = dict(zip(["x0", "y0", "phi0", "vx0", "vy0", "vphi0"], STATE0[:6], strict=True))
DENSE = slice(2, 6)   # phi, vx, vy, vphi: the states the derivatives depend on (model.h)


# ------------------------------------------------------------------------ Jacobian

@pytest.fixture(scope="module")
def model_lib(tmp_path_factory: pytest.TempPathFactory, fmu_info) -> tuple[ctypes.CDLL, type]:
    """model.c alone as a shared library (its functions visible), and its ModelData layout."""
    lib = tmp_path_factory.mktemp("model") / "model.so"
    cmd = [*build.find_compiler(), "-std=c99", "-O2", "-shared", "-fPIC", "-o", str(lib),
           str(build.SRC_DIR / "model.c"), "-lm"]
    subprocess.run(cmd, check=True, capture_output=True)
    n_real = 1 + max(v.valueReference for v in fmu_info.md.modelVariables if v.type == "Real")
    n_int = 1 + max(v.valueReference for v in fmu_info.md.modelVariables if v.type == "Integer")

    class ModelData(ctypes.Structure):
        _fields_ = [("real", ctypes.c_double * n_real), ("integer", ctypes.c_int * n_int)]

    return ctypes.CDLL(str(lib)), ModelData


def _derivatives(dll, data, x: np.ndarray) -> np.ndarray:
    dx = (ctypes.c_double * 10)()
    dll.model_derivatives(ctypes.byref(data), (ctypes.c_double * 10)(*x), dx)
    return np.array(dx)


@pytest.mark.parametrize(("variant", "friction"),
                         [(0, {}), (1, {}), (0, {"fs": 0.08, "w_s": 0.3})])
def test_jacobian_matches_finite_differences(model_lib, fmu_info, variant: int,
                                             friction: dict) -> None:
    """model_jacobian's df/dx (10 x 4, the columns phi, vx, vy, vphi) against central
    differences of model_derivatives, at states inside and outside the friction's steep zone;
    its f is model_derivatives' bit for bit, and f depends on no other state."""
    dll, ModelData = model_lib
    data = ModelData()
    dll.model_set_start_values(ctypes.byref(data))
    data.integer[fmu_info.vr["model_variant"]] = variant
    for name, value in friction.items():
        data.real[fmu_info.vr[name]] = value
    rng = np.random.default_rng(variant + 10 * len(friction))
    worst = 0.0
    for trial in range(40):
        x = rng.normal(size=10) * [3, 3, 4, 1, 1, 2, 10, 10, 10, 10]
        if trial % 2:   # wheel speeds of the order of w_eps = 0.01 rad/s: the steep zone
            x[3:6] *= 2e-4
        for k, name in enumerate(("tau1", "tau2", "tau3", "tau4", "fx", "fy", "fw")):
            data.real[fmu_info.vr[name]] = rng.uniform(-2, 2) * (1 if k < 4 else 0.1)
        f, jac = (ctypes.c_double * 10)(), (ctypes.c_double * 40)()
        dll.model_jacobian(ctypes.byref(data), (ctypes.c_double * 10)(*x), f, jac)
        f0 = _derivatives(dll, data, x)
        assert np.array(f).tobytes() == f0.tobytes()
        jac = np.array(jac).reshape(10, 4)
        fd = np.empty((10, 4))
        for j in range(4):
            step = 1e-7 * max(1.0, abs(x[2 + j])) * (1e-3 if trial % 2 else 1.0)
            e = np.zeros(10)
            e[2 + j] = step
            df = _derivatives(dll, data, x + e) - _derivatives(dll, data, x - e)
            fd[:, j] = df / (2 * step)
        scale = np.abs(jac).max(axis=1, keepdims=True) + 1.0
        worst = max(worst, float((np.abs(jac - fd) / scale).max()))
        for j in (0, 1, 6, 7, 8, 9):   # the other columns of df/dx are zero
            e = np.zeros(10)
            e[j] = 0.7
            assert np.array_equal(_derivatives(dll, data, x + e), f0), j
    # central differences are good to ~1e-8 relative here; a wrong sign or a missing term
    # (the gyroscopic or the rotation's own d/dphi) is of order 1
    assert worst < 1e-5, worst
    assert np.any(np.abs(jac[3:6, 1:]) > 100)   # the last (steep-zone) trial was stiff


# ----------------------------------------------------------- accuracy and switching

def _logged_plant(make_plant, name: str = "stiff"):
    plant = make_plant(name, logging_on=True)
    plant.fmu.setDebugLogging(True, ["logEvents"])
    return plant


def _stats(plant) -> list[tuple]:
    """Per doStep: (accepted, Rosenbrock, rejected, evaluations, Jacobians, switches, next)."""
    rows = [m.groups() for _s, _c, text in plant.messages if (m := DOSTEP_COUNTS.search(text))]
    return [(*map(int, r[:6]), r[6]) for r in rows]


def _reference(u: np.ndarray, p: RobotParams | None = None) -> np.ndarray:
    times = np.arange(len(u) + 1) * T
    return simulate(p or RobotParams(), times, u[:, :4], u[:, 4:], STATE0, rtol=1e-12,
                    atol=1e-13)


def _check_close(states: np.ndarray, ref: np.ndarray) -> None:
    """Pose and velocity within 1e-6 (m, rad, m/s, rad/s), wheel angles within 1e-5 rad."""
    err = np.abs(states - ref).max(axis=0)
    assert err[:3].max() <= 1e-6, err
    assert err[3:6].max() <= 1e-6, err
    assert err[6:].max() <= 1e-5, err


@pytest.mark.parametrize(("variant", "friction"), [(0, {}), (1, {"fs": 0.08, "w_s": 0.3})])
def test_sticking_and_reversing_wheels_match_reference(make_plant, variant: int,
                                                       friction: dict) -> None:
    """20 s at the default settings: the tests' reversing excitation with two 4 s windows of
    torques below friction. The robot coasts to a creep in each (Rosenbrock), then moves
    again (Dormand-Prince): the pose stays within 1e-6 m of the tight reference (also with
    eq. (10) and the Stribeck term)."""
    u = stick_and_go_inputs(200, T)
    p = RobotParams(model_variant=variant, **friction)
    plant = _logged_plant(make_plant)
    plant.initialize({**p.values(), **START})
    states = plant.run(u, T)
    _check_close(states, _reference(u, p))
    stats = _stats(plant)
    assert len(stats) == 200
    assert sum(s[5] for s in stats) == 4          # in and out of each window
    in_windows = [stats[k] for k in (*range(45, 60), *range(125, 140))]
    assert all(s[6] == "Rosenbrock" and s[1] == s[0] for s in in_windows)
    assert all(s[1] == 0 for s in stats[62:100])  # moving: Dormand-Prince only


def test_creep_uses_few_evaluations_and_matches_reference(make_plant) -> None:
    """The creep of the benchmark (0.05 N m on every wheel): once the wheels stick, a doStep
    takes h_max-long Rosenbrock steps, 10 steps and 30 evaluations instead of Dormand-Prince's
    ~34 steps and ~200 evaluations; and the run is as accurate as elsewhere."""
    u = np.tile([0.05] * 4 + [0.0] * 3, (100, 1))
    plant = _logged_plant(make_plant)
    plant.initialize(START)
    _check_close(plant.run(u, T), _reference(u))
    steady = _stats(plant)[50:]
    assert all(s[:6] == (10, 10, 0, 30, 10, 0) for s in steady), steady[:3]


def test_wheels_locked_by_huge_damping_step_implicitly(make_plant) -> None:
    """D_theta = 1e9 N m s/rad (|lambda| ~ 6e10 1/s), beyond any explicit method: the
    Rosenbrock method takes over within the first doStep and the robot stops."""
    plant = _logged_plant(make_plant)
    plant.initialize({"D_theta": 1e9, "vx0": 0.1})
    plant.run(np.zeros((3, 7)), T)
    assert np.all(np.abs(plant.get(["vx", "vy", "vphi"])) < 1e-12)
    assert plant.get(["x"])[0] < 1e-10   # stopped within ~1e-11 s
    first, *rest = _stats(plant)
    assert first[5] == 1 and first[0] < 500
    assert all(s[:2] == (10, 10) for s in rest)


# ------------------------------------------------------------------------ FMU state

def _to_creep(plant) -> None:
    """Run the moving robot into the creep: the integrator ends in its Rosenbrock mode."""
    plant.initialize(START)
    plant.run(np.tile(STICKING_INPUTS, (40, 1)), T)
    assert _stats(plant)[-1][6] == "Rosenbrock"


def test_roll_back_in_the_stiff_mode_is_bit_identical(make_plant, excitation) -> None:
    """A state saved while the Rosenbrock method runs restores that mode: a rerun that
    leaves the creep (switching back to Dormand-Prince) repeats bit for bit, in the same and
    in a fresh instance."""
    u = np.vstack([np.tile(STICKING_INPUTS, (5, 1)), excitation(20, T, seed=2)])
    plant = _logged_plant(make_plant)
    _to_creep(plant)
    t0 = plant.time
    state = plant.fmu.getFMUstate()
    blob = plant.fmu.serializeFMUstate(state)
    first = plant.run(u, T, plant.OUTPUT_NAMES)
    assert _stats(plant)[-1][6] == "Dormand-Prince"
    plant.fmu.setFMUstate(state)
    plant.time = t0
    again = plant.run(u, T, plant.OUTPUT_NAMES)
    assert again.tobytes() == first.tobytes()
    plant.fmu.freeFMUstate(state)

    other = make_plant("other")
    other.initialize()
    other.restore(blob, t0)
    assert other.run(u, T, other.OUTPUT_NAMES).tobytes() == first.tobytes()


@pytest.mark.parametrize(("offset", "value"), [(-24, 2), (-24, -1), (-20, 15), (-16, 7)])
def test_restored_integrator_mode_is_checked(make_plant, offset: int, value: int) -> None:
    """The integrator's mode and stiffness counts (int32 at 24, 20 and 16 bytes before the end
    of the serialized state, before the padding and the step size) must be in range."""
    plant = _logged_plant(make_plant)
    _to_creep(plant)
    state = plant.fmu.getFMUstate()
    blob = bytearray(plant.fmu.serializeFMUstate(state))
    plant.fmu.freeFMUstate(state)
    assert struct.unpack_from("i", blob, len(blob) - 24)[0] == 1    # the Rosenbrock mode
    struct.pack_into("i", blob, len(blob) + offset, value)
    with pytest.raises(Exception, match="fmi2DeSerializeFMUstate"):
        plant.fmu.deSerializeFMUstate(bytes(blob))
    assert "the state's integrator mode" in plant.errors()[-1]


def test_snapshot_version_is_3(make_plant) -> None:
    """The integrator's state changed shape (mode, counts, step): the snapshot's version is
    3, and a version-2 state is refused rather than misread."""
    plant = make_plant()
    plant.initialize()
    state = plant.fmu.getFMUstate()
    blob = bytearray(plant.fmu.serializeFMUstate(state))
    plant.fmu.freeFMUstate(state)
    assert struct.unpack_from("I", blob, 4)[0] == 3
    struct.pack_into("I", blob, 4, 2)
    with pytest.raises(Exception, match="fmi2DeSerializeFMUstate"):
        plant.fmu.deSerializeFMUstate(bytes(blob))
    assert "bad magic or version" in plant.errors()[-1]

