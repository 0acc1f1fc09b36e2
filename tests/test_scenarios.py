"""Scenario files and their validated loader (scenarios/loader.py)."""

from __future__ import annotations

import json
import math
import pickle
from pathlib import Path

import numpy as np
import pytest
from pydantic import ValidationError

from scenarios import (
    SCENARIO_DIR,
    Expression,
    Scenario,
    ScenarioError,
    available_scenarios,
    load_scenario,
    parse_override,
    scenario_path,
)

T = np.linspace(0.0, 160.0, 1601)
MINIMAL = '[reference]\nx = "3*cos(0.1*t)"\ny = "sin(0.2*t)"\nphi = 0\n'


def write(tmp_path: Path, text: str, name: str = "case.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def eq35(t):
    return np.stack(
        [
            0.2 * np.cos(0.01 * t) + 0.035 * np.sin(0.05 * t),
            0.2 * np.sin(0.02 * t),
            0.05 * np.sin(0.01 * t),
        ],
        axis=-1,
    )


# ------------------------------------------------------------------ packaged files


def test_packaged_files_present_and_load():
    assert set(available_scenarios()) >= {"lemniscate", "lemniscate_nodist", "circle"}
    for name in available_scenarios():
        sc = load_scenario(SCENARIO_DIR / f"{name}.toml")
        assert sc.name == name
        assert sc.source is not None and sc.source.endswith(f"{name}.toml")


def test_lemniscate_eq34_eq35():
    sc = load_scenario("lemniscate")
    assert sc.simulation.duration == 160.0 and sc.simulation.step == 0.1
    assert sc.simulation.steps == 1600
    assert sc.simulation.times().shape == (1601,)
    assert (sc.plant.x0, sc.plant.y0, sc.plant.phi0) == (2.5, 0.0, 0.0)
    ref = sc.reference.evaluate(T)
    assert ref.shape == (1601, 3)
    np.testing.assert_allclose(ref[:, 0], 3 * np.cos(0.1 * T), atol=1e-14)
    np.testing.assert_allclose(ref[:, 1], np.sin(0.2 * T), atol=1e-14)
    np.testing.assert_allclose(ref[:, 2], np.pi / 2 * np.sin(0.1 * T), atol=1e-14)
    np.testing.assert_allclose(sc.disturbance.evaluate(T), eq35(T), atol=1e-14)
    assert sc.disturbance.evaluate(3.0).shape == (3,)
    vel = sc.reference.derivative(T)
    np.testing.assert_allclose(vel[:, 0], -0.3 * np.sin(0.1 * T), atol=1e-8)
    np.testing.assert_allclose(vel[:, 1], 0.2 * np.cos(0.2 * T), atol=1e-8)
    assert sc.controller.horizon == 5
    assert sc.controller.Q == (300.0, 300.0, 300.0, 50.0, 50.0, 50.0)
    assert sc.observer.smo.k1 == (5.0,) * 3 and sc.observer.smo.k3 == (0.001,) * 3


def test_lemniscate_nodist_and_circle():
    nd = load_scenario("lemniscate_nodist")
    assert np.all(nd.disturbance.evaluate(T) == 0.0)
    assert nd.reference == load_scenario("lemniscate").reference
    c = load_scenario("circle.toml")
    assert c.simulation.duration == 80.0 and c.simulation.steps == 800
    tc = np.linspace(0, 80, 801)
    ref = c.reference.evaluate(tc)
    np.testing.assert_allclose(ref[:, 0], 3 * np.cos(0.1 * tc) - 2, atol=1e-14)
    np.testing.assert_allclose(ref[:, 1], 3 * np.sin(0.1 * tc), atol=1e-14)
    np.testing.assert_allclose(ref[:, 2], np.pi / 2 * np.sin(0.1 * tc), atol=1e-14)
    # Starts on the reference's initial pose.
    np.testing.assert_allclose(c.plant.initial_state()[:3], c.reference.evaluate(0.0))
    np.testing.assert_allclose(c.disturbance.evaluate(tc), eq35(tc), atol=1e-14)


def test_scenario_path(tmp_path):
    assert scenario_path("lemniscate") == SCENARIO_DIR / "lemniscate.toml"
    assert scenario_path("circle.toml") == SCENARIO_DIR / "circle.toml"
    own = write(tmp_path, MINIMAL)
    assert scenario_path(own) == own
    assert scenario_path(str(own)) == own
    with pytest.raises(ScenarioError, match="no such scenario.*lemniscate"):
        scenario_path("lemniscat")
    with pytest.raises(ScenarioError, match="no such scenario"):
        scenario_path(tmp_path / "missing.toml")


# ------------------------------------------------------------------ defaults


def test_all_defaults(tmp_path):
    sc = load_scenario(write(tmp_path, MINIMAL))
    s = sc.simulation
    assert (s.duration, s.step, s.seed) == (160.0, 0.1, 0)
    p = sc.plant
    expected_plant = {
        "m": 20.0, "Jz": 1.6, "Jw": 0.005, "D_theta": 0.02,
        "fc1": 0.10, "fc2": 0.12, "fc3": 0.09, "fc4": 0.11, "fs": 0.0, "w_s": 0.5,
        "r": 0.05, "L": 0.35, "l": 0.25, "w_eps": 0.01, "model_variant": 0, "h_max": 0.01,
        "rel_tol": 1e-11,
        "x0": 0.0, "y0": 0.0, "phi0": 0.0, "vx0": 0.0, "vy0": 0.0, "vphi0": 0.0,
    }  # fmt: skip
    assert p.fmu_start_values() == expected_plant
    assert isinstance(p.fmu_start_values()["model_variant"], int)
    d = sc.disturbance
    assert (d.fx.text, d.fy.text, d.fw.text, d.scale) == ("0", "0", "0", 1.0)
    assert d.evaluate(T).shape == (1601, 3) and not d.evaluate(T).any()
    c = sc.controller
    assert c.horizon == 5
    assert c.Q == (300.0, 300.0, 300.0, 50.0, 50.0, 50.0)
    assert c.P == (1.0,) * 6
    assert c.R == (0.1,) * 4
    assert (c.torque_limit, c.du_max, c.v_max, c.vphi_max) == (2.0, 1.0, 2.0, 3.0)
    assert c.slack_weight == 1e4
    assert (c.discretization, c.solver) == ("zoh", "CLARABEL")
    tr = sc.trigger
    assert (tr.hetmpc.epsilon, tr.hetmpc.sigma, tr.etmpc.epsilon, tr.norm, tr.states) == (
        0.05, 0.005, 0.01, 2.0, "pose"
    )  # fmt: skip
    o = sc.observer
    assert (o.smo.k1, o.smo.k2, o.smo.k3) == ((5.0,) * 3, (5.0,) * 3, (0.001,) * 3)
    assert (o.smo.substeps, o.eso.substeps, o.eso.bandwidth) == (10, 10, 5.0)
    assert (o.ekf.q_f, o.ekf.r_floor, o.ekf.q_pose) == (1e-4, 1e-4, None)
    assert sc.sensors.pose_noise == (0.0, 0.0, 0.0)
    assert sc.sensors.encoder_counts == 0
    # The constant reference phi = 0 (a TOML number) broadcasts.
    assert sc.reference.evaluate(T)[:, 2].tolist() == [0.0] * 1601


def test_scalar_expansion_and_norm_inf(tmp_path):
    text = MINIMAL + (
        "[controller]\nR = 0.5\nsolver = 'osqp'\n"
        "[observer.smo]\nk1 = 2\nk2 = [1, 2, 3]\n"
        '[trigger]\nnorm = "inf"\n'
    )
    sc = load_scenario(write(tmp_path, text))
    assert sc.controller.R == (0.5,) * 4
    assert sc.controller.solver == "OSQP"
    assert sc.observer.smo.k1 == (2.0,) * 3 and sc.observer.smo.k2 == (1.0, 2.0, 3.0)
    assert sc.trigger.norm == math.inf
    sc = load_scenario(write(tmp_path, MINIMAL + "[trigger]\nnorm = inf\n"))
    assert sc.trigger.norm == math.inf and sc.to_dict()["trigger"]["norm"] == "inf"


# ------------------------------------------------------------------ overrides


def test_overrides():
    sc = load_scenario(
        "lemniscate",
        [
            "simulation.duration=20",
            "reference.x=3*cos(0.1*t) + 1",
            'reference.y="2*sin(0.2*t)"',
            "controller.horizon = 8",
            "sensors.pose_noise=[0.01, 0.01, 0.005]",
            "disturbance.scale=0.5",
            "trigger.norm=inf",
            "trigger.hetmpc.sigma=0.01",
            "observer.ekf.q_pose=[1e-8, 1e-8, 1e-8]",
        ],
    )
    assert sc.simulation.duration == 20.0 and sc.simulation.steps == 200
    assert sc.reference.x.text == "3*cos(0.1*t) + 1"
    assert sc.reference.x(0.0) == 4.0 and sc.reference.y(np.pi / 0.4) == pytest.approx(2.0)
    assert sc.controller.horizon == 8
    assert sc.sensors.pose_noise == (0.01, 0.01, 0.005)
    np.testing.assert_allclose(sc.disturbance.evaluate(T), 0.5 * eq35(T), atol=1e-14)
    assert sc.trigger.norm == math.inf and sc.trigger.hetmpc.sigma == 0.01
    assert sc.observer.ekf.q_pose == (1e-8,) * 3
    # The rest is untouched.
    assert sc.plant.x0 == 2.5 and sc.controller.Q[0] == 300.0


def test_parse_override_values():
    assert parse_override("a.b=1") == ("a.b", 1)
    assert parse_override(" a.b = 1.5 ") == ("a.b", 1.5)
    assert parse_override("a.b=zoh") == ("a.b", "zoh")
    assert parse_override("a.b='zoh'") == ("a.b", "zoh")
    assert parse_override("a.b=x=1") == ("a.b", "x=1")
    assert parse_override("a.b=[1,2]") == ("a.b", [1, 2])
    assert parse_override("a.b=3*cos(0.1*t)") == ("a.b", "3*cos(0.1*t)")
    with pytest.raises(ScenarioError, match="section.key=value"):
        parse_override("a.b")


def test_with_overrides_monte_carlo():
    base = load_scenario("lemniscate")
    for i in (1, 15, 30):
        trial = base.with_overrides(**{"plant.x0": 2.5 + 0.01 * i, "disturbance.scale": i / 10})
        assert trial.plant.x0 == pytest.approx(2.5 + 0.01 * i)
        np.testing.assert_allclose(trial.disturbance.evaluate(T), i / 10 * eq35(T), atol=1e-14)
        assert trial.source == base.source and trial.reference == base.reference
    assert base.disturbance.scale == 1.0  # unchanged (frozen)
    np_trial = base.with_overrides(**{"simulation.seed": np.int64(7), "plant.m": np.float32(30)})
    assert np_trial.simulation.seed == 7 and np_trial.plant.m == 30.0
    with pytest.raises(ScenarioError, match=r"lemniscate\.toml: override plant\.m: .*> 0"):
        base.with_overrides(**{"plant.m": -1.0})
    with pytest.raises(ScenarioError, match=r"override plant\.mass: unknown key"):
        base.with_overrides(**{"plant.mass": 1.0})
    with pytest.raises(ValidationError, match="frozen"):
        base.plant.x0 = 3.0  # type: ignore[misc]


# ------------------------------------------------------------------ round trip


def test_to_dict_from_dict_round_trip():
    for name in available_scenarios():
        sc = load_scenario(name, ["controller.R=0.3", "trigger.norm=1"])
        data = sc.to_dict()
        text = json.dumps(data)
        back = Scenario.from_dict(json.loads(text))
        assert back == sc
        assert back.to_dict() == data
        assert isinstance(data["reference"]["x"], str)
        assert data["controller"]["R"] == [0.3] * 4
        assert pickle.loads(pickle.dumps(sc)) == sc
    assert isinstance(sc.reference.x, Expression)


def test_from_dict_validates():
    data = load_scenario("circle").to_dict()
    data["controller"]["horizon"] = 0
    with pytest.raises(ScenarioError, match=r"circle\.toml: controller\.horizon: .*>= 1"):
        Scenario.from_dict(data)
    with pytest.raises(ScenarioError, match=r"<scenario>: reference\.x: required"):
        Scenario.from_dict({})


# ------------------------------------------------------------------ errors


BAD_FILES = [
    # (extra TOML, key that must be named, fragment of the explanation)
    ("[simulation]\nduratoin = 10\n", "simulation.duratoin", "unknown key"),
    ("[simulaton]\nduration = 10\n", "simulaton", "unknown section"),
    ('[simulation]\nduration = "long"\n', "simulation.duration", "expected a number,"),
    ("[simulation]\nduration = true\n", "simulation.duration", "boolean"),
    ("[simulation]\nstep = -0.1\n", "simulation.step", "expected a number > 0"),
    ("[simulation]\nstep = 0.3\n", "simulation.step", "divides simulation.duration"),
    ("[simulation]\nstep = 200.0\n", "simulation.step", "divides simulation.duration"),
    ("[simulation]\nseed = -1\n", "simulation.seed", "integer >= 0"),
    ("[simulation]\nseed = 1.5\n", "simulation.seed", "expected an integer"),
    ("[simulation]\nduration = nan\n", "simulation.duration", "expected a finite number"),
    ("[plant]\nm = 0\n", "plant.m", "> 0"),
    ("[plant]\nJw = -0.1\n", "plant.Jw", ">= 0"),
    ("[plant]\nfc3 = -1\n", "plant.fc3", ">= 0"),
    ("[plant]\nmodel_variant = 2\n", "plant.model_variant", "one of 0, 1"),
    ("[plant]\ntau1 = 1\n", "plant.tau1", "unknown key"),
    ("[plant]\nmodel_variant = true\n", "plant.model_variant", "one of 0, 1"),
    ("[plant]\nx0 = inf\n", "plant.x0", "finite"),
    ("[controller]\nhorizon = 0\n", "controller.horizon", "integer >= 1"),
    ("[controller]\nQ = [1, 2, 3]\n", "controller.Q", "list of 6 entries"),
    ("[controller]\nQ = [1, 2, 3, 4, 5, -6]\n", "controller.Q[5]", "number >= 0"),
    ("[controller]\nQ = 300\n", "controller.Q", "expected a list"),
    ("[controller]\nR = [0.1, 0.1, 0.1, 0]\n", "controller.R", "> 0"),
    ("[controller]\ndiscretization = 'rk4'\n", "controller.discretization", "'euler', 'zoh'"),
    ("[controller]\nsolver = 'NOPE'\n", "controller.solver", "a solver CVXPY has installed"),
    ("[trigger]\nnorm = 3\n", "trigger.norm", '1, 2 or "inf"'),
    ("[trigger]\nnorm = true\n", "trigger.norm", "boolean"),
    ("[trigger]\nstates = 'all'\n", "trigger.states", "'pose', 'full'"),
    ("[trigger.hetmpc]\nsigma = -0.1\n", "trigger.hetmpc.sigma", ">= 0"),
    ("[trigger]\nsigma = 0.1\n", "trigger.sigma", "unknown key (allowed in [trigger]: norm"),
    ("[trigger.mpc]\nepsilon = 0.1\n", "trigger.mpc", "unknown key"),
    ("[observer.smo]\nk3 = [1, 1]\n", "observer.smo.k3", "list of 3"),
    ("[observer.smo]\nsubsteps = 0\n", "observer.smo.substeps", ">= 1"),
    ("[observer]\nsmo_k1 = 5\n", "observer.smo_k1", "allowed in [observer]: smo, eso, ekf"),
    ("[observer]\nsubsteps = 5\n", "observer.substeps", "moved it to observer.smo.substeps"),
    ("[observer.ekf]\nq_pose = [1, 1, -1]\n", "observer.ekf.q_pose[2]", ">= 0"),
    ("[sensors]\npose_noise = [0, 0, -1]\n", "sensors.pose_noise", ">= 0"),
    ("[sensors]\nencoder_counts = -5\n", "sensors.encoder_counts", ">= 0"),
    ("[disturbance]\nfx = \"__import__('os').system('x')\"\n", "disturbance.fx", "not allowed"),
    ('[disturbance]\nfx = "foo*t"\n', "disturbance.fx", "name 'foo' is not allowed"),
    ("[disturbance]\nfy = [1]\n", "disturbance.fy", "expected an expression"),
    ('[disturbance]\nfw = "log(t - 1)"\n', "disturbance.fw", "not finite at t = 0"),
    ("[disturbance]\nscale = 'big'\n", "disturbance.scale", "expected a number"),
    ("[sensors]\n[sensors.extra]\na = 1\n", "sensors.extra", "unknown key"),
    ("[controller]\nQ = " + "[" * 3000 + "]" * 3000 + "\n", "bad_case.toml", "nested"),
]


@pytest.mark.parametrize(("extra", "key", "fragment"), BAD_FILES)
def test_bad_file(tmp_path, extra, key, fragment):
    path = write(tmp_path, MINIMAL + extra, name="bad_case.toml")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    message = str(info.value)
    assert "bad_case.toml" in message
    assert key in message
    assert fragment in message
    assert "\n" not in message


@pytest.mark.parametrize(
    ("reference", "key", "fragment"),
    [
        ("x = \"__import__('os')\"\ny = 0\nphi = 0\n", "reference.x", "name '__import__'"),
        ('x = "t.__class__"\ny = 0\nphi = 0\n', "reference.x", "attribute access 't.__class__'"),
        ('x = 0\ny = "foo"\nphi = 0\n', "reference.y", "name 'foo' is not allowed"),
        ('x = 0\ny = "3*"\nphi = 0\n', "reference.y", "invalid syntax"),
        ("x = 0\ny = 0\n", "reference.phi", "required key missing"),
        ('x = 0\ny = 0\nphi = "sqrt(t - 10)"\n', "reference.phi", "not finite"),
        ("x = 0\ny = 0\nphi = 0\nz = 1\n", "reference.z", "unknown key"),
    ],
)
def test_bad_reference(tmp_path, reference, key, fragment):
    path = write(tmp_path, "[reference]\n" + reference, name="ref_case.toml")
    with pytest.raises(ScenarioError) as info:
        load_scenario(path)
    message = str(info.value)
    assert "ref_case.toml" in message and key in message and fragment in message


def test_top_level_key(tmp_path):
    with pytest.raises(ScenarioError, match=r"top\.toml: seed: top-level keys are not allowed"):
        load_scenario(write(tmp_path, "seed = 1\n" + MINIMAL, name="top.toml"))


def test_missing_reference_section(tmp_path):
    with pytest.raises(ScenarioError, match=r"empty\.toml: reference\.x: required key missing"):
        load_scenario(write(tmp_path, "", name="empty.toml"))


def test_invalid_toml_and_unreadable(tmp_path):
    with pytest.raises(ScenarioError, match=r"broken\.toml: invalid TOML"):
        load_scenario(write(tmp_path, "[reference\nx = 1\n", name="broken.toml"))
    path = tmp_path / "latin1.toml"
    path.write_bytes(b'[reference]\nx = "\xe9"\n')
    with pytest.raises(ScenarioError, match=r"latin1\.toml: invalid TOML"):
        load_scenario(path)


@pytest.mark.parametrize(
    ("override", "key", "fragment"),
    [
        ("simulation.durration=20", "simulation.durration", "unknown key"),
        ("simulaton.duration=20", "simulaton.duration", "unknown section"),
        ("duration=20", "duration", "section.key"),
        ("simulation.duration.x=20", "simulation.duration.x", "is a value, not a table"),
        ("plant.x0.y=1", "plant.x0.y", "plant.x0 is a value, not a table"),
        ("simulation.duration", "simulation.duration", "section.key=value"),
        ("simulation.duration=abc", "simulation.duration", "expected a number"),
        ("simulation.step=-1", "simulation.step", "expected a number > 0"),
        ("reference.x=__import__('os')", "reference.x", "name '__import__'"),
        ("reference.x=t.__class__", "reference.x", "attribute access"),
        ("reference.x=foo", "reference.x", "name 'foo'"),
        ("controller.horizon=5.0", "controller.horizon", "expected an integer"),
        ("trigger.hetmpc.epsilon=-1", "trigger.hetmpc.epsilon", "number >= 0"),
    ],
)
def test_bad_override(override, key, fragment):
    with pytest.raises(ScenarioError) as info:
        load_scenario("lemniscate", [override])
    message = str(info.value)
    assert "lemniscate.toml" in message and key in message and fragment in message
    assert "--set" in message
