"""The paper's comparison on its lemniscate (Table 1, Figs. 2-6) and the repeated trials
of eq. (36) (Table 2, Fig. 7): ``mwmr compare`` and ``mwmr montecarlo``."""

from __future__ import annotations

import json

import matplotlib.image
import numpy as np
import pandas as pd
import pytest

from mwmr.cli import main
from mwmr.montecarlo import mean_ci95, montecarlo
from scenarios.loader import load_scenario, scenario_path

OBSERVER_BASED = ("eso-etmpc", "smo-hetmpc", "ekf-hetmpc")


def assert_png_figure(path, min_side=300):
    """path is a PNG that decodes, at least min_side pixels a side, with data drawn on it:
    coloured pixels (axes, ticks, grid and text are black or grey, 0 coloured pixels on
    empty axes; any drawn data line is hundreds)."""
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", path
    img = matplotlib.image.imread(path)
    assert img.ndim == 3 and min(img.shape[:2]) >= min_side, (path, img.shape)
    rgb = img[..., :3]
    assert (rgb.max(axis=-1) - rgb.min(axis=-1) > 0.2).sum() > 100, path


def test_compare_writes_summary_table_and_figures(paper_comparison_dir, paper_comparison,
                                                 paper_comparison_logs):
    assert set(paper_comparison) == {"mpc", "etmpc", "hetmpc", "eso-etmpc", "smo-hetmpc",
                                     "ekf-hetmpc"}
    table = pd.read_csv(paper_comparison_dir / "table1.csv", index_col="controller")
    # Recomputed from each run's log.csv (docs/design.md §5.3): TT = number of solves, IAE = sum of
    # |true pose - reference| T, with T from the scenario.
    step = load_scenario(scenario_path("lemniscate")).simulation.step
    solves = {n: int(log.triggered.sum()) for n, log in paper_comparison_logs.items()}
    for name, log in paper_comparison_logs.items():
        assert table.loc[name, "triggers"] == solves[name] == paper_comparison[name]["triggers"]
        for axis in ("x", "y"):
            iae = np.abs(log[f"{axis}_true"] - log[f"{axis}_ref"]).sum() * step
            assert table.loc[name, f"iae_{axis}"] == pytest.approx(iae, rel=1e-12), name
            assert paper_comparison[name]["iae"][axis] == pytest.approx(iae, rel=1e-12), name
    assert table.loc["hetmpc", "improvement_pct"] == pytest.approx(
        100 * (1 - solves["hetmpc"] / solves["mpc"]))
    for fig in ("fig2_trajectory", "fig3_errors", "fig4_iae", "fig5_disturbance",
                "fig6_triggers"):
        assert_png_figure(paper_comparison_dir / f"{fig}.png")


@pytest.mark.parametrize("other", ["hetmpc", "etmpc", "mpc"])
def test_smo_hetmpc_triggers_fewest(paper_comparison, other):
    assert paper_comparison["smo-hetmpc"]["triggers"] < paper_comparison[other]["triggers"]


@pytest.mark.xfail(strict=True, reason=(
    "Not reached: with an accurate ESO the ETMPC prediction error stays below its threshold, "
    "so ESO-ETMPC re-solves only at the t_k + Np bound (~322 of 1600 steps, floor 320); "
    "SMO-HETMPC also sits at that bound after the first 1.2 s, but its hybrid trigger "
    "re-solves every step while the initial 0.5 m offset closes (~330). See README."))
def test_smo_hetmpc_triggers_fewer_than_eso_etmpc(paper_comparison):
    assert paper_comparison["smo-hetmpc"]["triggers"] < paper_comparison["eso-etmpc"]["triggers"]


def test_smo_hetmpc_fewer_triggers_than_eso_etmpc_after_transient(paper_comparison_logs):
    """Past the initial transient (first 2 s) both sit at the horizon bound; SMO-HETMPC
    does not trigger more than ESO-ETMPC there."""
    late = {n: int(log.loc[log.time >= 2.0, "triggered"].sum())
            for n, log in paper_comparison_logs.items()}
    assert late["smo-hetmpc"] <= late["eso-etmpc"]


@pytest.mark.parametrize("name", OBSERVER_BASED)
def test_observers_halve_iae(paper_comparison, name):
    for axis in ("x", "y"):
        assert paper_comparison[name]["iae"][axis] <= 0.5 * paper_comparison["mpc"]["iae"][axis]


