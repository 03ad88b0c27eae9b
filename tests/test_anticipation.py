"""State anticipation: future-label targets, transitions, persistence, the forest, onsets."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from mlfst import STATES
from mlfst.data.labels import LABEL_COLUMNS, label_steps
from mlfst.data.prepare import prepare_folder
from mlfst.data.windows import split_arrays, window_ends
from mlfst.evaluation.baselines.predictors import (
    fit_anticipation_forest,
    held,
    persistence,
    predict_anticipation_forest,
)
from mlfst.evaluation.scoring.anticipation import (
    choose_threshold,
    future_labels,
    onset_curve,
    onset_detection,
    transition_windows,
)

HZ = 10.0
HORIZONS_S = (1.0, 2.0, 3.0)
STEPS = [10, 20, 30]


# ---- targets on the synthetic triangular route ---------------------------------------------

def test_future_labels_are_the_labels_exactly_1_2_and_3_s_later(cfg, synthetic_raw):
    steps, _ = prepare_folder(synthetic_raw, cfg["data"], routes=["R1"], progress=False)
    labelled = label_steps(steps, HZ, cfg["labels"])
    flights = sorted(labelled["flight"].unique())
    arrays = split_arrays(labelled, flights, ["ve"])
    ends = window_ends(arrays["segment_key"], 30, 30, 1)
    future = future_labels(arrays["labels"], ends, STEPS)
    assert future.shape == (len(ends), 3, len(STATES)) and future.dtype == np.uint8

    # The independent truth: the labelled row of the same flight at time t + h (by the clock,
    # not by index), looked up in the labelled table itself.
    by_time = labelled.assign(tick=np.round(labelled["t"] * HZ).astype(int)).set_index(
        ["flight", "tick"])[LABEL_COLUMNS]
    tick = np.round(arrays["t"][ends] * HZ).astype(int)
    now = arrays["labels"][ends]
    for a, h in enumerate(HORIZONS_S):
        keys = pd.MultiIndex.from_arrays([arrays["flight"][ends], tick + int(round(h * HZ))])
        truth = by_time.loc[keys].to_numpy()
        np.testing.assert_array_equal(future[:, a], truth)
        # the route changes state, so a wrong shift could not pass unnoticed
        changed = (truth != now).any(axis=1)
        assert changed.sum() > 100, (h, changed.sum())
        wrong = by_time.loc[pd.MultiIndex.from_arrays([keys.get_level_values(0),
                                                       keys.get_level_values(1) - 1])]
        assert (wrong.to_numpy() != truth).any()


def test_future_labels_name_rows_outside_the_labels():
    labels = np.zeros((40, 5), np.uint8)
    with pytest.raises(ValueError, match="outside the 40 label rows"):
        future_labels(labels, np.array([5, 10]), [10, 30])
    with pytest.raises(ValueError, match="positive integers"):
        future_labels(labels, np.array([5]), [0, 10])


# ---- transitions and persistence on a hand-made sequence ----------------------------------

def hand_labels() -> np.ndarray:
    """12 steps: IDLE until step 4, ASCEND from 5, ASCEND+TURN at 9 only, ASCEND after."""
    labels = np.zeros((12, 5), np.uint8)
    labels[:5, 0] = 1
    labels[5:, 1] = 1
    labels[9, 2] = 1
    return labels


def test_transition_windows_by_hand():
    labels = hand_labels()
    ends = np.arange(9)
    # k = 2: t sees (t, t+2]; the label changes at 5 (IDLE -> ASCEND), 9 and 10 (TURN on, off)
    assert transition_windows(labels, ends, 2).tolist() == [
        False, False, False, True, True, False, False, True, True]
    assert transition_windows(labels, ends, 1).tolist() == [
        False, False, False, False, True, False, False, False, True]


def test_persistence_holds_the_label_at_t():
    labels = hand_labels()
    out = persistence(labels, np.array([3, 9]), 3)
    assert out.shape == (2, 3, 5) and out.dtype == np.uint8
    np.testing.assert_array_equal(out[0], [[1, 0, 0, 0, 0]] * 3)
    np.testing.assert_array_equal(out[1], [[0, 1, 1, 0, 0]] * 3)
    rule = np.array([[0, 0, 1, 1, 0]])
    np.testing.assert_array_equal(held(rule, 2), [[[0, 0, 1, 1, 0], [0, 0, 1, 1, 0]]])


# ---- the anticipation forest --------------------------------------------------------------

def learnable(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Features (n, 4); the state at horizon a is ASCEND iff feature a > 0 (else IDLE), TURN
    iff feature 3 > 0 at every horizon, HMSL and DESCEND never."""
    x = np.random.default_rng(seed).normal(size=(n, 4))
    future = np.zeros((n, 3, 5), np.uint8)
    for a in range(3):
        future[:, a, 1] = x[:, a] > 0
        future[:, a, 0] = x[:, a] <= 0
        future[:, a, 2] = x[:, 3] > 0
    return x, future


def test_forest_recovers_a_learnable_future_label():
    x, future = learnable(3000, seed=0)
    model = fit_anticipation_forest(x, future, seed=0, n_estimators=30, max_windows=2000)
    x_test, future_test = learnable(1000, seed=1)
    probs = predict_anticipation_forest(model, x_test, 3)
    assert probs.shape == (1000, 3, 5)
    accuracy = ((probs > 0.5) == future_test.astype(bool)).mean(axis=0)
    assert (accuracy > 0.95).all(), accuracy
    np.testing.assert_array_equal(probs[:, :, 3:], 0.0)        # never on in training
    # horizon a follows feature a, not another horizon's feature
    assert ((probs[:, 0, 1] > 0.5) == (x_test[:, 1] > 0)).mean() < 0.7


