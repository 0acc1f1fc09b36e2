"""``mwmr pareto``: the sweep, its fronts and its files."""

from __future__ import annotations

import json

import pandas as pd
import pytest

from mwmr.cli import main
from mwmr.pareto import default_variants, front, grid, parse_variant
from scenarios import load_scenario

ARGS = ["pareto", "lemniscate", "--set", "simulation.duration=20", "--points", "2",
        "--controllers", "etmpc", "smo-hetmpc", "smo-hetmpc+lqr", "--workers", "1", "--quiet"]


def test_grid_sweeps_each_controllers_own_thresholds():
    sc = load_scenario("lemniscate")
    points = grid(sc, ["mpc", "etmpc", "smo-hetmpc", "smo-hetmpc+lqr"], 3)
    by = {label: [p for p in points if p.label == label]
          for label in ("mpc", "etmpc", "smo-hetmpc", "smo-hetmpc+lqr")}
    assert len(by["mpc"]) == 1                       # periodic: nothing to sweep
    assert len(by["etmpc"]) == 3                     # epsilon
    assert len(by["smo-hetmpc"]) == 9                # epsilon x sigma
    assert len(by["smo-hetmpc+lqr"]) == 27           # x max_interval
    eps = sorted({p.settings["trigger.etmpc.epsilon"] for p in by["etmpc"]})
    assert eps == pytest.approx([0.0025, 0.01, 0.04])  # a quarter to four times the default
    lengths = sorted({p.settings["trigger.max_interval"] for p in by["smo-hetmpc+lqr"]})
    assert lengths == [10, 20, 40]                   # 2 to 8 horizons
    assert all(p.settings["trigger.continuation"] == "terminal-lqr"
               for p in by["smo-hetmpc+lqr"])
    assert len(grid(sc, ["etmpc"], 2, horizons=[5, 10])) == 4
    assert "mpc+lqr" not in default_variants() and "smo-hetmpc+lqr" in default_variants()
    with pytest.raises(ValueError, match="no \\+lqr variant"):
        parse_variant("mpc+lqr")


def test_front_is_the_non_dominated_set():
    rows = pd.DataFrame({"triggers": [10, 20, 20, 30, 40, 15],
                         "iae_x": [3.0, 1.0, 2.0, 1.0, 0.2, 3.5],
                         "iae_y": [0.0, 0.5, 0.0, 0.1, 0.1, 0.0]})
    f = front(rows)
    # 15/3.5 is dominated by 10/3.0, 20/2.0 by 20/1.5
    assert f["triggers"].tolist() == [10, 20, 30, 40]
    assert f["iae"].tolist() == pytest.approx([3.0, 1.5, 1.1, 0.3])


def test_pareto_command_writes_fronts_and_is_reproducible(tmp_path, capsys):
    out1, out2 = tmp_path / "a", tmp_path / "b"
    assert main([*ARGS, "--out", str(out1)]) == 0
    assert main([*ARGS, "--out", str(out2)]) == 0
    table = pd.read_csv(out1 / "pareto.csv")
    assert len(table) == 2 + 4 + 8 and table["error"].isna().all()
    assert {"controller", "triggers", "controller_cpu_s", "iae_x", "iae_y", "ise_x", "ise_y",
            "mean_interval_steps", "trigger.hetmpc.epsilon",
            "trigger.max_interval"} <= set(table.columns)
    summary = json.loads((out1 / "summary.json").read_text())
    assert summary == json.loads((out2 / "summary.json").read_text())  # same seed, same summary
    for label, points in summary["fronts"].items():
        runs = table[table["controller"] == label]
        for p in points:   # nothing of the same controller dominates a front point
            better = runs[(runs["triggers"] <= p["triggers"])
                          & (runs["iae_x"] + runs["iae_y"] <= p["iae"])
                          & ((runs["triggers"] < p["triggers"])
                             | (runs["iae_x"] + runs["iae_y"] < p["iae"]))]
            assert better.empty, (label, p)
        # fewest_triggers_at is read from the front
        for target, by_label in summary["fewest_triggers_at"].items():
            reach = [q["triggers"] for q in points if q["iae"] <= float(target)]
            assert by_label[label] == (min(reach) if reach else None)
    png = (out1 / "pareto.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000


@pytest.mark.parametrize(("args", "fragment"), [
    (["--controllers", "mpc+lqr"], "no +lqr variant"),
    (["--controllers", "kalman-hetmpc"], "unknown controller"),
    (["--points", "0"], "--points"),
    (["--controllers"], "--controllers"),
])
def test_bad_input_exits_2(tmp_path, capsys, args, fragment):
    with pytest.raises(SystemExit) if args == ["--controllers"] else _no_raise():
        code = main(["pareto", "lemniscate", "--out", str(tmp_path / "p"), *args])
        assert code == 2
    err = capsys.readouterr().err
    assert fragment in err


class _no_raise:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False
