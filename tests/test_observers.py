"""Disturbance observers (SMO eq. 27-31, ESO, EKF) against finely integrated kinematics.

Truth: ``p_dot = R(phi) (J_r w(t) + f(t))`` (eq. 24) and ``theta_dot = w(t)`` integrated with
DOP853 at tight tolerances, sampled at ``T = 0.1 s``; the observers get the sampled pose and
the per-interval average wheel speed ``(theta(t_k) - theta(t_{k-1})) / T`` (an ideal encoder).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from functools import cache

import numpy as np
import pytest
from pydantic import ValidationError
from scipy.integrate import solve_ivp

from controller.observers import (
    OBSERVERS,
    DisturbanceObserver,
    EKFObserver,
    ExtendedStateObserver,
    ObserverDiverged,
    ObserverSettings,
    SlidingModeObserver,
    build_observer,
    encoder_pose_noise,
    pose_residual,
    wrap_angle,
)
from controller.settings import registry_section
from plant_fmu.reference import RobotParams, body_jacobian, rotation

PARAMS = RobotParams()
J_R = body_jacobian(PARAMS.r, PARAMS.a)
J_R_PINV = np.linalg.pinv(J_R)  # wheel speeds for a wanted body velocity
T = 0.1
K1, K2, K3 = 5.0, 5.0, 0.001  # the paper's SMO gains
W0 = 5.0  # ESO bandwidth


def paper_disturbance(t: float) -> np.ndarray:
    """Eq. (35)."""
    return np.array([0.2 * np.cos(0.01 * t) + 0.035 * np.sin(0.05 * t),
                     0.2 * np.sin(0.02 * t),
                     0.05 * np.sin(0.01 * t)])


def turning_profile(t: float) -> np.ndarray:
    """Body velocity commanded through the wheels: translating while turning up to 0.5 rad/s."""
    return np.array([0.3 + 0.1 * np.sin(0.5 * t), 0.2 * np.cos(0.3 * t),
                     0.1 + 0.4 * np.sin(0.25 * t)])


F_CONST = np.array([0.15, -0.1, 0.03])


def straight_profile(t: float) -> np.ndarray:
    """Varying translation; the yaw command cancels fw so the heading stays constant."""
    return np.array([0.3 + 0.1 * np.sin(0.5 * t), 0.2 * np.cos(0.3 * t), -F_CONST[2]])


OMEGA = 0.3


def spinning_profile(t: float) -> np.ndarray:
    """Varying translation while turning at the constant rate OMEGA (incl. fw)."""
    return np.array([0.3 + 0.1 * np.sin(0.5 * t), 0.2 * np.cos(0.3 * t), OMEGA - F_CONST[2]])


def constant_disturbance(t: float) -> np.ndarray:
    return F_CONST


@cache
def truth(disturbance: Callable[[float], np.ndarray], body_velocity: Callable[[float], np.ndarray],
          duration: float = 20.0, pose0: tuple[float, float, float] = (2.5, 0.0, 0.0)):
    """Sample times (N+1,), poses (N+1, 3), average wheel speeds (N, 4), f at the samples."""

    def rhs(t: float, s: np.ndarray) -> np.ndarray:
        w = J_R_PINV @ body_velocity(t)
        return np.concatenate([rotation(s[2]) @ (J_R @ w + disturbance(t)), w])

    n = int(round(duration / T))
    times = np.arange(n + 1) * T
    sol = solve_ivp(rhs, (0.0, times[-1]), np.concatenate([pose0, np.zeros(4)]),
                    t_eval=times, method="DOP853", rtol=1e-11, atol=1e-12)
    assert sol.success
    states = sol.y.T
    wheel_avg = np.diff(states[:, 3:7], axis=0) / T
    f = np.array([disturbance(t) for t in times])
    return times, states[:, :3], wheel_avg, f


def run(observer: DisturbanceObserver, poses: np.ndarray, wheel_avg: np.ndarray) -> np.ndarray:
    """f_hat at every sample (row 0: the zero estimate after reset)."""
    observer.reset(poses[0])
    out = [observer.estimate.copy()]
    for k in range(1, len(poses)):
        out.append(observer.update(poses[k], wheel_avg[k - 1], T))
    return np.array(out)


def world_disturbance_rate(times: np.ndarray, poses: np.ndarray, f: np.ndarray) -> np.ndarray:
    """|d/dt (R(phi) f)| at the samples: how fast the world-frame disturbance d = D f moves."""
    d = np.array([rotation(phi) @ fk for phi, fk in zip(poses[:, 2], f, strict=True)])
    return np.linalg.norm(np.gradient(d, times, axis=0), axis=1)


def rmse_after(times: np.ndarray, f_hat: np.ndarray, f: np.ndarray, t0: float = 5.0):
    m = times >= t0
    return np.sqrt(np.mean((f_hat[m] - f[m]) ** 2, axis=0))


# Error bound of the SMO and the ESO on the turning profile, derived from the lag:
# * SMO: with a (locally) constant world-frame disturbance d the sliding variable settles at
#   the boundary-layer offset s* = ln(1 + d / K1) / K2 (<= ln(1.05)/5 ~ 0.01 m here), where
#   f_hat is exact.  |K2 s*| <= 0.05, so the observer stays in its near-linear region and the
#   error (world frame: f_hat - d = -s_dot, eq. 29) relaxes at the rate K1 K2 exp(K2 s*) ~ 25 /s:
#   a moving d is followed with the lag 1/(K1 K2) = 0.04 s.  The sampled data add a lag of
#   about T/2 (the observer sees the chord of each interval, i.e. d at its midpoint).  So
#   |f_hat - f| ~ (T/2 + 1/(K1 K2)) |d_dot|, with |d_dot| <= |f_dot| + |phi_dot| |f| (here
#   about 0.1 m/s^2, dominated by the turning, up to 0.5 rad/s x 0.2 m/s); plus a chattering
#   floor K3 where a component of d is within K3 of zero.  Margin 1.5 on the lag estimate.
# * ESO: d_hat/d = w0^2 / (s + w0)^2, a ramp lag of 2 / w0 = 0.4 s, plus T/2.
SMO_LAG = T / 2 + 1.0 / (K1 * K2)
ESO_LAG = T / 2 + 2.0 / W0


def test_smo_paper_gains_substepped_converges():
    times, poses, wheel_avg, f = truth(paper_disturbance, turning_profile)
    f_hat = run(SlidingModeObserver(PARAMS, K1, K2, K3, substeps=10), poses, wheel_avg)
    rate = world_disturbance_rate(times, poses, f)[times >= 5.0].max()
    bound = 1.5 * SMO_LAG * rate + K3
    rmse = rmse_after(times, f_hat, f)
    assert 0.05 < rate < 0.15  # the regime the bound was derived for
    assert np.all(rmse < bound), (rmse, bound)
    # heading disturbance: no turning-induced lag in the yaw channel, far tighter
    assert rmse[2] < 1e-3


def test_smo_naive_single_step_does_not_converge():
    times, poses, wheel_avg, f = truth(paper_disturbance, turning_profile)
    naive = SlidingModeObserver(PARAMS, K1, K2, K3, substeps=1)
    naive.reset(poses[0])
    f_naive, s = [naive.estimate.copy()], [naive.s.copy()]
    with pytest.warns(RuntimeWarning, match="K1 K2 h = 2.50"):
        for k in range(1, len(poses)):
            f_naive.append(naive.update(poses[k], wheel_avg[k - 1], T))
            s.append(naive.s.copy())
    f_naive, s = np.array(f_naive), np.array(s)
    rate = world_disturbance_rate(times, poses, f)[times >= 5.0].max()
    bound = 1.5 * SMO_LAG * rate + K3
    rmse = rmse_after(times, f_naive, f)
    assert np.all(rmse > 10 * bound), rmse  # in fact about 1000 times larger
    # the limit cycle of docs/design.md §4: |s| ~ 0.2 m, alternating in sign every step
    tail = s[times >= 5.0]
    assert np.all(np.abs(tail).max(axis=0) > 0.1) and np.abs(tail).max() < 0.5
    sign_changes = np.mean(np.sign(tail[1:]) != np.sign(tail[:-1]), axis=0)
    assert np.all(sign_changes > 0.9)
    # ... while the sub-stepped observer keeps s at the boundary-layer offset (< 0.02 m)
    good = SlidingModeObserver(PARAMS, K1, K2, K3, substeps=10)
    run(good, poses, wheel_avg)
    assert np.abs(good.s).max() < 0.02


def test_smo_discrete_error_multiplier():
    """A small pose offset decays/grows with the Euler multiplier (1 - K1 K2 h)^substeps."""
    delta = np.array([1e-5, -1e-5, 1e-5])  # K2 |s| <= 1e-3: linear regime
    pose0 = np.array([1.0, 2.0, 0.3])
    results = {}
    for substeps in (1, 10):
        obs = SlidingModeObserver(PARAMS, K1, K2, 0.0, substeps=substeps)
        obs.reset(pose0)
        s = []
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            for _ in range(5):  # robot at rest, measurement offset by delta
                obs.update(pose0 + delta, np.zeros(4), T)
                s.append(obs.s.copy())
        s = np.array(s)
        results[substeps] = s[2:, 0] / s[1:-1, 0]
    np.testing.assert_allclose(results[1], 1.0 - K1 * K2 * T, rtol=0.01)  # -1.5: grows
    np.testing.assert_allclose(results[10], (1.0 - K1 * K2 * T / 10) ** 10, rtol=0.02)


def test_smo_step_gain_and_gain_shapes():
    obs = SlidingModeObserver(PARAMS, K1, K2, K3, substeps=10)
    assert obs.step_gain(T) == pytest.approx(0.25)
    assert SlidingModeObserver(PARAMS, substeps=1).step_gain(T) == pytest.approx(2.5)
    vector_gains = SlidingModeObserver(PARAMS, (5.0, 4.0, 3.0), 5.0, (0.001, 0.0, 0.002))
    np.testing.assert_array_equal(vector_gains.k1, [5.0, 4.0, 3.0])
    np.testing.assert_array_equal(vector_gains.k2, [5.0, 5.0, 5.0])
    for bad in ({"k1": 0.0}, {"k2": -1.0}, {"k3": -0.1}, {"k1": (1.0, 2.0)}, {"substeps": 0}):
        with pytest.raises(ValueError):
            SlidingModeObserver(PARAMS, **bad)
    # the exponent is clipped: no overflow for a huge s
    assert np.all(np.isfinite(obs.injection(np.array([1e6, -1e6, 0.0]))))


def test_eso_and_ekf_converge_on_noise_free_data():
    times, poses, wheel_avg, f = truth(paper_disturbance, turning_profile)
    rate = world_disturbance_rate(times, poses, f)[times >= 5.0].max()
    eso = rmse_after(times, run(ExtendedStateObserver(PARAMS, W0, substeps=10), poses,
                                wheel_avg), f)
    assert np.all(eso < 1.5 * ESO_LAG * rate), eso
    # The EKF models f in the body frame (a random walk), so the turning causes no lag; what
    # remains is the slow drift of eq. (35) (|f_dot| <= 0.006 m/s^2) times the filter's lag
    # (< 0.1 s at q_f = 1e-4, pose_std = 1e-4) and the midpoint-propagation error: << 2e-3.
    ekf = rmse_after(times, run(EKFObserver(PARAMS), poses, wheel_avg), f)
    assert np.all(ekf < 2e-3), ekf
    smo = rmse_after(times, run(SlidingModeObserver(PARAMS), poses, wheel_avg), f)
    assert np.all(ekf <= smo + 1e-4) and np.all(smo <= eso + 1e-4)  # ordering by lag


@pytest.mark.parametrize("make", [
    lambda: SlidingModeObserver(PARAMS, K1, K2, K3, substeps=10),
    lambda: ExtendedStateObserver(PARAMS, W0, substeps=10),
    lambda: EKFObserver(PARAMS),
], ids=["smo", "eso", "ekf"])
def test_constant_disturbance_steady_state(make):
    # Heading held constant: d = R(phi0) f is constant and all three are exact in steady state
    # (SMO: s settles at s* = ln(1 + (d - K3 sgn d)/K1)/K2 where eq. 31 returns d exactly; ESO:
    # integral action; EKF: f is its model).  Numerically exact up to round-off.
    times, poses, wheel_avg, f = truth(constant_disturbance, straight_profile,
                                       pose0=(0.0, 0.0, 0.7))
    f_hat = run(make(), poses, wheel_avg)
    tail = f_hat[times >= 10.0]
    np.testing.assert_allclose(tail, np.broadcast_to(F_CONST, tail.shape), atol=1e-8)


@pytest.mark.parametrize("make, lag", [
    (lambda: SlidingModeObserver(PARAMS, K1, K2, K3, substeps=10), SMO_LAG),
    (lambda: ExtendedStateObserver(PARAMS, W0, substeps=10), ESO_LAG),
    (lambda: EKFObserver(PARAMS), 0.0),
], ids=["smo", "eso", "ekf"])
def test_constant_body_disturbance_while_turning(make, lag):
    # Constant body-frame f on a robot turning at OMEGA: d = R(phi) f rotates at OMEGA, so the
    # world-frame observers lag by about lag * OMEGA |f_xy| (see the bound above); the yaw
    # component does not rotate and is exact; the EKF models f in the body frame: no lag.
    times, poses, wheel_avg, f = truth(constant_disturbance, spinning_profile,
                                       pose0=(0.0, 0.0, 0.7))
    f_hat = run(make(), poses, wheel_avg)
    tail = times >= 15.0
    err = np.linalg.norm(f_hat[tail, :2] - F_CONST[:2], axis=1)
    predicted = lag * OMEGA * np.linalg.norm(F_CONST[:2])
    if lag > 0.0:
        assert 0.6 * predicted < err.mean() < 1.4 * predicted, (err.mean(), predicted)
    else:
        assert err.max() < 1e-4
    assert np.abs(f_hat[tail, 2] - F_CONST[2]).max() < 1e-6


def spinning_fast(t: float) -> np.ndarray:
    return np.array([0.2, 0.1, 1.2])  # several turns in 20 s: phi crosses +-pi repeatedly


@pytest.mark.parametrize("make, lag", [
    (lambda: SlidingModeObserver(PARAMS), SMO_LAG),
    (lambda: ExtendedStateObserver(PARAMS), ESO_LAG),
    (lambda: EKFObserver(PARAMS), 0.0),
], ids=["smo", "eso", "ekf"])
def test_heading_branch_cut(make, lag):
    # A sensor wrapping phi to [-pi, pi) must give the same estimates as the continuous heading.
    times, poses, wheel_avg, f = truth(paper_disturbance, spinning_fast, pose0=(0.0, 0.0, 3.0))
    wrapped = poses.copy()
    wrapped[:, 2] = wrap_angle(poses[:, 2])
    assert np.sum(np.abs(np.diff(wrapped[:, 2])) > np.pi) >= 3  # the feed really jumps
    f_cont = run(make(), poses, wheel_avg)
    f_wrap = run(make(), wrapped, wheel_avg)
    np.testing.assert_allclose(f_wrap, f_cont, atol=1e-9)
    # and it converges: turning at 1.2 rad/s with |f| ~ 0.2 m/s, lag as derived above
    err = np.abs(f_wrap[times >= 5.0] - f[times >= 5.0]).max()
    assert err < 1.5 * lag * 1.2 * 0.21 + 2e-3, err


def test_ekf_residual_wraps_and_filter_survives_wrapped_state():
    y = pose_residual(np.array([0.0, 0.0, np.pi - 0.01]), np.array([0.0, 0.0, -np.pi + 0.01]))
    assert y[2] == pytest.approx(-0.02)
    # The filter's own heading 2 pi away from the measurement: the residual is wrapped, so the
    # update makes no 2 pi correction and the estimate stays sane.
    times, poses, wheel_avg, f = truth(paper_disturbance, spinning_fast, pose0=(0.0, 0.0, 3.0))
    ekf = EKFObserver(PARAMS)
    ekf.reset(poses[0])
    for k in range(1, len(poses)):
        ekf.ekf.x[2] = wrap_angle(ekf.ekf.x[2] + np.pi) + np.pi  # shift the state by +-2 pi
        ekf.update(poses[k], wheel_avg[k - 1], T)
        assert abs(ekf.ekf.y[2]) < 1e-2
    assert np.abs(ekf.estimate - f[-1]).max() < 2e-3


def test_divergence_is_detected_not_silent():
    times, poses, wheel_avg, _ = truth(paper_disturbance, turning_profile)
    for obs in (SlidingModeObserver(PARAMS, 1e3, 1e3, K3, substeps=1),
                ExtendedStateObserver(PARAMS, bandwidth=1e3, substeps=1)):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            with pytest.raises(ObserverDiverged) as info:
                run(obs, poses, wheel_avg)
        assert info.value.observer == obs.name
        assert not obs.healthy
        np.testing.assert_array_equal(obs.estimate, np.zeros(3))  # safe fallback
        with pytest.raises(ObserverDiverged):  # sticky until reset
            obs.update(poses[1], wheel_avg[0], T)
        obs.reset(poses[0])
        assert obs.healthy


def test_interface_validation():
    obs = SlidingModeObserver(PARAMS)
    with pytest.raises(RuntimeError, match="reset"):
        obs.update(np.zeros(3), np.zeros(4), T)
    obs.reset(np.zeros(3))
    np.testing.assert_array_equal(obs.estimate, np.zeros(3))
    for pose, w, dt in ((np.zeros(2), np.zeros(4), T), (np.zeros(3), np.zeros(3), T),
                        (np.zeros(3), np.zeros(4), 0.0), ([0.0, np.nan, 0.0], np.zeros(4), T)):
        with pytest.raises(ValueError):
            obs.update(pose, w, dt)


def test_build_observer_from_settings():
    section = ObserverSettings(smo={"k1": 4.0, "substeps": 20}, eso={"bandwidth": 3.0},
                               ekf={"q_f": 1e-3, "r_floor": 1.5e-3})
    smo = build_observer("smo", PARAMS, section, (0.0, 0.0, 0.0))
    eso = build_observer("eso", PARAMS, section, (0.0, 0.0, 0.0))
    ekf = build_observer("ekf", PARAMS, section, (1e-3, 1e-3, 2e-3))
    assert isinstance(smo, SlidingModeObserver) and smo.substeps == 20
    np.testing.assert_array_equal(smo.k1, 4.0)
    assert isinstance(eso, ExtendedStateObserver) and eso.bandwidth == 3.0
    assert isinstance(ekf, EKFObserver) and ekf.q_f == 1e-3
    # the EKF's measurement noise is the declared pose noise, never below r_floor
    np.testing.assert_array_equal(ekf.pose_std, [1.5e-3, 1.5e-3, 2e-3])
    default = build_observer("smo", PARAMS, ObserverSettings(), (0.0, 0.0, 0.0))
    np.testing.assert_array_equal(default.k3, K3)
    assert default.substeps == 10
    # the section has one table per registered observer, nothing else
    assert set(ObserverSettings.model_fields) == set(OBSERVERS) == {"smo", "eso", "ekf"}
    with pytest.raises(ValidationError, match="smo.k1"):
        ObserverSettings(smo={"k1": [1.0, 2.0]})
    with pytest.raises(ValidationError, match="substeps"):
        ExtendedStateObserver(PARAMS, substeps=0)


def test_ekf_uses_filterpy_predict_and_update():
    """The EKF runs through filterpy's predict/update: the prior is filterpy's bookkeeping
    (x_prior, P_prior) of the nonlinear propagation, and the posterior P is symmetric."""
    ekf = EKFObserver(PARAMS, pose_std=(1e-3, 1e-3, 1e-3))
    ekf.reset(np.array([0.0, 0.0, 0.3]))
    w = np.array([2.0, 1.0, 3.0, 0.5])
    x0 = np.array(ekf.ekf.x, dtype=float)
    x_expected, F = ekf.transition(x0, w, T)
    P_expected = F @ ekf.ekf.P @ F.T + ekf.process_noise(T)
    ekf.update(np.array([0.01, 0.0, 0.31]), w, T)
    np.testing.assert_allclose(ekf.ekf.x_prior, x_expected, rtol=0, atol=1e-15)
    np.testing.assert_allclose(ekf.ekf.P_prior, P_expected, rtol=1e-14)
    np.testing.assert_array_equal(ekf.ekf.P, ekf.ekf.P.T)
    assert not np.allclose(ekf.ekf.x, ekf.ekf.x_prior)  # the update moved the state


def _matrix_transition(x: np.ndarray, w: np.ndarray, dt: float):
    """The EKF's propagation and Jacobian in matrix form (module docstring of ekf.py)."""
    phi, f = x[2], x[3:6]
    v = J_R @ w + f
    phi_m = phi + 0.5 * dt * v[2]
    c, s = np.cos(phi_m), np.sin(phi_m)
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    drot = np.array([[-s, -c, 0.0], [c, -s, 0.0], [0.0, 0.0, 0.0]])
    x_new = x.copy()
    x_new[:3] = x[:3] + dt * rot @ v
    F = np.eye(6)
    dv = dt * drot @ v
    F[:3, 2] += dv
    F[:3, 3:6] = dt * rot
    F[:3, 5] += 0.5 * dt * dv
    return x_new, F


