"""Identification (docs/design.md §6): accuracy, verdicts, bad logs, files, closed loop.

The accuracy tests identify from logs of the real FMU: ``scenarios/excitation.toml`` played
open loop by the co-simulation master (:func:`fmu_log`), with the scenario's ``[sensors]``
noise and encoder quantization. Tests of the equations themselves use logs integrated with
``plant_fmu.reference.simulate`` (:func:`simulate_log` + :func:`make_log`).
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import replace
from pathlib import Path

import matplotlib.image
import numpy as np
import pandas as pd
import pytest

from identification.data import IdentificationError, from_frame, load_log
from identification.derivatives import acceleration_kernel, sg, sg_window, wheel_kinematics
from identification.identify import format_table, identify
from identification.output_error import EXP_FLOOR, OE_NAMES, BodySimulator
from identification.regression import PARAM_NAMES, build_regressor, default_values
from identification.validate import nrmse
from mwmr.cli import main
from mwmr.identify import write_results
from mwmr.master import run_scenario
from mwmr.params import load_params
from plant_fmu.reference import (
    Friction,
    RobotParams,
    mass_matrix,
    rotation,
    simulate,
    wheel_matrix,
)
from scenarios import SCENARIO_DIR, load_scenario

TRUE = RobotParams(m=23.0, Jz=1.9, Jw=0.004, D_theta=0.03, fc=(0.08, 0.13, 0.10, 0.12))
TORQUE_LIMIT = 2.0
LOG_COLUMNS = ["time", "x", "y", "phi", "vx", "vy", "vphi", "tau1", "tau2", "tau3", "tau4",
               "w1", "w2", "w3", "w4", "theta1", "theta2", "theta3", "theta4", "fx", "fy",
               "fw"]


# --------------------------------------------------------------------------- log helpers


def excitation_torques(times: np.ndarray) -> np.ndarray:
    """The [excitation] program of scenarios/excitation.toml at ``times``, (N, 4), clipped
    to the torque limit as the open-loop controller does."""
    exc = load_scenario(SCENARIO_DIR / "excitation.toml").excitation
    tau = np.column_stack([exc.tau1(times), exc.tau2(times), exc.tau3(times),
                           exc.tau4(times)])
    return np.clip(tau, -TORQUE_LIMIT, TORQUE_LIMIT)


def simulate_log(params: RobotParams, tau: np.ndarray, step: float,
                 disturbance: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Times (N,) and plant states (N, 10) for torques (N, 4) and an optional body-frame
    disturbance (N, 3); row k's inputs act on [t_k, t_k+1) (the last row's are logged but act
    after the log ends)."""
    times = np.arange(len(tau)) * step
    f = np.zeros((len(tau), 3)) if disturbance is None else disturbance
    states = simulate(params, times, tau[:-1], f[:-1], np.zeros(10), rtol=1e-10, atol=1e-12)
    return times, states


def make_log(times: np.ndarray, tau: np.ndarray, states: np.ndarray, params: RobotParams, *,
             pose_noise: tuple[float, float, float] | None = None,
             encoder_counts: int | None = None, seed: int = 0) -> pd.DataFrame:
    """A DataFrame with the master's log columns; optional pose noise and quantization
    ``theta_q = round(theta / (2 pi / counts)) * (2 pi / counts)``."""
    rng = np.random.default_rng(seed)
    pose = states[:, 0:3].copy()
    if pose_noise is not None:
        pose += rng.standard_normal(pose.shape) * np.asarray(pose_noise)
    theta = states[:, 6:10].copy()
    if encoder_counts:
        q = 2 * np.pi / encoder_counts
        theta = np.round(theta / q) * q
    w = np.array([wheel_matrix(s[2], params.a) @ s[3:6] / params.r for s in states])
    cols = {"time": times, "x": pose[:, 0], "y": pose[:, 1], "phi": pose[:, 2],
            "vx": states[:, 3], "vy": states[:, 4], "vphi": states[:, 5]}
    cols.update({f"tau{i + 1}": tau[:, i] for i in range(4)})
    cols.update({f"w{i + 1}": w[:, i] for i in range(4)})
    cols.update({f"theta{i + 1}": theta[:, i] for i in range(4)})
    cols.update({k: np.zeros(len(times)) for k in ("fx", "fy", "fw")})
    return pd.DataFrame(cols)[LOG_COLUMNS]


