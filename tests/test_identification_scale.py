"""Identification at scale (docs/design.md §6.10): a long log goes through with bounded
memory, and the bounds (row chunks, output-error segments, validation windows) leave the
results of a short log as they were.

The long log is a 60 s excitation log of the real FMU tiled 17 times (about 1e5 rows, each
copy continuing the angles and the time of the previous one); the output-error stage, whose
cost the segment cap bounds, is left out (``refine=False``) to keep the test cheap.
"""

from __future__ import annotations

import tracemalloc

import numpy as np
import pandas as pd
import pytest

import identification.regression as regression
from identification.data import from_frame
from identification.identify import identify_data, result_json
from identification.output_error import MAX_SEGMENTS, segment_starts
from identification.regression import build_regressor
from identification.validate import MAX_WINDOWS, WINDOW_S
from mwmr.master import run_scenario
from plant_fmu.reference import RobotParams
from scenarios import SCENARIO_DIR, load_scenario

COPIES = 17


@pytest.fixture(scope="module")
def short_frame() -> pd.DataFrame:
    """60 s at 100 Hz of the excitation program, co-simulated with the FMU."""
    scenario = load_scenario(SCENARIO_DIR / "excitation.toml")
    return run_scenario(scenario, "open-loop", progress=False).log


def tile(frame: pd.DataFrame, copies: int) -> pd.DataFrame:
    """``copies`` copies of ``frame`` one after the other, angles, pose and time continued."""
    cols = ["time", "theta1", "theta2", "theta3", "theta4", "x", "y", "phi"]
    parts = []
    for k in range(copies):
        part = frame.copy()
        ramp = frame[cols].to_numpy()
        shift = (ramp[-1] - ramp[0]) + (ramp[-1] - ramp[-2])    # end + one more step
        part[cols] = ramp + k * shift
        parts.append(part)
    return pd.concat(parts, ignore_index=True)


def test_chunked_rows_equal_whole_log_rows(short_frame, monkeypatch):
    data = from_frame(short_frame)
    whole = build_regressor(data.theta, data.tau, data.dt, RobotParams(), hold="foh")
    monkeypatch.setattr(regression, "CHUNK_SAMPLES", 700)      # 9 pieces of the 6000 rows
    pieces = build_regressor(data.theta, data.tau, data.dt, RobotParams(), hold="foh")
    np.testing.assert_array_equal(pieces.samples, whole.samples)
    np.testing.assert_allclose(pieces.A, whole.A, rtol=0, atol=1e-12 * np.abs(whole.A).max())
    np.testing.assert_allclose(pieces.b, whole.b, rtol=0, atol=1e-12 * np.abs(whole.b).max())


def test_stribeck_column_alone_equals_that_of_the_rows(short_frame, monkeypatch):
    """The fs column built alone for another Stribeck speed (the w_s profile and the
    Stribeck model's rows, docs/design.md §6.9) is the rows' fs column for that speed, for a
    short log and for one built in pieces; the other columns do not depend on w_s."""
    data = from_frame(short_frame)
    j = regression.PARAM_NAMES.index("fs")
    geom = RobotParams().with_values({"w_s": 0.11})
    whole = build_regressor(data.theta, data.tau, data.dt, geom, hold="foh")
    other = build_regressor(data.theta, data.tau, data.dt, RobotParams(), hold="foh")
    assert not np.allclose(other.A[:, j], whole.A[:, j])
    np.testing.assert_array_equal(np.delete(other.A, j, axis=1), np.delete(whole.A, j, axis=1))
    np.testing.assert_array_equal(regression.stribeck_column(data.theta, data.dt, geom),
                                  whole.A[:, j])
    monkeypatch.setattr(regression, "CHUNK_SAMPLES", 700)      # 9 pieces of the 6000 rows
    np.testing.assert_array_equal(regression.stribeck_column(data.theta, data.dt, geom),
                                  build_regressor(data.theta, data.tau, data.dt, geom).A[:, j])


def test_segments_are_capped_and_spread():
    dt, n = 0.01, 1_000_000
    w = np.ones((n, 4))
    starts, length, pieces = segment_starts(w, dt)
    assert pieces == n // 200 and len(starts) == MAX_SEGMENTS and length == 175
    assert starts[0] < 200 and starts[-1] >= n - 200        # first and last piece
    gaps = np.diff(starts)
    assert gaps.min() > 0.9 * gaps.mean()                   # evenly spread
    short, _, short_pieces = segment_starts(w[:4500], dt)   # a 45 s fit part: all of it
    assert len(short) == short_pieces == 22


def test_long_log_goes_through_with_bounded_memory(short_frame):
    data = from_frame(tile(short_frame, COPIES), source="tiled")
    assert data.n == 6000 * COPIES
    tracemalloc.start()
    try:
        result = identify_data(data, refine=False)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    # expected: two regressors of the fit part (3 rows x 9 columns per sample, 2 x 17 MB)
    # live during the friction ladder, plus one chunk's temporaries (CHUNK_SAMPLES samples
    # on the 8 times finer Coulomb grid, ~100 MB); the former windowed sums copied the 113
    # Coulomb taps of every sample (76500 x 4 x 5 x 113 x 8 B = 1.4 GB here)
    assert peak < 256 * 2**20, f"peak {peak / 2**20:.0f} MiB"
    doc = result_json(result)
    assert doc["model_selection"]["profile_samples"] == 60_000
    assert result.validation.samples == MAX_WINDOWS * round(WINDOW_S / data.dt)
    assert "free runs" in result.validation.description
    t = result.validation.time                               # spread over the held-out tail
    held_out = data.time[result.fit_samples]
    assert t[0] < held_out + 1.0 and t[-1] > data.time[-1] - 1.0
    assert np.all(np.diff(t) > 0)
    # the linear stage used every row (the speed jumps at the joins of the copies, so the
    # values are not those of one copy: this log tests the scale, not the accuracy)
    assert result.linear.rows == 3 * (result.fit_samples - 2 * (15 // 2))
    assert all(np.isfinite(p.value) for p in result.parameters.values())


def test_progress_bar_counts_each_stage_once(capsys):
    """A stage run again (the output error of a Stribeck model chosen by BIC after that of
    the Coulomb model, docs/design.md §6.9) does not push the bar past its stages."""
    from identification.identify import STAGES, _Progress

    bar = _Progress(True)
    counts = []
    for i in (0, 1, 2, 1, 2, 3):
        bar.stage(STAGES[i])
        counts.append(bar.bar.n)
    bar.finish()
    bar.bar.close()
    assert counts == [0, 1, 2, 2, 2, 3] and bar.bar.n == bar.bar.total == len(STAGES)
    assert "identify: validation" in capsys.readouterr().err
