"""``mwmr estimators``: SMO, ESO and EKF on the same data, open and closed loop."""

from __future__ import annotations

import json

import matplotlib.image
import pandas as pd
import pytest

from mwmr.cli import main
from scenarios.loader import load_scenario, scenario_path


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """The quick study (40 s of the paper's lemniscate, noise-free and 5 mm pose noise)."""
    out = tmp_path_factory.mktemp("estimators")
    assert main(["estimators", "lemniscate", "--quick", "--out", str(out), "--quiet",
                 "--workers", "2"]) == 0
    return out


def rmse(study_dir, noise: str) -> pd.DataFrame:
    rows = pd.read_csv(study_dir / "open_loop.csv")
    rows = rows[(rows.noise == noise) & (rows["shape"] == "paper")]
    return rows.pivot(index="estimator", columns="component", values="rmse")


# Convergence bounds on the noise-free paper scenario, from each estimator's lag behind the
# world-frame disturbance, which turns with the robot at <= 0.043 m/s^2 (|f| |phi_dot| +
# |f_dot|), plus one step T because the log pairs the estimate at t_k with f on [t_k, t_k+T):
# SMO: lag T/2 + 1/(K1 K2) = 0.09 s -> (0.09 + 0.1) * 0.043 = 0.008, + K3 -> 0.01 m/s;
# ESO: lag T/2 + 2/w0 = 0.45 s -> 0.55 * 0.043 = 0.024 -> 0.03 m/s;
# EKF: f modelled in the body frame, no turning lag; the SMO's bound holds a fortiori.
# fw does not turn (rate 5e-4 rad/s^2): 2e-3 rad/s for all three.
BOUNDS = {"smo": 0.01, "eso": 0.03, "ekf": 0.01}


@pytest.mark.parametrize("estimator", ["smo", "eso", "ekf"])
def test_all_converge_noise_free(study, estimator):
    r = rmse(study, "0mm").loc[estimator]
    assert r["fx"] < BOUNDS[estimator] and r["fy"] < BOUNDS[estimator], r.to_dict()
    assert r["fw"] < 2e-3, r.to_dict()


def test_ekf_beats_paper_smo_with_5mm_noise(study):
    r = rmse(study, "5mm")
    for comp in ("fx", "fy", "fw"):
        assert r.loc["ekf", comp] < r.loc["smo", comp], comp


def test_summary_and_outputs(study):
    summary = json.loads((study / "summary.json").read_text())
    assert {"open_loop", "closed_loop"} <= set(summary)
    closed = pd.read_csv(study / "closed_loop.csv")
    assert set(closed.estimator) == {"smo", "smo-tuned", "eso", "ekf"}
    assert {"triggers", "iae_x", "iae_y", "ise_x"} <= set(closed.columns)
    opened = pd.read_csv(study / "open_loop.csv")
    assert {"rmse", "settling_s", "chattering_per_s", "cpu_us_per_update"} <= set(opened.columns)
    assert (opened.cpu_us_per_update > 0).all()
    # --quick: the paper disturbance at 0 and 5 mm noise; 4 estimators, 3 components each
    assert len(closed) == 2 * 4 and set(closed.noise) == {"0mm", "5mm"}
    assert len(opened) == 2 * 4 * 3 and set(opened["shape"]) == {"paper"}
    # 40 s at T = 0.1 s is 400 steps: at least one solve per Np = 5 steps, at most every step
    assert closed.triggers.between(400 // 5, 400).all(), closed.triggers.tolist()
    # the figure: a PNG that decodes, a readable size, coloured data lines on it
    png = study / "estimates_5mm_paper.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    img = matplotlib.image.imread(png)
    assert img.ndim == 3 and min(img.shape[:2]) >= 300, img.shape
    rgb = img[..., :3]
    assert (rgb.max(axis=-1) - rgb.min(axis=-1) > 0.2).sum() > 100  # 0 on empty axes


def test_same_seed_same_summary(tmp_path):
    scenario = load_scenario(scenario_path("lemniscate"), ["simulation.duration=8",
                                                           "simulation.seed=7"])
    from mwmr.estimators import estimator_study

    a = estimator_study(scenario, tmp_path / "a", progress=False, quick=True, workers=1)
    b = estimator_study(scenario, tmp_path / "b", progress=False, quick=True, workers=1)

    def without_cpu(summary):  # CPU time per update is a measurement of this machine
        return [{k: v for k, v in row.items() if k != "cpu_us_per_update"}
                for row in summary["open_loop"]], summary["closed_loop"]

    assert without_cpu(a) == without_cpu(b)


def test_estimate_stats_definitions():
    import numpy as np

    from mwmr.estimators import estimate_stats

    t = np.arange(0.0, 10.0, 0.1)
    truth = np.zeros((100, 3))
    est = np.zeros((100, 3))
    est[:12, 0] = 1.0  # 1.2 s outside the band at the start
    est[50:53, 0] = 1.0  # and 0.3 s later
    s = estimate_stats(t, est, truth)["fx"]
    assert s["settling_s"] == pytest.approx(1.2)
    assert s["rmse"] == pytest.approx(np.sqrt(3 / 50))  # samples from 5 s on: 3 of 50
    assert s["chattering_per_s"] == pytest.approx(3.0 / 9.9)  # total variation 3 over 9.9 s