def write_log(frame: pd.DataFrame, path: Path) -> Path:
    frame.to_csv(path, index=False, float_format="%.12g")
    return path


@pytest.fixture(scope="module")
def excitation_run():
    """60 s at 100 Hz of the excitation program on the TRUE robot."""
    step = 0.01
    tau = excitation_torques(np.arange(6000) * step)
    times, states = simulate_log(TRUE, tau, step)
    return times, tau, states


TRUE_PLANT = [f"plant.{k}={v}" for k, v in TRUE.values().items()
              if k in ("m", "Jz", "Jw", "D_theta", "fc1", "fc2", "fc3", "fc4")]
NOISY_SENSORS = ["sensors.pose_noise=[0.001, 0.001, 0.002]", "sensors.encoder_counts=4096"]


def fmu_log(out: Path, overrides: list[str] = ()) -> Path:
    """The excitation experiment on the TRUE robot, co-simulated with the real FMU."""
    scenario = load_scenario(SCENARIO_DIR / "excitation.toml", [*TRUE_PLANT, *overrides])
    run_scenario(scenario, "open-loop", out, progress=False)
    return out / "log.csv"


@pytest.fixture(scope="module")
def clean_result(tmp_path_factory):
    return identify(fmu_log(tmp_path_factory.mktemp("clean")))


@pytest.fixture(scope="module")
def noisy_log(tmp_path_factory):
    path = fmu_log(tmp_path_factory.mktemp("noisy"), NOISY_SENSORS)
    return path, pd.read_csv(path)


@pytest.fixture(scope="module")
def noisy_result(noisy_log):
    return identify(noisy_log[0])


def truth(name: str) -> float:
    return float(default_values(TRUE)[PARAM_NAMES.index(name)])


# --------------------------------------------------------------------------- equations


def test_body_rows_equal_world_equation_of_design_section_6():
    """The regressor rows are R(phi)^T times the world-frame equation of docs/design.md §6."""
    rng = np.random.default_rng(3)
    p = replace(TRUE, fs=0.05, w_s=0.3)    # with the Stribeck term (docs/design.md §2.3)
    r, a = p.r, p.a
    phi, u, ud = rng.normal(), 0.01 * rng.normal(size=3), rng.normal(size=3)
    tau = rng.normal(size=4)
    R = rotation(phi)
    v = R @ u
    s_u = np.array([-u[2] * u[1], u[2] * u[0], 0.0])
    vdot = R @ (ud + s_u)                         # d/dt (R u)
    F = wheel_matrix(phi, a)
    dF = (wheel_matrix(phi + 1e-7, a) - wheel_matrix(phi - 1e-7, a)) / 2e-7 * v[2]
    w = F @ v / r
    fc = (np.asarray(p.fc) + p.fs * np.exp(-(w / p.w_s) ** 2)) * np.tanh(w / p.w_eps)
    lhs = F.T @ tau / r
    rhs = (mass_matrix(p) @ vdot + p.Jw / r**2 * F.T @ dF @ v + F.T @ (p.D_theta * w + fc) / r)
    # body rows at constant motion (no filtering effect): build from a 1-sample "log"
    f0 = wheel_matrix(0.0, a)
    row = np.zeros((3, len(PARAM_NAMES)))
    row[0:2, 0] = (ud + s_u)[0:2]
    row[2, 1] = ud[2]
    row[:, 2] = 4.0 / r**2 * np.array([ud[0], ud[1], a**2 * ud[2]])
    row[:, 3] = f0.T @ (f0 @ u / r) / r
    wb = f0 @ u / r
    row[:, 4:8] = f0.T * np.tanh(wb / p.w_eps)[None, :] / r
    row[:, 8] = f0.T @ (np.exp(-(wb / p.w_s) ** 2) * np.tanh(wb / p.w_eps)) / r
    assert np.allclose(row @ default_values(p), R.T @ rhs, rtol=1e-9, atol=1e-9)
    assert np.allclose(R.T @ lhs, f0.T @ tau / r)


def test_regressor_exact_on_noise_free_log(excitation_run):
    """Consistent filtering keeps A theta = b nearly exact through friction reversals."""
    times, tau, states = excitation_run
    reg = build_regressor(states[:1500, 6:10], tau[:1500], 0.01, TRUE)
    res = reg.A @ default_values(TRUE) - reg.b
    assert np.sqrt(np.mean(res**2)) < 0.01 * np.sqrt(np.mean(reg.b**2))