def test_ekf_transition_is_the_matrix_form_byte_for_byte():
    """The EKF's transition (entries from floats) gives, byte for byte, the state, covariance
    and filterpy's attributes of the matrix-form propagation, over a turning, disturbed run
    with pose noise."""
    _times, poses, wheel_avg, _f = truth(paper_disturbance, turning_profile)
    noisy = poses + np.random.default_rng(3).normal(0.0, [1e-3, 1e-3, 2e-3], poses.shape)
    fast = EKFObserver(PARAMS, pose_std=(1e-3, 1e-3, 2e-3))
    stock = EKFObserver(PARAMS, pose_std=(1e-3, 1e-3, 2e-3))
    stock.ekf.transition = _matrix_transition
    fast.reset(noisy[0])
    stock.reset(noisy[0])
    for k in range(1, len(noisy)):
        assert fast.update(noisy[k], wheel_avg[k - 1], T).tobytes() == \
            stock.update(noisy[k], wheel_avg[k - 1], T).tobytes()
        for name in ("x", "P", "S", "K", "y", "x_prior", "P_prior", "x_post", "P_post"):
            assert getattr(fast.ekf, name).tobytes() == getattr(stock.ekf, name).tobytes(), name


def test_wrap_angle_float_path_is_the_array_path():
    """An angle wrapped as a float (the per-update path) is the array path's number, bit for
    bit, including the branch points and the sign of zero."""
    angles = np.concatenate([np.random.default_rng(5).uniform(-40.0, 40.0, 5000),
                             [np.pi, -np.pi, 3 * np.pi, 2 * np.pi, -2 * np.pi, 0.0, -0.0, 1e-300,
                              -1e-300, np.nextafter(np.pi, 0.0), np.nextafter(-np.pi, 0.0)]])
    wrapped = wrap_angle(angles)
    assert np.all((wrapped >= -np.pi) & (wrapped < np.pi))
    as_floats = np.array([wrap_angle(float(a)) for a in angles])
    as_scalars = np.array([wrap_angle(a) for a in angles])  # numpy.float64 is a float
    assert as_floats.tobytes() == wrapped.tobytes() == as_scalars.tobytes()