def test_forest_rejects_a_horizon_count_that_does_not_divide_its_outputs():
    x, future = learnable(200, seed=2)
    model = fit_anticipation_forest(x, future, seed=0, n_estimators=5)
    with pytest.raises(ValueError, match="not a multiple of 2"):
        predict_anticipation_forest(model, x, 2)


# ---- onset detection on a hand-made sequence ----------------------------------------------
# 10 Hz, max_lead 1 s (10 steps), late 0.5 s (5 steps); three groups of 60, 40, 40 steps with
# ids 7, 3, 5 (not sorted: groups are runs, not sorted ids). Global step numbers below.
#   group A (0..59):   on 20-29 and 45-50
#     alarm  2-4  (p 0.6)  false: state off through 2 + 10
#     alarm 12-25          contains onset 20, started 8 steps before: lead +0.8 s
#     alarm 38-39          not false: the state comes on at 45 <= 38 + 10
#     alarm 48-49          onset 45 has no containing alarm; this one starts 3 later: -0.3 s
#     alarm 58-59 (p 0.6)  false: off until the group ends (group B's on is not looked at)
#   group B (60..99):  on 60-64 (60 is the group's first step: not an onset) and 75-90
#     alarm 60-61          not false (on); separate from 58-59 although adjacent
#     alarm 82-84          starts 7 steps after onset 75 (> 5): onset 75 missed
#   group C (100..139): on 120-125
#     alarm 105-121        contains onset 120 but started 15 steps (> 10) before: missed, false


def hand_onsets() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    on = np.zeros(140, bool)
    for a, b in [(20, 29), (45, 50), (60, 64), (75, 90), (120, 125)]:
        on[a:b + 1] = True
    prob = np.full(140, 0.1)
    for a, b, p in [(2, 4, 0.6), (12, 25, 0.9), (38, 39, 0.9), (48, 49, 0.9), (58, 59, 0.6),
                    (60, 61, 0.9), (82, 84, 0.9), (105, 121, 0.9)]:
        prob[a:b + 1] = p
    group = np.repeat([7, 3, 5], [60, 40, 40])
    return on, prob, group


def test_onset_detection_by_hand():
    on, prob, group = hand_onsets()
    s = onset_detection(on, prob, group, HZ, 0.5, max_lead_s=1.0, late_s=0.5)
    assert s.onset_index.tolist() == [20, 45, 75, 120]
    np.testing.assert_allclose(s.onset_lead_s, [0.8, -0.3, np.nan, np.nan])
    assert s.alarm_index.tolist() == [2, 12, 38, 48, 58, 60, 82, 105]
    assert s.alarm_false.tolist() == [True, False, False, False, True, False, False, True]
    assert (s.n_onsets, s.n_detected, s.n_alarms, s.n_false_alarms) == (4, 2, 8, 3)
    assert s.hours == pytest.approx(140 / 10 / 3600)
    assert s.false_per_hour == pytest.approx(3 * 3600 / 14)
    assert s.median_lead_s == pytest.approx(0.25)
    assert s.recall == 0.5 and s.precision == pytest.approx(5 / 8)


def test_onset_detection_late_and_lead_limits_are_inclusive():
    on, prob, group = hand_onsets()
    # 0.7 s late is allowed with late_s 0.7: onset 75 is then detected by the alarm at 82
    s = onset_detection(on, prob, group, HZ, 0.5, max_lead_s=1.0, late_s=0.7)
    np.testing.assert_allclose(s.onset_lead_s, [0.8, -0.3, -0.7, np.nan])
    # a 1.5 s lead is allowed with max_lead_s 1.5: onset 120, and alarm 105 is then not false
    s = onset_detection(on, prob, group, HZ, 0.5, max_lead_s=1.5, late_s=0.5)
    np.testing.assert_allclose(s.onset_lead_s, [0.8, -0.3, np.nan, 1.5])
    assert s.alarm_false.tolist() == [True, False, False, False, True, False, False, False]


def test_onset_curve_and_threshold_choice_by_hand():
    on, prob, group = hand_onsets()
    curve = onset_curve(on, prob, group, HZ, [0.95, 0.05, 0.7, 0.5], 1.0, 0.5)
    assert curve.thresholds.tolist() == [0.05, 0.5, 0.7, 0.95]
    assert curve.n_onsets == 4
    # 0.05: one alarm per group, each started too early for its onsets; A and C false
    # 0.7: the two p 0.6 alarms are gone; 0.95: no alarm at all
    per_hour = 3600 / 14
    np.testing.assert_allclose(curve.false_per_hour, [2 * per_hour, 3 * per_hour, per_hour, 0])
    np.testing.assert_allclose(curve.recall, [0, 0.5, 0.5, 0])
    np.testing.assert_allclose(curve.precision, [1 / 3, 5 / 8, 5 / 6, np.nan])
    np.testing.assert_allclose(curve.median_lead_s, [np.nan, 0.25, 0.25, np.nan])
    # the lowest threshold under 600/h would be 0.05, which detects nothing
    assert choose_threshold(curve, 600.0) == 0.7
    assert choose_threshold(curve, 3 * per_hour + 1) == 0.5   # equal recall: the lower one
    assert choose_threshold(curve, 100.0) == 0.95
    assert choose_threshold(curve, -1.0) is None


def test_onset_detection_rejects_groups_that_are_not_contiguous():
    on, prob, _ = hand_onsets()
    group = np.repeat([1, 2, 1], [60, 40, 40])
    with pytest.raises(ValueError, match="contiguous run"):
        onset_detection(on, prob, group, HZ, 0.5, 1.0, 0.5)