def test_acceleration_kernel_reproduces_sg_second_derivative():
    dt, window = 0.01, 15
    g = acceleration_kernel(window, dt)
    assert np.isclose(np.trapezoid(g, dx=dt), 1.0) and np.all(g >= 0)
    t = np.arange(200) * dt
    theta = np.sin(3 * t) + 0.2 * t**2
    est = sg(theta, dt, window, 2)[100]
    s = np.linspace(-7 * dt, 7 * dt, 20001)
    acc = -9 * np.sin(3 * (t[100] + s)) + 0.4
    exact = np.trapezoid(np.interp(s, np.arange(-7, 8) * dt, g) * acc, s)
    assert est == pytest.approx(exact, rel=1e-6)


def test_body_simulator_matches_reference():
    """The vectorized body-frame RK4 integrates the equations of reference.py."""
    rng = np.random.default_rng(5)
    p = TRUE
    sim = BodySimulator(p)
    for variant in (0, 1):
        q = replace(p, model_variant=variant)
        for _ in range(3):
            phi, v = rng.normal(), rng.normal(size=3) * [0.5, 0.5, 1.0]
            tau = rng.uniform(-1.5, 1.5, 4)
            y = np.zeros((6, 1))
            u = rotation(phi).T @ v
            y[0:3, 0] = u
            prm = BodySimulator(q).params(default_values(q)[None])
            dy = BodySimulator(q)._rates(y, tau[:, None], prm)[:, 0]
            # the world-frame form of docs/design.md §2.2, written out here
            F = wheel_matrix(phi, q.a)
            w = F @ v / q.r
            net = tau - q.D_theta * w - np.asarray(q.fc) * np.tanh(w / q.w_eps)
            k = 4.0 * q.Jw / q.r**2
            c = 1.0 if variant == 1 else k / (q.m + k)
            vdot = (F.T @ net / q.r) / np.diag(mass_matrix(q)) \
                - c * v[2] * np.array([v[1], -v[0], 0.0])
            udot = rotation(phi).T @ vdot - np.array([-v[2] * u[1], v[2] * u[0], 0.0])
            assert np.allclose(dy[0:3], udot, rtol=1e-12, atol=1e-12), variant
    times = np.arange(101) * 0.01
    tau = rng.uniform(-1, 1, (100, 4))
    ref = simulate(p, times, tau, np.zeros((100, 3)), np.r_[0, 0, 0.3, 0.2, -0.1, 0.5,
                                                               np.zeros(4)])
    u0 = rotation(0.3).T @ np.array([0.2, -0.1, 0.5])
    errors = []
    for n_sub in (20, 40):      # random torques: many reversals in the stiff region w ~ 0
        out = sim.simulate(default_values(p)[None], u0[:, None, None], tau[:, :, None], 0.01,
                           n_sub)[:, :, 0, 0]
        theta = out[:, 3:6] @ (wheel_matrix(0.0, p.a) / p.r).T
        errors.append(np.abs(theta - ref[:, 6:10]).max())
        assert np.allclose(out[:, 8] + 0.3, ref[:, 2], atol=10 * errors[-1])
    assert errors[1] < 1e-5 and errors[1] < errors[0] / 8      # converges at 4th order