def test_encoder_pose_noise():
    q = 2 * np.pi / 4096
    var = encoder_pose_noise(PARAMS, q)
    # Monte Carlo of the pose increment R J_r dtheta with independent rounding at both ends
    rng = np.random.default_rng(0)
    noise = (rng.uniform(-q / 2, q / 2, (20000, 4)) - rng.uniform(-q / 2, q / 2, (20000, 4)))
    inc = noise @ (rotation(0.4) @ J_R).T
    np.testing.assert_allclose(inc.var(axis=0), var, rtol=0.05)


def test_a_new_observer_is_a_module_and_a_registry_line():
    """The extension point: a subclass with its Settings, registered, gets its scenario table
    and builds itself from it (the same function makes the real [observer] section)."""

    class ConstantObserver(DisturbanceObserver):
        name = "const"

        class Settings(DisturbanceObserver.Settings):
            value: float = 0.0

        def __init__(self, params: RobotParams, value: float = 0.0) -> None:
            super().__init__(params)
            self.value = self.Settings(value=value).value

        def _reset(self, z: np.ndarray) -> None:
            pass

        def _update(self, z_prev, z_new, w, dt) -> np.ndarray:
            return np.full(3, self.value)

    registry = {**OBSERVERS, "const": ConstantObserver}
    section = registry_section("Section", registry)(const={"value": 0.25})
    assert set(type(section).model_fields) == {"smo", "eso", "ekf", "const"}
    obs = ConstantObserver.from_settings(PARAMS, section.const, (0.0, 0.0, 0.0))
    obs.reset(np.zeros(3))
    np.testing.assert_array_equal(obs.update(np.zeros(3), np.zeros(4), T), 0.25)
    with pytest.raises(ValidationError, match="const.value"):
        registry_section("Section", registry)(const={"value": "x"})
