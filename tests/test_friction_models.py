"""The friction model ladder of identification (docs/design.md §6.8) on logs of the real FMU:
Coulomb + viscous on a plant without Stribeck friction, Stribeck on one with it; --friction
forces a model; the choices of the command line are the ladder's."""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd
import pytest

from identification.data import load_log
from identification.derivatives import sg_window
from identification.friction_models import FRICTION_MODELS, select_friction
from identification.identify import identify_data, parameter_toml
from mwmr.cli import build_parser, main
from mwmr.master import run_scenario
from plant_fmu.reference import RobotParams
from scenarios.loader import SCENARIO_DIR, load_scenario

TRUE = RobotParams(m=23.0, Jz=1.9, Jw=0.004, D_theta=0.03, fc=(0.08, 0.13, 0.10, 0.12))
STRIBECK = {"fs": 0.08, "w_s": 0.3}
NOISY_SENSORS = ["sensors.pose_noise=[0.001, 0.001, 0.002]", "sensors.encoder_counts=4096"]


def _fmu_log(out: Path, friction: dict[str, float], sensors: list[str] = NOISY_SENSORS
             ) -> Path:
    """The excitation experiment (60 s at 100 Hz) co-simulated with the FMU, noisy sensors
    unless ``sensors`` says otherwise."""
    plant = {**{k: v for k, v in TRUE.values().items() if k in
                ("m", "Jz", "Jw", "D_theta", "fc1", "fc2", "fc3", "fc4")}, **friction}
    overrides = [f"plant.{k}={v}" for k, v in plant.items()] + sensors
    run_scenario(load_scenario(SCENARIO_DIR / "excitation.toml", overrides), "open-loop", out,
                 progress=False)
    return out / "log.csv"


def _ladder(log: Path):
    data = load_log(log)
    fit = data.slice(0, int(round(0.75 * data.n)))   # the fit part of identify's default
    return select_friction(fit, RobotParams(), {}, sg_window(fit.dt))


@pytest.fixture(scope="module")
def coulomb_log(tmp_path_factory) -> Path:
    return _fmu_log(tmp_path_factory.mktemp("coulomb"), {})


def test_ladder_picks_coulomb_without_stribeck_friction(coulomb_log):
    model = _ladder(coulomb_log)
    sel = model.selection
    assert sel["chosen"] == model.name == "coulomb" and not sel["forced"]
    assert model.fix == {"fs": 0.0}
    bic = {n: m["bic"] for n, m in sel["models"].items()}
    assert list(bic) == list(FRICTION_MODELS)
    assert bic["coulomb"] < bic["stribeck"] < bic["viscous"]
    # the Stribeck fit finds almost nothing: its fs is a few per cent of the Coulomb torques
    assert sel["models"]["stribeck"]["fs"] < 0.01


@pytest.fixture(scope="module")
def stribeck_log(tmp_path_factory) -> Path:
    return _fmu_log(tmp_path_factory.mktemp("stribeck"), STRIBECK)


def test_ladder_picks_stribeck_on_a_stribeck_plant(stribeck_log):
    model = _ladder(stribeck_log)
    sel = model.selection
    assert model.name == "stribeck" and model.fix == {}
    assert sel["models"]["stribeck"]["bic"] < sel["models"]["coulomb"]["bic"] - 100
    # the profiled Stribeck speed and the linear estimate of fs are near the plant's
    assert model.geometry.w_s == pytest.approx(STRIBECK["w_s"], rel=0.35)
    assert model.geometry.fs == pytest.approx(STRIBECK["fs"], rel=0.15)


def test_friction_option_forces_a_model(coulomb_log, tmp_path, capsys):
    short = tmp_path / "short.csv"
    pd.read_csv(coulomb_log).iloc[:400].to_csv(short, index=False)
    out = tmp_path / "fit.json"
    assert main(["identify", str(short), "--out", str(out), "--friction", "coulomb"]) == 0
    doc = json.loads(out.read_text())
    sel = doc["model_selection"]
    assert sel["chosen"] == "coulomb" and sel["forced"] and list(sel["models"]) == ["coulomb"]
    fs = doc["parameters"]["fs"]
    assert fs["fixed"] and fs["value"] == 0.0 and "friction model 'coulomb'" in fs["reason"]
    assert all(doc["parameters"][f"fc{i}"]["identifiable"] for i in range(1, 5))
    assert "friction model: coulomb (forced" in capsys.readouterr().out
    with pytest.raises(SystemExit) as exc:                 # argparse: exit status 2
        main(["identify", str(short), "--out", str(out), "--friction", "dry"])
    assert exc.value.code == 2 and "invalid choice: 'dry'" in capsys.readouterr().err


def test_command_line_choices_are_the_ladder_and_the_holds():
    """The command line lists its choices itself (``mwmr --help`` imports no numpy)."""
    from identification.data import INPUT_HOLDS

    sub = next(a for a in build_parser()._actions if a.dest == "command")
    actions = {a.dest: a for a in sub.choices["identify"]._actions}
    assert tuple(actions["friction"].choices) == tuple(FRICTION_MODELS)
    assert tuple(actions["input_hold"].choices) == INPUT_HOLDS