def test_body_simulator_rates_with_stribeck_friction_match_reference():
    """The simulator's rates, with the batch's constants folded in (docs/design.md §6.10),
    are those of reference.py's BodyDynamics and Friction for a batch of parameter sets with
    Stribeck terms and yaw disturbances, also where exp(-(w / w_s)^2) underflows (its
    exponent floored at EXP_FLOOR)."""
    rng = np.random.default_rng(11)
    n = 6
    values = np.tile(np.r_[default_values(TRUE), 0.3], (n, 1))          # OE_NAMES order
    values[:, :4] *= rng.uniform(0.5, 2.0, (n, 4))
    values[:, 4:8] = rng.uniform(0.0, 0.2, (n, 4))
    values[:, 8] = [0.0, 0.05, 0.08, 0.1, 0.02, 0.0]                    # fs
    values[:, 9] = rng.uniform(0.03, 1.0, n)                            # w_s
    for variant in (0, 1):
        q = replace(TRUE, model_variant=variant)
        sim = BodySimulator(q)
        y = rng.normal(size=(6, n)) * [[0.5], [0.5], [1.0], [1.0], [1.0], [1.0]]
        y[:, 0] *= 1e-3                                  # slow wheels: Coulomb's stiff region
        tau = rng.uniform(-1.5, 1.5, (4, n))
        fw = rng.normal(size=n) * 0.1
        dy = sim._rates(y, tau, sim.params(values), fw)
        by_name = dict(zip(OE_NAMES, values.T, strict=True))
        friction = Friction.from_values(by_name, q.w_eps, by_name["w_s"])
        w = sim.dynamics.wheel_speeds(y[0:3])
        assert np.any((w / by_name["w_s"]) ** 2 > -EXP_FLOOR)         # exp underflows
        m_c, inv_mt, inv_jt = sim.dynamics.inertia(by_name["m"], by_name["Jz"], by_name["Jw"],
                                                   variant == 1)
        udot = sim.dynamics.rates(y[0:3], tau, m_c, inv_mt, inv_jt, friction)
        udot[0] += fw * y[1]
        udot[1] -= fw * y[0]
        np.testing.assert_allclose(dy[0:3], udot, rtol=1e-12, atol=1e-12 * np.abs(udot).max())
        np.testing.assert_array_equal(dy[3:6], y[0:3])


# --------------------------------------------------------------------------- accuracy


def test_noise_free_log_within_0_001_percent(clean_result):
    # The README's claim for a noise-free FMU log: all 8 parameters within 0.001 % (1e-5
    # relative), asserted as claimed. The fit is deterministic (no noise, fixed FMU, fixed
    # seedless solver), so there is no run-to-run scatter to allow for; what remains is the
    # error floor of the FMU's integrator against the output-error RK4 and the SG filter:
    # measured 7.5e-6 (Jz), 5.7e-6 (Jw), <= 1e-6 for the others, 1.3x under the claim.
    for name, p in clean_result.parameters.items():
        if p.fixed:   # fs: the friction ladder chose Coulomb + viscous (no Stribeck term)
            assert name == "fs" and p.value == 0.0
            continue
        assert p.identifiable, (name, p.reason)
        assert p.value == pytest.approx(truth(name), rel=1e-5), name
        # intervals from the residuals that remain (integration error), not zero width,
        # and wide enough for the truth (the nominal white-noise ones miss it for 6 of 8)
        assert p.ci95[0] < truth(name) < p.ci95[1], (name, p.ci95)
    assert clean_result.output_error is not None and clean_result.output_error.success
    assert all(v > 99.0 for v in clean_result.validation.nrmse.values())
    assert clean_result.notes == []


def test_noisy_log_accuracy_and_intervals(noisy_result):
    tol = {"m": 0.03, "Jz": 0.05, "D_theta": 0.10, "fc1": 0.15, "fc2": 0.15, "fc3": 0.15,
           "fc4": 0.15}
    p = noisy_result.parameters
    for name, rel in tol.items():
        assert p[name].identifiable, (name, p[name].reason)
        assert p[name].value == pytest.approx(truth(name), rel=rel), name
        lo, hi = p[name].ci95
        assert lo <= truth(name) <= hi, (name, p[name].value, p[name].ci95)
    jw = p["Jw"]
    assert (not jw.identifiable) or jw.value == pytest.approx(truth("Jw"), rel=0.25)
    if jw.identifiable:
        assert jw.ci95[0] <= truth("Jw") <= jw.ci95[1]
    assert noisy_result.notes == []          # no disturbance detected, no poor fit
    fits = noisy_result.validation.nrmse
    assert min(fits[f"w{i}"] for i in range(1, 5)) > 95.0
    assert min(fits[k] for k in ("x", "y", "phi")) > 90.0


def test_fix_holds_parameter(noisy_log):
    frame = noisy_log[1].iloc[:2000]
    res = identify(write_log(frame, noisy_log[0].with_name("short.csv")),
                   fix={"Jw": 0.004})
    jw = res.parameters["Jw"]
    assert jw.fixed and jw.value == 0.004 and jw.ci95 == (0.004, 0.004)
    assert res.output_error is not None and not res.output_error.fitted[PARAM_NAMES.index("Jw")]
    assert res.parameters["m"].value == pytest.approx(truth("m"), rel=0.03)
    with pytest.raises(IdentificationError, match="cannot fix 'r'"):
        identify(noisy_log[0], fix={"r": 0.05})