@pytest.mark.parametrize("name", ["smo-hetmpc", "ekf-hetmpc"])
def test_disturbance_estimate_rmse(paper_comparison_logs, name):
    # Bound from the estimators' lag: the SMO works in its near-linear region (boundary-layer
    # offset ln(1 + d/K1)/K2 < 0.01 m), so it lags the world-frame disturbance by about
    # T/2 + 1/(K1 K2) = 0.09 s; the log compares the estimate at t_k with f on
    # [t_k, t_k + T), one more step T. The world-frame disturbance turns with the robot:
    # rate <= |f| |phi_dot| + |f_dot| = 0.24 * 0.16 + 0.2 * 0.02 = 0.043 m/s^2. Lag error
    # <= 0.19 s * 0.043 = 0.008 m/s, plus K3 = 0.001 of switching: 0.01 m/s for fx, fy.
    # fw does not turn: rate 0.05 * 0.01 = 5e-4 rad/s^2 -> 1e-4, bounded at 2e-3 rad/s.
    log = paper_comparison_logs[name]
    late = log[log.time >= 5.0]
    for comp, bound in (("fx", 0.01), ("fy", 0.01), ("fw", 0.002)):
        rmse = np.sqrt(np.mean((late[f"{comp}_hat"] - late[comp]) ** 2))
        assert rmse < bound, (comp, rmse)


def test_mean_ci95():
    s = mean_ci95(np.array([1.0, 2.0, 3.0]))
    assert s["mean"] == 2.0
    # t(0.975, 2) = 4.303, s = 1, n = 3: half width 2.484
    assert s["ci95"] == pytest.approx([2.0 - 2.4841, 2.0 + 2.4841], abs=1e-4)
    assert mean_ci95(np.array([5.0]))["ci95"] == [None, None]


def test_montecarlo_dask_equals_serial(tmp_path):
    scenario = load_scenario(scenario_path("lemniscate"), ["simulation.duration=20"])
    kwargs = dict(trials=3, controllers=["hetmpc", "smo-hetmpc"], progress=False)
    serial = montecarlo(scenario, tmp_path / "serial", workers=1, **kwargs)
    dask = montecarlo(scenario, tmp_path / "dask", workers=2, **kwargs)
    assert serial == dask
    saved = json.loads((tmp_path / "dask" / "summary.json").read_text())
    assert saved == serial
    s = saved["smo-hetmpc"]
    assert set(s) == {"trials_ok", "trials_failed", "triggers", "iae", "ise"}
    assert s["trials_ok"] == 3 and s["trials_failed"] == 0
    assert set(s["iae"]) == {"x", "y", "phi"}
    trials = pd.read_csv(tmp_path / "dask" / "trials.csv")
    assert len(trials) == 6 and set(trials.trial) == {1, 2, 3}
    # Table 2's mean [95 % CI] recomputed from the three trials' IAE x in trials.csv:
    # centred on their mean, half width t s / sqrt(3) with t(0.975, 2) = 4.302653 (t table).
    iae_x = trials.loc[trials.controller == "smo-hetmpc", "iae_x"].to_numpy()
    lo, hi = s["iae"]["x"]["ci95"]
    assert s["iae"]["x"]["mean"] == pytest.approx(iae_x.mean(), rel=1e-12)
    assert (lo + hi) / 2 == pytest.approx(iae_x.mean(), rel=1e-12)
    assert (hi - lo) / 2 == pytest.approx(4.302653 * iae_x.std(ddof=1) / np.sqrt(3), rel=1e-6)
    # eq. (36): a larger disturbance scale i/10 gives a larger error without an observer
    het = trials[trials.controller == "hetmpc"].sort_values("trial")
    assert het.iae_x.is_monotonic_increasing
    assert_png_figure(tmp_path / "dask" / "fig7_montecarlo.png")


def test_montecarlo_bad_trials_exits_2(capsys, tmp_path):
    assert main(["montecarlo", "lemniscate", "--trials", "0", "--out", str(tmp_path)]) == 2
    assert "--trials" in capsys.readouterr().err


#: The README's Table 1 (ours): triggers, IAE x / y (2 decimals), ISE x / y (3 decimals)
README_TABLE1 = {
    "mpc": (1600, 12.38, 12.39, 1.366, 1.304),
    "etmpc": (1503, 12.43, 12.46, 1.369, 1.309),
    "hetmpc": (727, 16.21, 16.26, 2.233, 2.150),
    "eso-etmpc": (325, 1.74, 1.41, 0.112, 0.021),
    "smo-hetmpc": (330, 1.04, 0.69, 0.106, 0.005),
    "ekf-hetmpc": (330, 0.94, 0.59, 0.105, 0.004),
}


@pytest.mark.parametrize("name", list(README_TABLE1))
def test_table1_is_the_published_one(paper_comparison, name):
    """Speed work must not change results: the default path still gives the README's Table 1
    at its printed precision (docs/design.md §4.2a)."""
    triggers, iae_x, iae_y, ise_x, ise_y = README_TABLE1[name]
    m = paper_comparison[name]
    assert m["triggers"] == triggers
    assert (m["iae"]["x"], m["iae"]["y"]) == pytest.approx((iae_x, iae_y), abs=0.005)
    assert (m["ise"]["x"], m["ise"]["y"]) == pytest.approx((ise_x, ise_y), abs=0.0005)
