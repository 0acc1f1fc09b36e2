"""Identification beyond held torques and CSV files (docs/design.md §6.1, §6.6, §6.8): the
input hold, the residual analysis and its verdict, the cluster-robust intervals, and ROS 2
bags. Split from test_identification.py (whose logs and robots it reuses) so that the two
expensive halves can run side by side."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from test_identification import (
    NOISY_SENSORS,
    TRUE,
    TRUE_PLANT,
    excitation_torques,
    make_log,
    small_frame,
    write_log,
)

from identification.data import IdentificationError, from_frame, load_log
from identification.holds import step_polynomials
from identification.identify import format_table, identify, identify_data
from identification.output_error import BodySimulator
from identification.regression import PARAM_NAMES, build_regressor, default_values
from mwmr.cli import main
from plant_fmu.reference import RobotParams, wheel_matrix

# --------------------------------------------------------------------------- input hold,
# residual analysis, robust intervals (docs/design.md §6.6, §6.8)

OTHER = RobotParams(m=31.0, Jz=2.6, Jw=0.006, D_theta=0.045, fc=(0.11, 0.09, 0.14, 0.10))
"""A robot no other test uses."""


@pytest.fixture(scope="module")
def continuous_log():
    """16 s of the excitation as a continuous torque (a cubic spline through its 1 ms
    samples) on OTHER, integrated by DOP853 (an independent simulator), logged at 100 Hz
    with 4096-count encoders and 1 mm / 0.002 rad pose noise."""
    from scipy.interpolate import CubicSpline

    from identification.data import IdentData
    from plant_fmu.reference import simulate_continuous

    fine = np.arange(0.0, 16.0015, 1e-3)
    torque = CubicSpline(fine, excitation_torques(fine))
    times = np.arange(1600) * 0.01
    states = simulate_continuous(OTHER, times, torque, np.zeros(10))
    frame = make_log(times, torque(times), states, OTHER, pose_noise=(1e-3, 1e-3, 2e-3),
                     encoder_counts=4096, seed=7)
    data = from_frame(frame, "continuous")
    return IdentData(data.time, data.tau, data.theta, data.pose, data.dt, "continuous")


def test_holds_simulate_their_torques_exactly():
    """Each hold's simulation follows an independent integration (DOP853) of the torque it
    assumes at the RK4 accuracy of the held case (test_body_simulator_matches_reference):
    foh of a torque linear between samples, cubic of a smooth one (the excitation through
    its 1 ms samples). Linear interpolation misses the smooth torque's curvature: 1.2e-3
    rad after 2.5 s, where cubic errs by 3e-6 (docs/design.md §6.1). The regression rows
    hold for foh; zoh's do not."""
    from scipy.interpolate import CubicSpline, make_interp_spline

    from plant_fmu.reference import simulate_continuous

    step = 0.01
    times = np.arange(250) * step
    fine = np.arange(0.0, 2.6, 1e-3)
    smooth = CubicSpline(fine, excitation_torques(fine))
    tau = smooth(times)
    sim = BodySimulator(TRUE)
    err = {}
    for torque, name in ((make_interp_spline(times, tau, k=1), "linear"), (smooth, "smooth")):
        states = simulate_continuous(TRUE, times, torque, np.zeros(10))
        for hold in ("zoh", "foh") if name == "linear" else ("foh", "cubic"):
            out = sim.simulate(default_values(TRUE)[None], np.zeros((3, 1, 1)),
                               step_polynomials(tau, hold)[..., None], step, 40)[:, :, 0, 0]
            theta = out[:, 3:6] @ (wheel_matrix(0.0, TRUE.a) / TRUE.r).T
            err[name, hold] = np.abs(theta - states[:, 6:10]).max()
        if name == "linear":
            linear_states = states
    assert err["linear", "foh"] < 1e-5 and err["smooth", "cubic"] < 1e-5, err
    assert err["smooth", "foh"] > 100 * err["smooth", "cubic"], err
    assert err["linear", "zoh"] > 1e4 * err["linear", "foh"], err
    rel = {}
    for hold in ("zoh", "foh"):
        reg = build_regressor(linear_states[:, 6:10], tau, step, TRUE, hold=hold)
        rel[hold] = np.sqrt(np.mean((reg.A @ default_values(TRUE) - reg.b) ** 2)
                            / np.mean(reg.b**2))
    assert rel["foh"] < 0.01 and rel["zoh"] > 2 * rel["foh"], rel     # 0.41 % vs 1.14 %


