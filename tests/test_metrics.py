"""Trajectory errors in metres, multilabel state metrics, and the constant-velocity baseline."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mlfst import STATES
from mlfst.evaluation.scoring.metrics import (
    breakdown,
    label_set_names,
    state_metrics,
    trajectory_errors,
    trajectory_metrics,
)
from mlfst.kinematics import constant_velocity, horizon_steps

HZ, HS = 10.0, 30
STEPS = {"1s": 9, "2s": 19, "3s": 29}


# horizon_steps


def test_horizon_steps_are_zero_based_step_indices():
    assert horizon_steps([1, 2, 3], HZ, HS) == STEPS


def test_horizon_steps_names_fractional_horizons():
    assert horizon_steps([0.5, 1.5], HZ, HS) == {"0.5s": 4, "1.5s": 14}


@pytest.mark.parametrize("horizon", [4, 0, 0.01])
def test_horizon_outside_the_predicted_steps_raises(horizon):
    with pytest.raises(ValueError, match="outside"):
        horizon_steps([horizon], HZ, HS)


# trajectory_metrics


@pytest.fixture
def true_m() -> np.ndarray:
    return np.random.default_rng(0).normal(0.0, 10.0, size=(6, HS, 3))


def test_constant_3_4_0_offset_is_5m_in_3d_and_horizontally(true_m):
    out = trajectory_metrics(true_m + np.array([3.0, 4.0, 0.0]), true_m, np.ones(6, bool), STEPS)
    for kind in ("3d", "horizontal"):
        for h in STEPS:
            assert out["all"][kind][h] == pytest.approx({"mean": 5.0, "median": 5.0, "p90": 5.0,
                                                         "p95": 5.0})
            assert out["all"]["vertical"][h]["mean"] == 0.0
    assert out["all"]["ade_3d_mean"] == pytest.approx(5.0)
    assert out["all"]["windows"] == 6


def test_pure_vertical_offset_has_no_horizontal_error(true_m):
    out = trajectory_metrics(true_m + np.array([0.0, 0.0, -2.0]), true_m, np.ones(6, bool), STEPS)
    for h in STEPS:
        assert out["all"]["3d"][h]["mean"] == pytest.approx(2.0)
        assert out["all"]["horizontal"][h]["mean"] == pytest.approx(0.0, abs=1e-12)


def test_errors_are_read_at_each_horizon_step(true_m):
    pred = true_m.copy()
    pred[:, :, 0] += np.arange(1, HS + 1)      # error of k metres at step k
    out = trajectory_metrics(pred, true_m, np.ones(6, bool), STEPS)
    assert out["all"]["3d"]["1s"]["mean"] == pytest.approx(10.0)
    assert out["all"]["3d"]["3s"]["mean"] == pytest.approx(30.0)
    assert out["all"]["ade_3d_mean"] == pytest.approx(15.5)


def test_airborne_subset_uses_only_airborne_windows(true_m):
    airborne = np.array([True, True, False, False, False, True])
    pred = true_m.copy()
    pred[airborne, :, 2] += 1.0                # 1 m off while airborne
    pred[~airborne, :, 2] += 10.0              # 10 m off on the ground
    out = trajectory_metrics(pred, true_m, airborne, STEPS)
    assert out["airborne"]["windows"] == 3
    assert out["airborne"]["3d"]["2s"]["mean"] == pytest.approx(1.0)
    assert out["airborne"]["ade_3d_mean"] == pytest.approx(1.0)
    assert out["all"]["3d"]["2s"]["mean"] == pytest.approx(5.5)
    assert out["all"]["3d"]["2s"]["median"] == pytest.approx(5.5)


def test_no_airborne_window_gives_nan_not_an_error(true_m):
    out = trajectory_metrics(true_m + 1.0, true_m, np.zeros(6, bool), STEPS)
    assert out["airborne"]["windows"] == 0
    assert math.isnan(out["airborne"]["ade_3d_mean"])
    assert math.isnan(out["airborne"]["3d"]["1s"]["mean"])


def test_p90_and_p95_of_errors():
    true = np.zeros((10, 1, 3))
    pred = true.copy()
    pred[:, 0, 0] = np.arange(10)              # errors 0..9 m
    out = trajectory_metrics(pred, true, np.ones(10, bool), {"0.1s": 0})
    assert out["all"]["3d"]["0.1s"] == pytest.approx({"mean": 4.5, "median": 4.5, "p90": 8.1,
                                                      "p95": 8.55})


# state_metrics against a hand count

TRUE = np.array([
    [1, 0, 0, 0, 0],
    [0, 1, 0, 1, 0],
    [0, 0, 1, 0, 0],
    [0, 1, 0, 0, 1],
])
PROB = np.array([
    [0.9, 0.1, 0.2, 0.1, 0.0],    # exact
    [0.2, 0.8, 0.1, 0.4, 0.0],    # HMSL missed
    [0.6, 0.1, 0.7, 0.1, 0.0],    # IDLE-HOVER false positive
    [0.1, 0.5, 0.1, 0.9, 0.3],    # 0.5 counts as on; HMSL false positive; DESCEND missed
])


def test_state_metrics_per_class_by_hand():
    out = state_metrics(TRUE, PROB, threshold=0.5)["per_class"]
    assert list(out) == list(STATES)
    expected = {  # precision, recall, support, confusion [[tn, fp], [fn, tp]]
        "IDLE-HOVER": (0.5, 1.0, 1, [[2, 1], [0, 1]]),
        "ASCEND": (1.0, 1.0, 2, [[2, 0], [0, 2]]),
        "TURN": (1.0, 1.0, 1, [[3, 0], [0, 1]]),
        "HMSL": (0.0, 0.0, 1, [[2, 1], [1, 0]]),
        "DESCEND": (0.0, 0.0, 1, [[3, 0], [1, 0]]),
    }
    for state, (p, r, support, confusion) in expected.items():
        assert out[state]["precision"] == pytest.approx(p), state
        assert out[state]["recall"] == pytest.approx(r), state
        assert out[state]["support"] == support, state
        assert out[state]["confusion"] == confusion, state
    assert out["IDLE-HOVER"]["f1"] == pytest.approx(2 * 0.5 * 1.0 / 1.5)


def test_state_metrics_micro_macro_and_exact_match_by_hand():
    out = state_metrics(TRUE, PROB, threshold=0.5)
    # Micro: 4 true positives, 2 false positives, 2 false negatives over all classes.
    assert out["micro"]["precision"] == pytest.approx(4 / 6)
    assert out["micro"]["recall"] == pytest.approx(4 / 6)
    assert out["macro"]["precision"] == pytest.approx((0.5 + 1 + 1 + 0 + 0) / 5)
    assert out["macro"]["recall"] == pytest.approx((1 + 1 + 1 + 0 + 0) / 5)
    assert out["exact_match"] == pytest.approx(0.25)


def test_state_metrics_threshold_moves_predictions():
    out = state_metrics(TRUE, PROB, threshold=0.55)
    # Above 0.5, row 3's ASCEND (p = 0.5) is no longer predicted.
    assert out["per_class"]["ASCEND"]["recall"] == pytest.approx(0.5)


def test_label_set_names():
    assert label_set_names(TRUE) == ["IDLE-HOVER", "ASCEND+HMSL", "TURN", "ASCEND+DESCEND"]
    assert label_set_names(np.zeros((1, 5), int)) == ["(none)"]


# The constant-velocity baseline


def test_constant_velocity_is_exact_on_a_straight_line_at_constant_speed():
    t = np.arange(0, 6.0, 1 / HZ)
    v = np.array([3.0, -4.0, 0.5])
    pos = 7.0 + t[:, None] * v
    ends = np.array([0, 12, 25])
    true = pos[ends[:, None] + np.arange(1, HS + 1)] - pos[ends][:, None, :]
    pred = constant_velocity(np.tile(v, (len(ends), 1)), HS, HZ)
    assert pred.shape == (3, HS, 3)
    np.testing.assert_allclose(pred, true, atol=1e-9)


def test_constant_velocity_on_a_constant_turn_is_off_by_the_chord_geometry():
    # A level circle of radius R at 30 deg/s, starting at angle 0 heading north at R * omega.
    # After 3 s (a quarter turn) the drone is at (-R, +R) from its start; constant velocity says
    # (0, R * omega * 3) = (0, pi R / 2). The error is R * sqrt(1 + (pi / 2 - 1) ** 2).
    # After 1 s (30 deg): true (R (cos 30 - 1), R / 2), predicted (0, pi R / 6).
    r, omega = 10.0, math.pi / 6
    t = np.arange(0, 4.0, 1 / HZ)
    pos = np.column_stack([r * np.cos(omega * t), r * np.sin(omega * t), np.zeros_like(t)])
    vel0 = np.array([[0.0, r * omega, 0.0]])
    true = pos[1:HS + 1][None] - pos[0]
    err = trajectory_errors(constant_velocity(vel0, HS, HZ), true)["3d"][0]
    assert err[29] == pytest.approx(r * math.sqrt(1 + (math.pi / 2 - 1) ** 2), rel=1e-9)
    assert err[29] == pytest.approx(11.515, abs=1e-3)
    by_hand_1s = math.hypot(r * (math.cos(math.pi / 6) - 1), r / 2 - math.pi * r / 6)
    assert err[9] == pytest.approx(by_hand_1s, rel=1e-9)
    assert err[9] == pytest.approx(1.3604, abs=1e-4)


# breakdown


def test_breakdown_scores_each_subset_and_counts_overlapping_members():
    err = np.array([[1.0], [2.0], [3.0], [10.0]])
    errors = {"3d": err, "vertical": err / 2}
    groups = {"state": {"A": np.array([1, 1, 0, 0], bool), "B": np.array([0, 1, 1, 1], bool)},
              "empty": {"none": np.zeros(4, bool)}}
    out = breakdown(errors, {"0.1s": 0}, groups)
    assert out["state"]["A"]["windows"] == 2
    assert out["state"]["A"]["3d"]["0.1s"]["mean"] == 1.5
    assert out["state"]["B"]["3d"]["0.1s"]["mean"] == 5.0
    assert out["state"]["B"]["vertical"]["0.1s"]["median"] == 1.5
    assert out["empty"]["none"]["windows"] == 0
    assert math.isnan(out["empty"]["none"]["3d"]["0.1s"]["mean"])
