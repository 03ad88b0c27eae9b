"""The labelling rule against flights whose true states are known."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from mlfst import STATES
from mlfst.data.labels import (
    LABEL_COLUMNS,
    label_lookahead_s,
    label_segment,
    label_steps,
    moving_mean,
    prevalence,
    states_from_signals,
)
from mlfst.data.prepare import prepare_flight
from synthetic import make_flight

HZ = 10.0


def nearest_row_truth(row_t: np.ndarray, states: np.ndarray, grid_t: np.ndarray) -> np.ndarray:
    """The generating state of the raw row nearest to each grid time."""
    right = np.clip(np.searchsorted(row_t, grid_t), 1, len(row_t) - 1)
    left = right - 1
    nearest = np.where(grid_t - row_t[left] <= row_t[right] - grid_t, left, right)
    return states[nearest]


@pytest.fixture
def labelled_with_truth(cfg) -> tuple[pd.DataFrame, np.ndarray]:
    df, states = make_flight(seed=2, speed=6.0)
    labelled = label_steps(prepare_flight(df, 1, cfg["data"]), HZ, cfg["labels"])
    truth = nearest_row_truth(df["time"].to_numpy(), states, labelled["t"].to_numpy())
    return labelled, truth


@pytest.mark.parametrize("state", STATES)
def test_labels_recover_the_generating_state(labelled_with_truth, state):
    labelled, truth = labelled_with_truth
    on = truth == state
    assert on.sum() > 50, "the synthetic flight should spend time in every state"
    predicted = labelled[LABEL_COLUMNS[STATES.index(state)]].to_numpy().astype(bool)
    recall = predicted[on].mean()
    false_positive_rate = predicted[~on].mean()
    assert recall >= 0.85, f"{state}: recall {recall:.3f}"
    assert false_positive_rate <= 0.05, f"{state}: false-positive rate {false_positive_rate:.3f}"


def test_idle_hover_is_exclusive_and_every_step_has_a_state(labelled_with_truth):
    labels = labelled_with_truth[0][LABEL_COLUMNS].to_numpy()
    idle = labels[:, STATES.index("IDLE-HOVER")].astype(bool)
    others = labels[:, [i for i, s in enumerate(STATES) if s != "IDLE-HOVER"]].any(axis=1)
    np.testing.assert_array_equal(idle, ~others)


def segment(n: int = 100, vu: float = 0.0, speed_e: float = 0.0, yaw_rate_dps: float = 0.0,
            airborne: bool = True) -> dict[str, np.ndarray]:
    t = np.arange(n) / HZ
    return {"vu": np.full(n, vu), "ve": np.full(n, speed_e), "vn": np.zeros(n),
            "yaw": np.deg2rad(yaw_rate_dps) * t, "airborne": np.full(n, airborne)}


def labels_of(seg: dict[str, np.ndarray], cfg) -> pd.DataFrame:
    out = label_segment(seg["vu"], seg["ve"], seg["vn"], seg["yaw"], seg["airborne"], HZ,
                        cfg["labels"])
    return pd.DataFrame(out, columns=list(STATES))


def test_pure_hover_is_only_idle_hover(cfg):
    rng = np.random.default_rng(0)
    seg = segment()
    seg["vu"] = 0.05 * rng.standard_normal(100)   # GPS noise, well below the thresholds
    seg["ve"] = 0.1 * rng.standard_normal(100)
    labels = labels_of(seg, cfg)
    assert labels["IDLE-HOVER"].all()
    assert labels.drop(columns="IDLE-HOVER").sum().sum() == 0


def test_straight_climb_is_ascend_not_descend(cfg):
    labels = labels_of(segment(vu=2.0), cfg)
    assert labels["ASCEND"].all()
    assert not labels["DESCEND"].any()
    assert not labels["IDLE-HOVER"].any()


def test_straight_sink_is_descend_not_ascend(cfg):
    labels = labels_of(segment(vu=-1.5), cfg)
    assert labels["DESCEND"].all()
    assert not labels["ASCEND"].any()


def test_turn_in_place_is_turn_not_hmsl(cfg):
    labels = labels_of(segment(yaw_rate_dps=30.0), cfg)
    assert labels["TURN"].all()
    assert not labels["HMSL"].any()


def test_yaw_change_on_the_ground_is_not_a_turn(cfg):
    labels = labels_of(segment(yaw_rate_dps=30.0, airborne=False), cfg)
    assert not labels["TURN"].any()
    assert labels["IDLE-HOVER"].all()


def test_climbing_while_moving_is_ascend_and_hmsl(cfg):
    labels = labels_of(segment(vu=2.0, speed_e=5.0), cfg)
    assert labels["ASCEND"].all()
    assert labels["HMSL"].all()


def test_label_steps_labels_each_segment_separately(cfg):
    # Two segments back to back: a climb then a hover. Smoothing must not leak across them.
    n = 50
    steps = pd.DataFrame({
        "flight": 1, "segment": np.r_[np.zeros(n), np.ones(n)].astype(int),
        "vu": np.r_[np.full(n, 2.0), np.zeros(n)], "ve": 0.0, "vn": 0.0, "yaw": 0.0,
        "airborne": True,
    })
    out = label_steps(steps, HZ, cfg["labels"])
    assert out.loc[steps["segment"] == 0, "state_ASCEND"].all()
    assert out.loc[steps["segment"] == 1, "state_IDLE-HOVER"].all()


def test_prevalence_shares_sum_to_the_mean_number_of_labels(labelled_with_truth):
    labelled = labelled_with_truth[0]
    report = prevalence(labelled)
    labels = labelled[LABEL_COLUMNS].to_numpy()
    assert report["steps"] == len(labelled)
    assert sum(report["share"].values()) == pytest.approx(labels.sum(axis=1).mean())
    assert report["multi_label_share"] == pytest.approx((labels.sum(axis=1) > 1).mean())
    air = labelled["airborne"].to_numpy(bool)
    assert sum(report["share_airborne"].values()) == pytest.approx(
        labels[air].sum(axis=1).mean())


def test_prevalence_combination_shares_sum_to_one():
    labelled = pd.DataFrame(np.zeros((10, len(STATES)), dtype=np.uint8), columns=LABEL_COLUMNS)
    labelled["airborne"] = True
    labelled.loc[:5, "state_IDLE-HOVER"] = 1
    labelled.loc[6:, ["state_ASCEND", "state_HMSL"]] = 1
    report = prevalence(labelled)
    assert report["top_combinations"] == pytest.approx({"IDLE-HOVER": 0.6, "ASCEND+HMSL": 0.4})
    assert report["share"]["IDLE-HOVER"] == pytest.approx(0.6)
    assert report["multi_label_share"] == pytest.approx(0.4)


def test_label_segment_is_states_from_signals_of_the_centred_signals(cfg):
    rng = np.random.default_rng(5)
    n = 200
    vu, ve, vn = rng.normal(0, 1, n), rng.normal(0, 2, n), rng.normal(0, 2, n)
    yaw = np.cumsum(rng.normal(0, 0.03, n))
    airborne = rng.random(n) > 0.2
    size = int(round(cfg["labels"]["smooth_s"] * HZ))
    expected = states_from_signals(
        moving_mean(vu, size), moving_mean(np.hypot(ve, vn), size),
        moving_mean(np.rad2deg(np.gradient(yaw) * HZ), size), airborne, cfg["labels"])
    np.testing.assert_array_equal(
        label_segment(vu, ve, vn, yaw, airborne, HZ, cfg["labels"]), expected)


@pytest.mark.parametrize("excludes", [True, False])
def test_states_from_signals_thresholds(cfg, excludes):
    lab = {**cfg["labels"], "hmsl_excludes_turn": excludes}
    #            vu     speed  yaw rate  airborne
    rows = [(0.0, 0.0, 0.0, True),        # hover
            (0.6, 0.0, 0.0, True),        # climbing
            (-0.6, 0.0, 0.0, True),       # sinking
            (0.0, 2.0, 0.0, True),        # straight flight
            (0.0, 2.0, -9.0, True),       # turning in flight
            (0.0, 0.0, 9.0, False)]       # yaw on the ground
    vu, speed, rate, air = (np.array(c) for c in zip(*rows, strict=True))
    out = pd.DataFrame(states_from_signals(vu, speed, rate, air, lab), columns=list(STATES))
    assert out.to_numpy().dtype == np.uint8
    np.testing.assert_array_equal(out["IDLE-HOVER"], [1, 0, 0, 0, 0, 1])
    np.testing.assert_array_equal(out["ASCEND"], [0, 1, 0, 0, 0, 0])
    np.testing.assert_array_equal(out["DESCEND"], [0, 0, 1, 0, 0, 0])
    np.testing.assert_array_equal(out["TURN"], [0, 0, 0, 0, 1, 0])
    np.testing.assert_array_equal(out["HMSL"], [0, 0, 0, 1, 0 if excludes else 1, 0])


def test_label_lookahead_is_how_much_earlier_than_the_trailing_rule_a_label_turns_on(cfg):
    """A vertical-speed step: the centred label turns ASCEND on `lookahead` rows before the
    trailing (causal) one; a yaw-rate step turns TURN on one row more before."""
    n, step = 100, 50
    rise = np.where(np.arange(n) >= step, 2.0, 0.0)
    zeros, air = np.zeros(n), np.ones(n, bool)

    def first_on(state, centred, vu=zeros, yaw=zeros):
        lab = {**cfg["labels"], "centred": centred}
        on = label_segment(vu, zeros, zeros, yaw, air, HZ, lab)[:, STATES.index(state)]
        return int(np.flatnonzero(on)[0])

    centred = {**cfg["labels"], "centred": True}
    ahead = label_lookahead_s(centred, HZ)
    assert ahead["ASCEND"] == pytest.approx(0.4) and ahead["TURN"] == pytest.approx(0.5)
    assert set(label_lookahead_s({**centred, "centred": False}, HZ).values()) == {0.0}
    assert (first_on("ASCEND", False, vu=rise) - first_on("ASCEND", True, vu=rise)
            == round(ahead["ASCEND"] * HZ))
    yaw = np.cumsum(np.where(np.arange(n) >= step, np.deg2rad(20.0) / HZ, 0.0))
    assert (first_on("TURN", False, yaw=yaw) - first_on("TURN", True, yaw=yaw)
            == round(ahead["TURN"] * HZ))