def test_continuous_torques_cubic_fits_foh_and_zoh_are_flagged(continuous_log):
    """Continuous (smooth) torques: with cubic the residuals are white and uncorrelated with
    the torques, the model is adequate and every interval contains the truth; with foh the
    estimates are within 0.5 % too, but linear interpolation misses the torque's curvature
    (on average (omega dt)^2 / 12 of a sine, docs/design.md §6.1: a residual of 7e-5 rad on
    this log noise-free) and the calibrated cross-correlation test sees it against the
    4096-count quantization; with zoh (a half-step delay of the torque) the residual
    analysis says the model does not fit, and the robust intervals widen past the nominal
    ones."""
    truth_other = dict(zip(PARAM_NAMES, default_values(OTHER), strict=True))
    fits = {hold: identify_data(continuous_log, input_hold=hold, holdout=0.0)   # all fitted
            for hold in ("cubic", "foh", "zoh")}
    cubic, foh, zoh = fits["cubic"], fits["foh"], fits["zoh"]
    for fit in (cubic, foh):
        for name, p in fit.parameters.items():
            assert p.value == pytest.approx(truth_other[name], rel=0.005), name
        assert all(p >= fit.diagnostics.p_limit for p in fit.diagnostics.whiteness_p.values())
    assert cubic.diagnostics.adequate, cubic.diagnostics.findings
    for name, p in cubic.parameters.items():
        assert p.ci95[0] <= truth_other[name] <= p.ci95[1], name
    assert not foh.diagnostics.adequate
    assert all("correlated with tau" in f for f in foh.diagnostics.findings)
    encoders = ("theta1", "theta2", "theta3", "theta4")
    ratio = {hold: max(fit.diagnostics.cross_correlation_max[c]
                       / fit.diagnostics.cross_limit[c] for c in encoders)
             for hold, fit in fits.items()}
    assert ratio["foh"] > 1.5 * ratio["cubic"], ratio
    assert not zoh.diagnostics.adequate
    assert any("not white" in f for f in zoh.diagnostics.findings)
    for c in encoders:
        assert (zoh.diagnostics.cross_correlation_max[c]
                > 3 * foh.diagnostics.cross_correlation_max[c]), c
    jz = zoh.parameters["Jz"]
    assert (jz.ci95[1] - jz.ci95[0]) > 2 * (jz.ci95_nominal[1] - jz.ci95_nominal[0])
    assert "NO:" in format_table(zoh)


def test_residual_verdict_on_white_and_on_structured_residuals():
    """White residuals independent of the inputs pass; a residual that is a filtered input
    fails both tests (whiteness and cross-correlation)."""
    from identification.residuals import analyse

    rng = np.random.default_rng(1)
    s, n = 10, 200
    u = np.cumsum(rng.standard_normal((s, n, 4)), axis=1)         # smooth inputs
    measured = np.cumsum(rng.standard_normal((s, n, 7)), axis=1)
    white = 1e-3 * rng.standard_normal((s, n, 7))
    ok = analyse(white, u, measured)
    assert ok.adequate and min(ok.whiteness_p.values()) > ok.p_limit
    structured = white.copy()
    structured[..., 0] += 1e-4 * (u[..., 0] - u[..., 0].mean(axis=1, keepdims=True))
    bad = analyse(structured, u, measured)
    assert not bad.adequate
    assert bad.whiteness_p["theta1"] < 1e-6
    assert bad.cross_correlation_max["theta1"] > bad.cross_limit["theta1"]
    assert any(f.startswith("theta1") for f in bad.findings)
    assert all(not f.startswith("theta2") for f in bad.findings)


def test_cluster_intervals_cover_under_correlated_residuals():
    """The sandwich over segments covers ~95 % when the residuals within a segment are
    strongly correlated (where the nominal interval covers far less); 300 linear fits."""
    from identification.output_error import cluster_covariance, robust_quantile

    rng = np.random.default_rng(2)
    s, n, beta = 24, 60, np.array([1.0, -0.5])
    t = np.linspace(0.0, 1.0, n)
    inside = {"robust": 0, "nominal": 0}
    reps = 300
    for _ in range(reps):
        x = np.stack([np.ones((s, n)), np.sin(6 * t)[None] + rng.standard_normal((s, n))],
                     axis=-1).reshape(-1, 2)
        common = rng.standard_normal((s, 1))              # shared within a segment
        e = (common + 0.3 * rng.standard_normal((s, n))).reshape(-1)
        y = x @ beta + e
        bread = np.linalg.inv(x.T @ x)
        b = bread @ x.T @ y
        r = y - x @ b
        half_rob = robust_quantile(s) * np.sqrt(np.diag(cluster_covariance(r, x, s, bread)))
        half_nom = 1.96 * np.sqrt(np.diag(bread) * (r @ r) / (len(y) - 2))
        inside["robust"] += abs(b[0] - beta[0]) <= half_rob[0]
        inside["nominal"] += abs(b[0] - beta[0]) <= half_nom[0]
    assert 0.90 <= inside["robust"] / reps <= 0.99, inside
    assert inside["nominal"] / reps < 0.6, inside