def test_translation_only_is_flagged(tmp_path):
    """Only the [1,1,1,1] pattern: no rotation, so Jz and the m/Jw split are not
    identifiable; they are flagged rather than printed as numbers."""
    step = 0.01
    t = np.arange(1500) * step
    c = 0.6 * np.sin(2 * np.pi * 0.2 * t) + 0.2 * np.sin(2 * np.pi * 0.9 * t)
    tau = np.column_stack([c, c, c, c])
    times, states = simulate_log(replace(TRUE, fc=(0.1, 0.1, 0.1, 0.1)), tau, step)
    frame = make_log(times, tau, states, TRUE, pose_noise=(1e-3, 1e-3, 2e-3),
                     encoder_counts=4096)
    res = identify(write_log(frame, tmp_path / "trans.csv"))
    p = res.parameters
    assert not p["Jz"].identifiable and not p["Jw"].identifiable
    assert not p["m"].identifiable and "Jw" in p["m"].reason
    assert p["D_theta"].identifiable
    assert p["D_theta"].value == pytest.approx(truth("D_theta"), rel=0.10)
    text = format_table(res)
    assert "Jz" in text and "no (" in text


def test_yaw_disturbance_is_estimated_and_modelled(tmp_path):
    """A yaw disturbance turns the body under the wheel-driven velocity, so it changes the
    wheel speeds too; it is estimated from heading vs encoders and put into the model."""
    step = 0.01
    t = np.arange(1200) * step
    tau = excitation_torques(t)
    f = np.column_stack([0.1 + 0 * t, 0.05 * np.sin(0.2 * t), 0.2 * np.sin(0.3 * t) + 0.1])
    times, states = simulate_log(TRUE, tau, step, f)
    frame = make_log(times, tau, states, TRUE)
    res = identify(write_log(frame, tmp_path / "dist.csv"))
    assert any("yaw disturbance detected" in n for n in res.notes)
    for name, p in res.parameters.items():
        assert p.identifiable, (name, p.reason)
        assert p.value == pytest.approx(truth(name), rel=0.01), name
    assert min(res.validation.nrmse[f"w{i}"] for i in range(1, 5)) > 99.0


# --------------------------------------------------------------------------- bad logs


def small_frame(n: int = 400) -> pd.DataFrame:
    t = np.arange(n) * 0.01
    cols = {"time": t, "x": 0 * t, "y": 0 * t, "phi": 0 * t}
    cols.update({f"tau{i}": 0.5 * np.sin(t + i) for i in range(1, 5)})
    cols.update({f"theta{i}": np.sin(t + i) for i in range(1, 5)})
    return pd.DataFrame(cols)


def test_missing_columns_are_listed(tmp_path):
    path = write_log(small_frame().drop(columns=["theta2", "phi"]), tmp_path / "a.csv")
    with pytest.raises(IdentificationError) as exc:
        load_log(path)
    msg = str(exc.value)
    assert str(path) in msg and "theta2" in msg and "phi" in msg and "missing" in msg


def test_column_mapping(tmp_path):
    frame = small_frame().rename(columns={"time": "t", "theta1": "enc1"})
    path = write_log(frame, tmp_path / "b.csv")
    data = load_log(path, {"t": "time", "enc1": "theta1"})
    assert data.n == 400 and data.dt == pytest.approx(0.01)
    with pytest.raises(IdentificationError, match="unknown name"):
        load_log(path, {"t": "tiem"})


def test_nan_names_column_and_row(tmp_path):
    frame = small_frame()
    frame.loc[17, "tau3"] = np.nan
    with pytest.raises(IdentificationError, match=r"'tau3'.*row 17"):
        load_log(write_log(frame, tmp_path / "c.csv"))
    frame = small_frame()
    frame.loc[5, "x"] = np.inf
    with pytest.raises(IdentificationError, match=r"'x'.*row 5"):
        from_frame(frame)


def test_time_checks(tmp_path):
    frame = small_frame()
    frame.loc[50, "time"] = frame.loc[48, "time"]
    with pytest.raises(IdentificationError, match="not strictly increasing.*row 50"):
        load_log(write_log(frame, tmp_path / "d.csv"))
    frame = small_frame()
    frame.loc[100:, "time"] += 0.005
    with pytest.raises(IdentificationError, match="non-uniform time step"):
        from_frame(frame)


