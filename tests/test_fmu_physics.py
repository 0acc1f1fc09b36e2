"""Physical checks of the compiled FMU (docs/design.md §2) that need no reference solver."""

from __future__ import annotations

import numpy as np
import pytest

from plant_fmu.reference import RobotParams, kinetic_energy

T = 0.1
FRICTIONLESS = dict(fc=(0.0, 0.0, 0.0, 0.0), D_theta=0.0)
ZERO_INPUT = np.zeros(7)


@pytest.mark.parametrize("variant", [0, 1])
def test_frictionless_torque_free_energy_is_conserved(make_plant, variant: int) -> None:
    """0.5 v^T Mq v stays constant (the gyroscopic term does no work) over 60 s."""
    p = RobotParams(model_variant=variant, **FRICTIONLESS)
    plant = make_plant()
    plant.initialize({**p.values(), "vx0": 0.8, "vy0": -0.5, "vphi0": 1.3,
                      "phi0": 0.4})
    states = plant.run(np.tile(ZERO_INPUT, (600, 1)), T)
    energy = np.array([kinetic_energy(s, p) for s in states])
    assert np.max(np.abs(energy / energy[0] - 1.0)) <= 1e-9
    assert np.all(states[:, 5] == 1.3)                       # no torque about z
    assert np.ptp(states[:, 2]) > 70                          # it spun about 12 turns


def test_equal_torques_from_rest_translate_along_x(make_plant) -> None:
    """Equal torques at phi = 0: pure x-translation, a = 4 tau / (r (m + 4 Jw / r^2))."""
    p = RobotParams(**FRICTIONLESS)
    tau = 0.7
    plant = make_plant()
    plant.initialize(p.values())
    states = plant.run(np.tile([tau] * 4 + [0.0] * 3, (50, 1)), T)
    t = np.arange(51) * T
    a = 4 * tau / (p.r * (p.m + 4 * p.Jw / p.r**2))
    np.testing.assert_allclose(states[:, 3], a * t, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(states[:, 0], 0.5 * a * t**2, rtol=1e-12, atol=1e-15)
    assert np.all(np.abs(states[:, [1, 2, 4, 5]]) <= 1e-15)
    # all four wheels roll together: theta_i = x / r
    for i in range(4):
        np.testing.assert_allclose(states[:, 6 + i], states[:, 0] / p.r, rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("variant", [0, 1])
def test_massless_wheels_keep_or_turn_the_world_velocity(make_plant, variant: int) -> None:
    """Jw -> 0, spinning and translating, no torque: Newton-Euler keeps the world velocity;
    eq. (10) (variant 1) turns it with the body. Both follow v(t) = R(c vphi t) v0 with
    c = (4Jw/r^2)/(m + 4Jw/r^2) resp. 1."""
    p = RobotParams(model_variant=variant, Jw=1e-8, **FRICTIONLESS)
    vphi, v0 = 1.0, np.array([0.5, 0.2])
    plant = make_plant()
    plant.initialize({**p.values(), "vx0": v0[0], "vy0": v0[1], "vphi0": vphi})
    states = plant.run(np.tile(ZERO_INPUT, (50, 1)), T)
    t = np.arange(51) * T
    k = 4 * p.Jw / p.r**2
    c = 1.0 if variant == 1 else k / (p.m + k)
    angle = c * vphi * t
    expected = np.column_stack([np.cos(angle) * v0[0] - np.sin(angle) * v0[1],
                                np.sin(angle) * v0[0] + np.cos(angle) * v0[1]])
    np.testing.assert_allclose(states[:, 3:5], expected, rtol=0, atol=1e-10)
    drift = np.linalg.norm(states[-1, 3:5] - v0) / np.linalg.norm(v0)
    if variant == 0:
        assert drift <= 1e-5                     # straight line while spinning
        np.testing.assert_allclose(states[-1, :2], v0 * t[-1], rtol=1e-5)
    else:
        assert drift > 0.9                       # turned by 5 rad
    np.testing.assert_allclose(states[:, 2], vphi * t, rtol=1e-12)


@pytest.mark.parametrize("rel_tol", [None, 0.0])
def test_friction_brings_a_free_robot_to_rest(make_plant, rel_tol) -> None:
    """Energy decreases at every step until the robot is at rest (1e-12 of the start energy)
    and stays at rest. Fixed-step RK4 (rel_tol = 0) decays to exact zero; the error-controlled
    default leaves velocities at its absolute tolerance, rel_tol x 1 m/s (docs/design.md §3.3),
    which jitter at ~1e-21 J once the robot stands still."""
    p = RobotParams()
    plant = make_plant()
    tolerance = {} if rel_tol is None else {"rel_tol": rel_tol, "h_max": 1e-3}
    plant.initialize({**p.values(), "vx0": 0.5, "vy0": 0.1, "vphi0": 0.8, **tolerance})
    states = plant.run(np.tile(ZERO_INPUT, (50, 1)), T)
    energy = np.array([kinetic_energy(s, p) for s in states])
    stop = int(np.argmax(energy <= 1e-12 * energy[0]))  # first sample at rest
    assert stop >= 10 and np.all(np.diff(energy[:stop + 1]) <= 0.0)
    assert np.all(energy[stop:] <= 1e-12 * energy[0])
    if rel_tol == 0.0:
        assert np.all(np.diff(energy) <= 0.0)


def test_disturbance_enters_the_pose_in_the_body_frame(make_plant) -> None:
    """p_dot = v + R(phi) f (eq. 23-24): at phi = pi/2 a body-x disturbance moves world y."""
    plant = make_plant()
    plant.initialize({"phi0": np.pi / 2})
    states = plant.run(np.tile([0, 0, 0, 0, 0.1, 0.0, 0.0], (20, 1)), T)
    t = np.arange(21) * T
    np.testing.assert_allclose(states[:, 1], 0.1 * t, rtol=1e-12)
    assert np.all(np.abs(states[:, 0]) <= 1e-15)
    assert np.all(states[:, 3:6] == 0.0)              # the wheel-driven velocity is untouched
