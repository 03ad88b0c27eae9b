"""The generalisation protocols: leave-configuration-out splits, turned and mirrored flights."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from mlfst import kinematics as kin
from mlfst.data.labels import LABEL_COLUMNS, label_steps
from mlfst.data.prepare import prepare_folder
from mlfst.data.split import CONFIGURATION, SPLITS, split_configurations
from mlfst.data.windows import flight_windows, future_targets
from mlfst.evaluation.protocols.streams import transformed_flights

FRACTIONS = {"train": 0.7, "val": 0.15, "test": 0.15}


def plans(n_configs: int, flights_per_config: int, seed: int = 0) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    rows, flight = [], 100
    for c in range(n_configs):
        speed, payload, altitude = rng.choice([4.0, 6.0, 8.0]), c * 100.0, rng.choice([25, 50])
        for _ in range(flights_per_config):
            rows.append({"flight": flight, "speed": speed, "payload": payload,
                         "altitude": altitude})
            flight += 1
    return pd.DataFrame(rows)


# Leave-configuration-out


@pytest.mark.parametrize("seed", [0, 1, 42])
def test_no_configuration_is_in_two_sets_and_every_flight_is_in_one(seed):
    p = plans(20, 3, seed)
    splits = split_configurations(p, FRACTIONS, seed)
    config_of = {int(r.flight): tuple(getattr(r, c) for c in CONFIGURATION) for r in p.itertuples()}
    seen = {s: {config_of[f] for f in splits[s]} for s in SPLITS}
    for a in SPLITS:
        for b in SPLITS:
            if a < b:
                assert not seen[a] & seen[b], (a, b)
    assigned = sorted(f for s in SPLITS for f in splits[s])
    assert assigned == sorted(p["flight"])
    assert all(splits[s] for s in SPLITS)


def test_the_split_is_seeded_and_roughly_keeps_the_fractions():
    p = plans(30, 3)
    a, b = split_configurations(p, FRACTIONS, 7), split_configurations(p, FRACTIONS, 7)
    assert a == b
    assert split_configurations(p, FRACTIONS, 8) != a
    assert abs(len(a["train"]) - 0.7 * len(p)) <= 3


def test_the_split_needs_the_plan_columns_and_three_configurations():
    with pytest.raises(ValueError, match="payload"):
        split_configurations(plans(5, 3).drop(columns="payload"), FRACTIONS, 0)
    with pytest.raises(ValueError, match="3 configurations"):
        split_configurations(plans(2, 3), FRACTIONS, 0)


# Turned and mirrored flights


@pytest.fixture
def labelled(synthetic_raw, cfg) -> pd.DataFrame:
    steps, _ = prepare_folder(synthetic_raw, cfg["data"], routes=["R1"], progress=False)
    return label_steps(steps, float(cfg["data"]["resample_hz"]), cfg["labels"])


def features_and_targets(steps: pd.DataFrame, cfg) -> tuple[np.ndarray, np.ndarray]:
    features = list(cfg["windows"]["features"])
    channels = kin.channels_for(features, "heading")
    arrays = flight_windows(steps, sorted(steps["flight"].unique()), channels, 30, 30, stride=5)
    idx = arrays["ends"][:, None] + np.arange(-29, 1)
    x = kin.window_features(arrays["steps"][idx], arrays["pos"][idx], channels, features)
    y = future_targets(arrays, arrays["ends"], 30, 10.0, "cv_residual", "heading")
    return x, y


@pytest.mark.parametrize("mirror", [False, True])
def test_a_turned_flight_has_the_same_heading_frame_inputs_and_targets(labelled, cfg, mirror):
    # the data-level transform and the feature-level mirror are written separately: they agree
    x0, y0 = features_and_targets(labelled, cfg)
    x1, y1 = features_and_targets(kin.turn_flight(labelled, 2.1, mirror), cfg)
    features = list(cfg["windows"]["features"])
    if mirror:
        x0 = kin.mirror_features(x0, features, np.ones(len(x0), dtype=bool))
        y0[..., kin.MIRROR_AXIS] *= -1.0
    np.testing.assert_allclose(x1, x0, atol=2e-4)
    np.testing.assert_allclose(y1, y0, atol=1e-5)  # velocities are stored as float32


def test_a_turned_flight_moves_on_the_ground_and_keeps_its_labels(labelled):
    turned = kin.turn_flight(labelled, np.pi / 2)
    np.testing.assert_allclose(turned["e"], -labelled["n"], atol=1e-9)
    np.testing.assert_allclose(turned["n"], labelled["e"], atol=1e-9)
    np.testing.assert_allclose(np.hypot(turned["ve"], turned["vn"]),
                               np.hypot(labelled["ve"], labelled["vn"]))
    pd.testing.assert_frame_equal(turned[LABEL_COLUMNS], labelled[LABEL_COLUMNS])
    assert "lat" not in turned.columns  # not the same ground any more


def test_transformed_flights_are_seeded_and_mirror_about_half(labelled):
    a, done_a = transformed_flights(labelled, seed=3)
    b, done_b = transformed_flights(labelled, seed=3)
    pd.testing.assert_frame_equal(a, b)
    assert done_a == done_b
    n = labelled["flight"].nunique()
    assert [d["flight"] for d in done_a] == sorted(labelled["flight"].unique())
    assert sum(d["mirrored"] for d in done_a) == round(n / 2)
    _, done_c = transformed_flights(labelled, seed=4)
    assert [d["turned_deg"] for d in done_c] != [d["turned_deg"] for d in done_a]