def test_bad_input_hold_is_refused(tmp_path, capsys):
    path = write_log(small_frame(), tmp_path / "h.csv")
    with pytest.raises(SystemExit) as exc:
        main(["identify", str(path), "--out", str(tmp_path / "o.json"), "--input-hold", "sinc"])
    assert exc.value.code == 2 and "--input-hold" in capsys.readouterr().err
    with pytest.raises(IdentificationError, match="h.csv: --input-hold 'sinc': expected one"):
        identify(path, input_hold="sinc")


# --------------------------------------------------------------------------- ROS 2 bags


@pytest.fixture(scope="module")
def bag_run(tmp_path_factory):
    """10 s of the excitation (noisy sensors) by ``mwmr run --bag``: the CSV and its bag."""
    out = tmp_path_factory.mktemp("bagrun")
    assert main(["run", "excitation", "--controller", "open-loop", "--out", str(out / "run"),
                 "--quiet", "--no-plots", "--bag", str(out / "bag"),
                 "--set", "simulation.duration=10", *(f"--set={s}" for s in TRUE_PLANT),
                 *(f"--set={s}" for s in NOISY_SENSORS)]) == 0
    return out / "run" / "log.csv", out / "bag"


def test_bag_identifies_like_its_csv_twin(bag_run, tmp_path):
    """The bag of ``mwmr run --bag`` reads back to the CSV's data and, through
    ``mwmr identify BAG`` (no --topics: the default layout), to the same parameters."""
    from identification.bag import load_bag

    csv, bag = bag_run
    a, b = load_log(csv), load_bag(bag)
    for name in ("time", "tau", "theta", "pose"):
        np.testing.assert_allclose(getattr(b, name), getattr(a, name), rtol=0, atol=1e-12)
    out = tmp_path / "bag.json"
    assert main(["identify", str(bag), "--out", str(out)]) == 0
    from_bag = json.loads(out.read_text())["parameters"]
    from_csv = identify(csv).parameters        # both read, one fit each
    for name, p in from_csv.items():
        assert from_bag[name]["value"] == pytest.approx(p.value, rel=1e-7), name


def _bag(folder: Path, joint_names=("wheel1", "wheel2", "wheel3", "wheel4"), stamps=None,
         with_pose=True, n=300, sqlite=False) -> Path:
    """A small bag in the default layout (custom joint names, stamps, pose or not; MCAP or
    sqlite3 storage)."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    t = ts.types
    stamps = np.arange(n) * 0.01 if stamps is None else stamps
    storage = StoragePlugin.SQLITE3 if sqlite else StoragePlugin.MCAP
    with Writer(folder, version=8, storage_plugin=storage) as w:
        cj = w.add_connection("/joint_states", "sensor_msgs/msg/JointState", typestore=ts)
        cp = w.add_connection("/pose", "geometry_msgs/msg/PoseStamped", typestore=ts)
        for k, s in enumerate(stamps):
            ns = int(round(s * 1e9))
            hdr = t["std_msgs/msg/Header"](stamp=t["builtin_interfaces/msg/Time"](
                sec=ns // 10**9, nanosec=ns % 10**9), frame_id="")
            v = np.full(4, 0.1 * k)
            w.write(cj, ns, ts.serialize_cdr(t["sensor_msgs/msg/JointState"](
                header=hdr, name=list(joint_names), position=v, velocity=v, effort=v),
                "sensor_msgs/msg/JointState"))
            if with_pose:
                pose = t["geometry_msgs/msg/Pose"](
                    position=t["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
                    orientation=t["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0))
                w.write(cp, ns, ts.serialize_cdr(t["geometry_msgs/msg/PoseStamped"](
                    header=hdr, pose=pose), "geometry_msgs/msg/PoseStamped"))
    return folder


@pytest.mark.parametrize("kind, expected", [
    ("no-pose", "/pose is empty"),
    ("joints", "no joint(s) wheel4"),
    ("stamps", "/joint_states: time stamps do not increase"),
    ("field", "has no field 'angle_deg'"),
    ("topic", "no topic /wheels"),
])
def test_bad_bags_exit_2(tmp_path, capsys, kind, expected):
    stamps = np.arange(300) * 0.01
    if kind == "stamps":
        stamps[100] = stamps[98]
    bag = _bag(tmp_path / "bag", with_pose=kind != "no-pose", stamps=stamps,
               sqlite=kind == "joints",                      # read through sqlite3 too
               joint_names=("wheel1", "wheel2", "wheel3", "w4") if kind == "joints"
               else ("wheel1", "wheel2", "wheel3", "wheel4"))
    args = ["identify", str(bag), "--out", str(tmp_path / "o.json")]
    if kind in ("field", "topic"):
        topics = tmp_path / "map.toml"
        topics.write_text('[wheels]\nangle = "angle_deg"\n' if kind == "field"
                          else '[wheels]\ntopic = "/wheels"\n')
        args += ["--topics", str(topics)]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert str(bag) in err and expected in err, err
    assert not (tmp_path / "o.json").exists()
