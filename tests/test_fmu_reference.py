"""The compiled FMU against the numpy reference (plant_fmu/reference.py, docs/design.md §2).

Co-Simulation: by default the Dormand-Prince 5(4) pair with step-size control inside doStep
(rel_tol = 1e-11, steps up to h_max = 0.01 s, docs/design.md §3.3). The smooth Coulomb
friction tanh(w / w_eps) with w_eps = 0.01 rad/s has a slope fc / w_eps that puts the fast
friction modes at about -600 and -1350 1/s while a wheel is near zero speed: the fixed-step
RK4 of rel_tol = 0 with h_max = 1 ms (the FMU's former default) is 4e-5 to 1e-3 m off after
20 s of reversing torques, at 0.1 ms ~4e-8 m. The error-controlled default is within 1e-6 m
(measured 8e-11 to 9e-10 m on four excitations, bench/bench_fmu_accuracy.py).
"""

from __future__ import annotations

from ctypes import c_double

import numpy as np
import pytest
from fmpy import simulate_fmu

from plant_fmu.reference import RobotParams, simulate, state_derivative

T = 0.1
DURATION = 20.0
STATE_NAMES = ("x", "y", "phi", "vx", "vy", "vphi", "theta1", "theta2", "theta3", "theta4")
STATE0 = np.array([0.5, -0.2, 0.3, 0.4, -0.3, 0.6, 0.0, 0.0, 0.0, 0.0])
START = dict(zip(["x0", "y0", "phi0", "vx0", "vy0", "vphi0"], STATE0[:6], strict=True))


STRIBECK = {"fs": 0.08, "w_s": 0.3}


def _params(variant: int, **values: float) -> RobotParams:
    return RobotParams(model_variant=variant, **values)


def _reference(p: RobotParams, u: np.ndarray) -> np.ndarray:
    times = np.arange(len(u) + 1) * T
    return simulate(p, times, u[:, :4], u[:, 4:], STATE0, rtol=1e-12, atol=1e-13)


def _cs(make_plant, p: RobotParams, u: np.ndarray, integrator: dict[str, float]) -> np.ndarray:
    plant = make_plant()
    plant.initialize({**p.values(), **START, **integrator})
    return plant.run(u, T)


@pytest.fixture(scope="module")
def inputs(excitation) -> np.ndarray:
    return excitation(int(round(DURATION / T)), T, seed=1)


@pytest.fixture(scope="module")
def references(inputs: np.ndarray) -> dict[int, np.ndarray]:
    return {variant: _reference(_params(variant), inputs) for variant in (0, 1)}


def _check_close(states: np.ndarray, ref: np.ndarray) -> None:
    """Pose and velocity within 1e-6 (m, rad, m/s, rad/s), wheel angles within 1e-5 rad."""
    err = np.abs(states - ref).max(axis=0)
    assert err[:3].max() <= 1e-6, err
    assert err[3:6].max() <= 1e-6, err
    assert err[6:].max() <= 1e-5, err


@pytest.mark.parametrize("variant", [0, 1])
def test_cs_default_settings_match_reference(make_plant, inputs, references,
                                             variant: int) -> None:
    """20 s of time-varying torques and disturbances at the default rel_tol and h_max."""
    ref = references[variant]
    assert np.ptp(ref[:, 0]) > 0.5 and np.ptp(ref[:, 2]) > 0.5  # it really moves and turns
    # the wheels reverse several times: the friction nonlinearity is exercised
    w = np.diff(ref[:, 6:], axis=0)
    assert (np.diff(np.sign(w), axis=0) != 0).sum() >= 8
    _check_close(_cs(make_plant, _params(variant), inputs, {}), ref)


def test_error_follows_rel_tol(make_plant, inputs, references) -> None:
    """The step-size control honours rel_tol: 1e-6 is far less accurate than the default."""
    ref = references[0]
    loose = np.abs(_cs(make_plant, _params(0), inputs, {"rel_tol": 1e-6}) - ref)[:, :2].max()
    tight = np.abs(_cs(make_plant, _params(0), inputs, {}) - ref)[:, :2].max()
    assert loose > 1e-5 and loose > 100 * tight, (loose, tight)