def test_stribeck_speed_is_refined_by_output_error(stribeck_log):
    """The output-error fit of the Stribeck model refines w_s from its profiled value
    (0.26 rad/s on these 16 s, against the plant's 0.3): fs and w_s are recovered and their
    intervals contain the truth; the model is adequate, and w_s goes to the parameter file
    with its interval (docs/design.md §6.9)."""
    data = load_log(stribeck_log)
    result = identify_data(data.slice(0, 1600), holdout=0.0)
    assert result.model_selection["chosen"] == "stribeck"
    assert result.diagnostics.adequate, result.diagnostics.findings
    truth = {**{k: v for k, v in TRUE.values().items() if k in result.parameters}, **STRIBECK}
    for name, p in result.parameters.items():
        assert p.ci95[0] <= truth[name] <= p.ci95[1], (name, p)
    w_s, fs = result.parameters["w_s"], result.parameters["fs"]
    assert w_s.identifiable and w_s.value == pytest.approx(STRIBECK["w_s"], rel=0.02)
    assert not w_s.ci95[0] <= w_s.linear_value <= w_s.ci95[1]      # the profile is off
    assert fs.value == pytest.approx(STRIBECK["fs"], rel=0.01)
    assert result.params().w_s == w_s.value
    toml = parameter_toml(result)
    assert f"w_s = {w_s.value!r}  # rad/s, 95 % [" in toml and toml.count("w_s =") == 1


def test_a_stribeck_term_that_does_not_earn_its_place_falls_back_to_coulomb(coulomb_log,
                                                                            monkeypatch):
    """On a very long log of a plant without Stribeck friction the linear stage's BIC can
    choose the Stribeck model (errors in the measured wheel speeds near zero favour it: the
    1e6-row log of bench/bench_identify_scale.py, where the output-error fit then finds
    fs = 1e-6 +- 3e-6). Identification then goes on with the Coulomb model. BIC's choice is
    taken here on a 60 s log, where the ladder itself picks Coulomb, by choosing the
    ladder's own Stribeck fit (fs at its bound 0, which the linear stage cannot determine)."""
    import dataclasses

    import identification.identify as ident

    real = ident.select_friction

    def bic_chose_stribeck(*args, **kwargs):
        ladder = real(*args, **kwargs)
        assert ladder.name == "coulomb"
        stribeck = real(*args, **{**kwargs, "forced": "stribeck"})
        return dataclasses.replace(stribeck, fallback=ladder,
                                   selection={**ladder.selection, "chosen": "stribeck"})

    monkeypatch.setattr(ident, "select_friction", bic_chose_stribeck)
    result = identify_data(load_log(coulomb_log), refine=False)
    sel = result.model_selection
    assert sel["chosen"] == "coulomb" and "could not determine fs" in sel["fallback"]
    assert result.parameters["fs"].fixed and result.parameters["fs"].value == 0.0
    assert any("Coulomb model is used" in note for note in result.notes)
    monkeypatch.undo()
    direct = identify_data(load_log(coulomb_log), refine=False)
    for name in ("m", "Jz", "Jw", "D_theta", "fc1"):
        assert result.parameters[name].value == direct.parameters[name].value, name


def test_a_stribeck_term_the_output_error_cannot_tell_from_zero_falls_back_to_coulomb(
        tmp_path, monkeypatch):
    """On the noise-free 60 s log of a plant without Stribeck friction the linear stage
    determines a small fs (about 0.003 N m: the filter's residual near wheel reversals,
    docs/design.md §6.9), so a Stribeck model chosen by BIC (taken here as for the test
    above) is judged by the output error: one Gauss-Newton step with fs from the Coulomb
    model's output-error fit cannot tell fs from 0, and the result is that of --friction
    coulomb, bit for bit."""
    import dataclasses

    import identification.identify as ident

    data = load_log(_fmu_log(tmp_path, {}, sensors=[]))
    real = ident.select_friction

    def bic_chose_stribeck(*args, **kwargs):
        ladder = real(*args, **kwargs)
        stribeck = real(*args, **{**kwargs, "forced": "stribeck"})
        assert ladder.name == "coulomb" and stribeck.selection["models"]["stribeck"][
            "fs_estimated"]
        return dataclasses.replace(stribeck, fallback=ladder,
                                   selection={**ladder.selection, "chosen": "stribeck"})

    monkeypatch.setattr(ident, "select_friction", bic_chose_stribeck)
    result = identify_data(data, holdout=0.0)
    sel = result.model_selection
    assert sel["chosen"] == "coulomb"
    assert "could not tell fs" in sel["fallback"] and "one Gauss-Newton step" in sel["fallback"]
    assert any("Coulomb model is used" in note for note in result.notes)
    monkeypatch.undo()
    direct = identify_data(data, holdout=0.0, friction="coulomb")
    assert list(result.parameters) == list(direct.parameters)
    for name, p in direct.parameters.items():
        assert (result.parameters[name].value, result.parameters[name].ci95) == (p.value,
                                                                                 p.ci95), name