def test_too_few_samples(tmp_path):
    with pytest.raises(IdentificationError, match="too few samples.*at least 200"):
        load_log(write_log(small_frame(120), tmp_path / "e.csv"))


def test_zero_torques_are_an_error(tmp_path):
    frame = small_frame()
    for i in range(1, 5):
        frame[f"tau{i}"] = 0.0
    with pytest.raises(IdentificationError, match="no excitation: all torques"):
        identify(write_log(frame, tmp_path / "f.csv"))


def test_torques_that_move_nothing_are_an_error(tmp_path):
    frame = small_frame()
    c = 0.5 * np.sin(frame["time"])
    for i, s in enumerate((1, 1, -1, -1), start=1):
        frame[f"tau{i}"] = s * c
        frame[f"theta{i}"] = 0.0
    with pytest.raises(IdentificationError, match="no excitation"):
        identify(write_log(frame, tmp_path / "g.csv"))


def test_unreadable_file(tmp_path):
    with pytest.raises(IdentificationError, match="no such file"):
        load_log(tmp_path / "nope.csv")


# --------------------------------------------------------------------------- files


def test_json_matches_schema_and_toml_loads(noisy_result, tmp_path):
    out = tmp_path / "res" / "params.json"
    write_results(noisy_result, out)
    doc = json.loads(out.read_text())
    assert set(doc) == {"parameters", "model_selection", "validation", "diagnostics"}
    assert doc["model_selection"]["chosen"] == "coulomb"          # no Stribeck in the plant
    diag = doc["diagnostics"]
    assert diag["model_adequate"] is True and diag["findings"] == []
    for name, entry in diag["outputs"].items():
        assert entry["whiteness_p"] >= diag["whiteness_p_limit"], name
        assert 0.0 <= entry["cross_correlation_max"] <= entry["cross_correlation_limit"]
        assert 90.0 < entry["fit_percent"] <= 100.0, name
    assert (out.parent / diag["plot"]).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert set(doc["parameters"]) == set(PARAM_NAMES)
    for name, entry in doc["parameters"].items():
        assert isinstance(entry["value"], float), name
        assert isinstance(entry["identifiable"], bool)
        lo, hi = entry["ci95"]
        assert isinstance(lo, float) and isinstance(hi, float)
        # the file holds the fit's own interval, and (identifiable) it contains the truth
        assert (entry["value"], lo, hi) == (noisy_result.parameters[name].value,
                                            *noisy_result.parameters[name].ci95), name
        if entry["fixed"]:    # fs: not in the friction model the ladder chose
            assert entry["ci95_nominal"] == [None, None] and lo == hi == 0.0, name
            continue
        nlo, nhi = entry["ci95_nominal"]
        assert lo <= nlo <= nhi <= hi, name           # the reported one is never narrower
        assert (not entry["identifiable"]) or lo <= truth(name) <= hi, (name, lo, hi)
        assert "reason" in entry
    val = doc["validation"]
    assert set(val["nrmse_percent"]) == {"w1", "w2", "w3", "w4", "x", "y", "phi"}
    plot = out.parent / val["plot"]
    assert plot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = matplotlib.image.imread(plot)
    assert img.ndim == 3 and min(img.shape[:2]) >= 300, img.shape
    rgb = img[..., :3]  # coloured pixels: the data lines (0 on empty axes, black and grey)
    assert (rgb.max(axis=-1) - rgb.min(axis=-1) > 0.2).sum() > 100
    toml_path = out.with_suffix(".toml")
    data = tomllib.loads(toml_path.read_text())
    identifiable = {n for n, e in doc["parameters"].items() if e["identifiable"]}
    assert set(data) == identifiable
    assert all(isinstance(v, float) for v in data.values())
    params = load_params(toml_path, RobotParams())
    assert params.m == pytest.approx(doc["parameters"]["m"]["value"])
    assert not list(out.parent.glob(".*"))          # no temporary files left behind
    assert "m" in format_table(noisy_result)


def test_nrmse_definition():
    y = np.array([0.0, 1.0, 2.0, 3.0])
    assert nrmse(y, y) == 100.0
    assert nrmse(y, np.full(4, 1.5)) == pytest.approx(0.0)
    assert math.isnan(nrmse(np.ones(3), np.ones(3)))


