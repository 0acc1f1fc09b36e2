"""Trigger policies (eq. 19-22): scripted error sequences with hand-computed firing steps."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from controller.triggers import (
    TRIGGERS,
    ETMPCTrigger,
    HybridTrigger,
    PeriodicTrigger,
    TriggerPolicy,
    TriggerSettings,
    build_trigger,
)


def vec(x: float = 0.0, y: float = 0.0, phi: float = 0.0, vx: float = 0.0, vy: float = 0.0,
        vphi: float = 0.0) -> np.ndarray:
    return np.array([x, y, phi, vx, vy, vphi])


def fire_steps(policy: TriggerPolicy, errors, prediction_errors=None) -> list[int]:
    if prediction_errors is None:
        prediction_errors = [None] * len(errors)
    return [k for k, (e, pe) in enumerate(zip(errors, prediction_errors, strict=True))
            if policy.decide(k, e, pe)]


# Tracking error on x only; the HETMPC thresholds below are epsilon = 0.1, sigma = 0.02.
#   k:  0     1     2     3     4     5     6     7     8     9     10-14  15    16
HYBRID_X = [0.50, 0.45, 0.44, 0.43, 0.42, 0.41, 0.40, 0.05, 0.05, 0.30] + [0.30] * 5 + [0.35, 0.40]


def test_periodic_fires_every_step():
    policy = PeriodicTrigger(horizon=5)
    assert fire_steps(policy, [vec()] * 8) == list(range(8))
    assert policy.solves == 8


def test_hybrid_trigger_hand_computed():
    # k=0 first call; k=1 C (0.45 > 0.1) and F (|0.45-0.50| = 0.05 > 0.02); k=2..5 F fails
    # (0.01); k=6 = t_k + 5 (horizon); k=7,8 C fails; k=9 C and F (0.25); k=10..13 F = 0;
    # k=14 = 9 + 5 (horizon); k=15, 16 C and F (0.05).
    policy = HybridTrigger(horizon=5, epsilon=0.1, sigma=0.02, norm=2)
    assert fire_steps(policy, [vec(x) for x in HYBRID_X]) == [0, 1, 6, 9, 14, 15, 16]
    assert policy.last_solve == 16 and policy.solves == 7
    assert policy.last_reason == "event"


def test_hybrid_literal_reading_waits_two_steps():
    # F only for mu > t_k + T, i.e. from t_k + 2 on: k=1 is skipped (too early), k=5 horizon,
    # k=6 too early, k=9 C and F, k=14 horizon, k=15 too early, k=16 C and F (0.05 > 0.02).
    policy = HybridTrigger(horizon=5, epsilon=0.1, sigma=0.02, norm=2, f_from_second_step=True)
    assert fire_steps(policy, [vec(x) for x in HYBRID_X]) == [0, 5, 9, 14, 16]


def test_hybrid_reasons_and_reset():
    policy = HybridTrigger(horizon=3, epsilon=0.1, sigma=0.02)
    reasons = []
    for k, x in enumerate([0.5, 0.5, 0.5, 0.5, 0.9]):
        policy.decide(k, vec(x), None)
        reasons.append(policy.last_reason)
    assert reasons == ["initial", None, None, "horizon", "event"]
    policy.reset()
    assert policy.last_solve is None and policy.solves == 0
    assert policy.decide(0, vec(), None)  # a first call again


def test_etmpc_hand_computed():
    # epsilon = 0.05 on ||x - x*||: k=0 first call; k=2 0.06 > 0.05; k=6 0.05 is not > 0.05;
    # k=7 = 2 + 5 (horizon); k=8 no valid prediction -> fire; k=9 0.1 > 0.05.
    pe = [None, 0.01, 0.06, 0.02, 0.03, 0.04, 0.05, 0.0, None, 0.1]
    prediction_errors = [None if p is None else vec(p) for p in pe]
    tracking = [vec(1.0)] * len(pe)  # large tracking error: ETMPC must not look at it
    policy = ETMPCTrigger(horizon=5, epsilon=0.05, norm=2)
    assert fire_steps(policy, tracking, prediction_errors) == [0, 2, 7, 8, 9]


@pytest.mark.parametrize("policy", [
    PeriodicTrigger(4),
    ETMPCTrigger(4, epsilon=1e9),
    HybridTrigger(4, epsilon=1e9, sigma=0.0),
    HybridTrigger(4, epsilon=0.0, sigma=1e9),
])
def test_never_longer_than_horizon(policy):
    rng = np.random.default_rng(1)
    errors = rng.normal(scale=0.2, size=(60, 6))
    fires = fire_steps(policy, list(errors), list(errors * 0.1))
    intervals = np.diff([*fires, 60])
    assert fires[0] == 0
    assert intervals.max() <= 4
    if not isinstance(policy, PeriodicTrigger):  # events never hold: exactly every Np steps
        assert fires == list(range(0, 60, 4))


def test_horizon_forcing_under_random_events():
    rng = np.random.default_rng(7)
    for horizon in (1, 2, 5, 9):
        policy = HybridTrigger(horizon, epsilon=0.3, sigma=0.25)
        errors = rng.normal(scale=0.2, size=(200, 6))
        fires = fire_steps(policy, list(errors))
        assert np.diff([*fires, 200]).max() <= horizon
        assert 0 < len(fires) <= 200


@pytest.mark.parametrize("policy", [
    PeriodicTrigger(5), ETMPCTrigger(5, 0.1), HybridTrigger(5, 0.1, 0.01)])
def test_repeated_or_decreasing_step_raises(policy):
    policy.decide(0, vec(), None)
    policy.decide(1, vec(), vec())
    with pytest.raises(ValueError):
        policy.decide(1, vec(), vec())
    with pytest.raises(ValueError):
        policy.decide(0, vec(), vec())
    # Still usable afterwards, the rejected calls changed nothing: k = 2 is inside the horizon
    # of the last solve and both events hold (periodic: always; ETMPC: ||pe|| = 1 > 0.1;
    # hybrid: C 1 > 0.1 and F ||e(2) - e(1)|| = 1 > 0.01), so it fires as an event at t_k = 2.
    # Before: periodic fired at 0 and 1; ETMPC and hybrid at 0 only (k = 1 had zero errors).
    assert policy.decide(2, vec(1.0), vec(1.0)) is True
    assert policy.last_reason == "event" and policy.last_solve == 2
    assert policy.solves == (3 if isinstance(policy, PeriodicTrigger) else 2)


def test_norm_choice_matters_etmpc():
    # [0.08, 0.08, 0.08]: ||.||_inf = 0.08, ||.||_2 = 0.139, ||.||_1 = 0.24 against epsilon 0.1;
    # [0.06, 0.06, 0]: ||.||_2 = 0.085 < 0.1 < ||.||_1 = 0.12.
    def second_step_fires(norm, pe):
        policy = ETMPCTrigger(horizon=5, epsilon=0.1, norm=norm)
        policy.decide(0, vec(), None)
        return policy.decide(1, vec(), pe)

    even = vec(0.08, 0.08, 0.08)
    assert second_step_fires(1, even) and second_step_fires(2, even)
    assert not second_step_fires(np.inf, even) and not second_step_fires("inf", even)
    two = vec(0.06, 0.06)
    assert second_step_fires(1, two) and not second_step_fires(2, two)


def test_norm_choice_matters_hybrid():
    # e(0) = 0, e(1) = [0.08, 0.08, 0.08]: C and F both see the same vector; with
    # epsilon = 0.1 and sigma = 0.05 the 2-norm fires, the inf-norm does not (C fails).
    def second_step_fires(norm):
        policy = HybridTrigger(horizon=5, epsilon=0.1, sigma=0.05, norm=norm)
        policy.decide(0, vec(), None)
        return policy.decide(1, vec(0.08, 0.08, 0.08), None)

    assert second_step_fires(2) and second_step_fires(1)
    assert not second_step_fires("inf")


def test_components_pose_versus_full():
    # A velocity error alone: invisible to "pose", seen by "full".
    err = vec(vx=0.5)
    for components, expected in (("pose", False), ("full", True)):
        policy = ETMPCTrigger(horizon=5, epsilon=0.1, components=components)
        policy.decide(0, vec(), None)
        assert policy.decide(1, vec(), err) is expected
        hybrid = HybridTrigger(horizon=5, epsilon=0.1, sigma=0.05, components=components)
        hybrid.decide(0, vec(), None)
        assert hybrid.decide(1, err, None) is expected


def test_measure_and_shapes():
    policy = HybridTrigger(5, 0.1, 0.01, norm=1, components="pose")
    assert policy.measure(vec(0.1, -0.2, 0.3, 9.0, 9.0, 9.0)) == pytest.approx(0.6)
    assert policy.measure(np.array([0.1, -0.2, 0.3])) == pytest.approx(0.6)  # pose-only input
    assert policy.measure(vec(np.nan)) == np.inf  # non-finite error: treated as huge
    with pytest.raises(ValueError):
        policy.measure(np.zeros(4))
    with pytest.raises(ValueError):
        HybridTrigger(5, 0.1, 0.01, components="full").measure(np.zeros(3))


def test_build_trigger_from_settings_and_validation():
    section = TriggerSettings(norm="inf", states="full", etmpc={"epsilon": 0.2},
                              hetmpc={"epsilon": 0.1, "sigma": 0.01})
    periodic = build_trigger("mpc", 5, section)
    etmpc = build_trigger("etmpc", 5, section)
    hybrid = build_trigger("hetmpc", 7, section)
    assert isinstance(periodic, PeriodicTrigger) and periodic.name == "mpc"
    assert isinstance(etmpc, ETMPCTrigger) and etmpc.epsilon == 0.2
    assert etmpc.norm == np.inf and etmpc.components == "full"
    assert isinstance(hybrid, HybridTrigger) and hybrid.horizon == 7
    assert (hybrid.epsilon, hybrid.sigma, hybrid.norm) == (0.1, 0.01, np.inf)
    # the section has a table per policy with thresholds, and nothing else
    assert set(TriggerSettings.model_fields) == {"norm", "states", "max_interval", "continuation",
                                                 "etmpc", "hetmpc"}
    assert set(TRIGGERS) == {"mpc", "etmpc", "hetmpc"}
    # thresholds are validated by the policy's own settings model, also when built directly
    with pytest.raises(ValidationError, match="greater than or equal to 0"):
        HybridTrigger(5, -0.1, 0.01)
    with pytest.raises(ValidationError, match="finite"):
        ETMPCTrigger(5, float("nan"))
    assert ETMPCTrigger(5, 0.0).epsilon == 0.0  # a zero threshold is allowed
    with pytest.raises(ValidationError):
        TriggerSettings(states="position")
    with pytest.raises(ValidationError, match="hetmpc.sigma"):
        TriggerSettings(hetmpc={"sigma": -0.001})


def test_norm_setting():
    for text, ord_ in ((1, 1.0), (2, 2.0), ("inf", np.inf), (float("inf"), np.inf)):
        section = TriggerSettings(norm=text)
        assert section.norm == ord_
        # written back as the scenario file would say it, and read again to the same value
        assert TriggerSettings(**section.model_dump(mode="json")).norm == ord_
    assert TriggerSettings(norm="inf").model_dump(mode="json")["norm"] == "inf"
    for bad in (3, 0, "two", True, None):
        with pytest.raises(ValidationError, match='1, 2 or "inf"'):
            TriggerSettings(norm=bad)