def test_cs_fixed_step_rk4_matches_reference(make_plant, inputs, references) -> None:
    """rel_tol = 0: classic RK4 in sub-steps of h_max, here 0.1 ms."""
    _check_close(_cs(make_plant, _params(0), inputs, {"rel_tol": 0.0, "h_max": 1e-4}),
                 references[0])


def test_me_matches_cs_and_reference(fmu_path, make_plant, inputs, references) -> None:
    """Model Exchange through fmpy's CVode (rtol 1e-10) against CS and the reference.

    The inputs are the same piecewise-constant signals: each value is given at both ends of
    its interval, so fmpy sees duplicated time points, stops CVode there as time events and
    holds the input constant in between (linear interpolation of two equal values).
    """
    names = ["tau1", "tau2", "tau3", "tau4", "fx", "fy", "fw"]
    times = np.arange(len(inputs) + 1) * T
    rows = []
    for k, u in enumerate(inputs):
        rows += [(times[k], *u), (times[k + 1], *u)]
    signal = np.array(rows, dtype=[("time", float)] + [(n, float) for n in names])
    p = _params(0)
    result = simulate_fmu(
        str(fmu_path), fmi_type="ModelExchange", solver="CVode", relative_tolerance=1e-10,
        start_values={**p.values(), **START},
        input=signal, stop_time=times[-1], output_interval=T,
        output=list(STATE_NAMES),
    )
    # events are recorded twice (before/after); states are continuous, keep one per time
    t, first = np.unique(np.round(result["time"], 9), return_index=True)
    assert np.allclose(t, times)
    me = np.column_stack([result[n][first] for n in result.dtype.names[1:]])
    cs = _cs(make_plant, p, inputs, {})
    for other in (cs, references[0]):
        err = np.abs(me - other).max(axis=0)
        assert err[:3].max() <= 1e-6, err
        assert err[3:6].max() <= 1e-6, err


def test_cs_with_stribeck_friction_matches_reference(make_plant, inputs) -> None:
    """The Stribeck term (fs > 0) of model.c is the law of reference.Friction: 5 s of
    reversing torques at the default integrator settings."""
    p = _params(0, **STRIBECK)
    u = inputs[:50]
    ref = _reference(p, u)
    _check_close(_cs(make_plant, p, u, {}), ref)
    # and it matters: without it the motion differs by far more than the tolerance
    assert np.abs(_reference(_params(0), u) - ref)[:, :2].max() > 1e-3


@pytest.mark.parametrize(("variant", "friction"), [(0, {}), (1, {}), (0, STRIBECK)])
def test_derivatives_and_wheel_speeds_match_reference(make_plant, variant: int,
                                                      friction: dict) -> None:
    """ME fmi2GetDerivatives and the w1..w4 outputs equal reference.state_derivative, eq. (11)."""
    p = _params(variant, **friction)
    plant = make_plant(kind="me")
    plant.initialize(p.values())
    plant.fmu.enterContinuousTimeMode()
    rng = np.random.default_rng(variant)
    nx = 10
    x_c, dx_c = (c_double * nx)(), (c_double * nx)()
    for _ in range(50):
        state = rng.normal(size=nx) * [3, 3, 4, 1, 1, 2, 10, 10, 10, 10]
        u = rng.uniform(-2, 2, 7) * [1, 1, 1, 1, 0.1, 0.1, 0.1]
        # include speeds inside the friction's smooth zone
        if rng.random() < 0.3:
            state[3:6] *= 1e-3
        x_c[:] = state
        plant.fmu.setContinuousStates(x_c, nx)
        plant.fmu.setReal(plant.vrs(plant.INPUT_NAMES), list(u))
        plant.fmu.getDerivatives(dx_c, nx)
        expected = state_derivative(state, u[:4], u[4:], p)
        np.testing.assert_allclose(np.array(dx_c), expected, rtol=1e-12, atol=1e-12)
        der = plant.get([f"der({n})" for n in plant.STATE_NAMES])
        np.testing.assert_allclose(der, expected, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(plant.get(["w1", "w2", "w3", "w4"]), expected[6:],
                                   rtol=1e-12, atol=1e-12)