def test_sg_window_from_rate():
    assert sg_window(0.01) == 15 and sg_window(0.1) == 5 and sg_window(0.001) % 2 == 1
    kin = wheel_kinematics(np.outer(np.arange(100) * 0.01, np.ones(4)), 0.01, TRUE)
    assert np.allclose(kin.w, 1.0) and np.allclose(kin.wdot, 0.0, atol=1e-9)


def test_quantization_step_detection(noisy_log, excitation_run):
    from identification.output_error import quantization_step

    frame = noisy_log[1]
    theta = frame[[f"theta{i}" for i in range(1, 5)]].to_numpy()
    assert quantization_step(theta) == pytest.approx(2 * np.pi / 4096, rel=1e-9)
    assert quantization_step(excitation_run[2][:, 6:10]) is None


# --------------------------------------------------------------------------- closing the loop


def test_identified_parameters_track_like_true_ones(noisy_log, tmp_path):
    """SMO-HETMPC on the lemniscate, plant = TRUE robot; the controller's model from
    ``mwmr identify`` (noisy log) against one with the true parameters: IAE within 10 %."""
    params_json = tmp_path / "id" / "params.json"
    assert main(["identify", str(noisy_log[0]), "--out", str(params_json)]) == 0
    scenario = load_scenario(SCENARIO_DIR / "lemniscate.toml", TRUE_PLANT)
    identified = load_params(params_json.with_suffix(".toml"), RobotParams())
    with_true = run_scenario(scenario, "smo-hetmpc", params=TRUE, progress=False).metrics
    with_id = run_scenario(scenario, "smo-hetmpc", params=identified, progress=False).metrics
    for axis in ("x", "y"):
        assert with_id["iae"][axis] == pytest.approx(with_true["iae"][axis], rel=0.10), axis


@pytest.mark.parametrize("edit, reason", [
    (lambda f: f.drop(columns=["theta3"]), "theta3"),
    (lambda f: f.assign(tau2=f.tau2.where(f.index != 50, np.nan)), "tau2"),
    (lambda f: f.assign(time=f.time[::-1].to_numpy()), "time"),
    (lambda f: f.iloc[:20], "samples"),
    (lambda f: f.assign(tau1=0.0, tau2=0.0, tau3=0.0, tau4=0.0), "excit"),
])
def test_bad_logs_exit_2(noisy_log, tmp_path, capsys, edit, reason):
    bad = write_log(edit(noisy_log[1]), tmp_path / "bad.csv")
    assert main(["identify", str(bad), "--out", str(tmp_path / "o.json")]) == 2
    err = capsys.readouterr().err
    assert "bad.csv" in err and reason in err.lower(), err
    assert not (tmp_path / "o.json").exists()


def test_wrong_units_are_refused_and_can_be_declared(noisy_log, tmp_path, capsys):
    """An excitation log with angles in degrees or time in milliseconds is refused before
    any fit (it once gave m = 0.006 kg, "identifiable: yes"); declared, it gives the
    estimates of the log in SI units."""
    path, frame = noisy_log
    angles = ["theta1", "theta2", "theta3", "theta4", "phi"]
    deg = frame.assign(**{c: np.degrees(frame[c]) for c in angles})
    ms = frame.assign(time=frame["time"] * 1000.0)
    deg_path, ms_path = write_log(deg, tmp_path / "deg.csv"), write_log(ms, tmp_path / "ms.csv")
    out = tmp_path / "fit.json"
    assert main(["identify", str(deg_path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "rad/s" in err and "--angle-unit rad | deg; now rad" in err
    assert main(["identify", str(ms_path), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "sample time is 10 s" in err and "--time-unit s | ms | us; now s" in err
    assert not out.exists() and not out.with_suffix(".toml").exists()
    # declared units: the same data as the SI log, to the 12 digits write_log keeps
    si = load_log(path)
    for log in (load_log(deg_path, angle_unit="deg"), load_log(ms_path, time_unit="ms")):
        np.testing.assert_allclose(log.theta, si.theta, rtol=1e-11, atol=1e-12)
        np.testing.assert_allclose(log.pose, si.pose, rtol=1e-11, atol=1e-12)
        assert log.dt == pytest.approx(si.dt, rel=1e-11)
    with pytest.raises(IdentificationError, match="--angle-unit 'grad': expected one of rad"):
        load_log(path, angle_unit="grad")
