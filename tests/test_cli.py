"""The command line: fast help, no heavy imports before the arguments are read."""

from __future__ import annotations

import subprocess
import sys

import pytest

from mwmr.cli import main

PROBE = """
import sys
from mwmr.cli import main
try:
    main({argv!r})
except SystemExit:
    pass
print("IMPORTED:" + ",".join(m for m in ("cvxpy", "control", "scipy", "pandas", "fmpy", "filterpy")
               if m in sys.modules))
"""


@pytest.mark.parametrize("argv", [["--help"], ["run", "--help"], ["pareto", "--help"],
                                  ["identify", "--help"]])
def test_help_imports_no_numerical_library(argv):
    out = subprocess.run([sys.executable, "-c", PROBE.format(argv=argv)], capture_output=True,
                         text=True, check=True).stdout.splitlines()
    imported = out[-1].removeprefix("IMPORTED:")
    assert out[-1].startswith("IMPORTED:") and imported == "", imported


def test_run_no_plots_writes_log_and_metrics_only(tmp_path, capsys):
    out = tmp_path / "r"
    assert main(["run", "lemniscate", "--controller", "smo-hetmpc", "--set",
                 "simulation.duration=2", "--no-plots", "--quiet", "--out", str(out)]) == 0
    assert sorted(p.name for p in out.iterdir()) == [".mwmr.lock", "log.csv", "metrics.json"]


def test_unknown_controller_is_one_line_exit_2(capsys):
    with pytest.raises(SystemExit) as info:
        main(["compare", "lemniscate", "--out", "x", "--controllers", "smo-hetmpc", "pid"])
    assert info.value.code == 2
    assert "unknown controller 'pid'" in capsys.readouterr().err
