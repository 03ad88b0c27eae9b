"""Window ends, per-split arrays, the training-only scaler, and the memory-mapped load."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mlfst.labels import LABEL_COLUMNS, label_steps
from mlfst.prepare import prepare_folder
from mlfst.windows import (
    ARRAY_NAMES,
    RELATIVE_FEATURES,
    TARGETS,
    Scaling,
    build_windows,
    future_targets,
    gather_inputs,
    load_split,
    split_arrays,
    step_features,
    to_displacement,
    window_ends,
)

HZ = 10.0
SPLITS = {"train": [1, 2], "val": [3], "test": [4]}


# window_ends


def expected_ends(key: np.ndarray, ws: int, hs: int, stride: int) -> list[int]:
    """Brute force: every stride-th window start of each run whose steps all share one key."""
    out = []
    starts = [i for i in range(len(key)) if i == 0 or key[i] != key[i - 1]]
    for a, b in zip(starts, [*starts[1:], len(key)], strict=True):
        out += list(range(a + ws - 1, b - hs, stride))
    return out


def random_layout(rng: np.random.Generator) -> np.ndarray:
    lengths = rng.integers(1, 60, size=rng.integers(1, 8))
    keys = rng.permutation(1000)[: len(lengths)]
    return np.repeat(keys, lengths)


def test_window_ends_never_span_two_segments():
    rng = np.random.default_rng(0)
    for _ in range(300):
        key = random_layout(rng)
        ws, hs, stride = (int(v) for v in rng.integers(1, 20, size=3))
        ends = window_ends(key, ws, hs, stride)
        assert ends.dtype == np.int64
        for end in ends:
            assert end - ws + 1 >= 0 and end + hs < len(key)
            assert np.all(key[end - ws + 1:end + hs + 1] == key[end]), (ws, hs, end)


def test_window_ends_are_every_strideth_window_of_each_segment():
    rng = np.random.default_rng(1)
    for _ in range(300):
        key = random_layout(rng)
        ws, hs, stride = (int(v) for v in rng.integers(1, 20, size=3))
        assert window_ends(key, ws, hs, stride).tolist() == expected_ends(key, ws, hs, stride)


def test_window_ends_by_hand():
    key = np.array([7] * 10 + [8] * 4 + [9] * 8)
    # ws 3, hs 2: segment 7 gives ends 2..7, segment 8 (4 steps) none, segment 9 ends 16..19.
    assert window_ends(key, 3, 2, 1).tolist() == [2, 3, 4, 5, 6, 7, 16, 17, 18, 19]
    assert window_ends(key, 3, 2, 3).tolist() == [2, 5, 16, 19]


def test_window_ends_of_segments_too_short_is_empty():
    assert window_ends(np.zeros(5, dtype=int), 3, 3, 1).shape == (0,)


@pytest.mark.parametrize(("ws", "hs", "stride"), [(0, 1, 1), (1, 0, 1), (1, 1, 0)])
def test_window_ends_rejects_non_positive_sizes(ws, hs, stride):
    with pytest.raises(ValueError):
        window_ends(np.zeros(10, dtype=int), ws, hs, stride)


def test_windows_never_span_two_flights_whatever_the_segment_numbers():
    n = 20
    steps = pd.DataFrame({"flight": [1] * n + [2] * n, "segment": [1000] * n + [0] * n,
                          "t": np.r_[np.arange(n), np.arange(n)] / HZ})
    for col in ["e", "n", "u", "ve", "vn", "vu", *LABEL_COLUMNS]:
        steps[col] = 0.0
    steps["airborne"] = True
    arrays = split_arrays(steps, [1, 2], ["ve"])
    ends = window_ends(arrays["segment_key"], 10, 10, 1)
    first, last = arrays["flight"][ends - 9], arrays["flight"][ends + 10]
    np.testing.assert_array_equal(first, last)


# build_windows on synthetic labelled flights


@pytest.fixture
def labelled(cfg, synthetic_raw) -> pd.DataFrame:
    steps, _ = prepare_folder(synthetic_raw, cfg["data"], routes=["R1"], progress=False)
    return label_steps(steps, HZ, cfg["labels"])


def test_build_windows_array_shapes(cfg, labelled):
    win = cfg["windows"]
    per_split, scaling = build_windows(labelled, SPLITS, win, HZ)
    n_step_features = len(step_features(win["features"]))
    assert set(per_split) == {"train", "val", "test"}
    for name, arrays in per_split.items():
        assert set(arrays) == set(ARRAY_NAMES)
        n = int(labelled["flight"].isin(SPLITS[name]).sum())
        assert arrays["steps"].shape == (n, n_step_features)
        assert arrays["steps"].dtype == np.float32
        assert arrays["pos"].shape == arrays["vel"].shape == (n, 3)
        assert arrays["labels"].shape == (n, len(LABEL_COLUMNS))
        assert arrays["airborne"].shape == arrays["flight"].shape == arrays["t"].shape == (n,)
        assert set(np.unique(arrays["flight"])) == set(SPLITS[name])
        assert arrays["ends"].max() + win["hs"] < n
    strides = np.diff(per_split["train"]["ends"])
    assert (strides >= win["stride_train"]).all()
    assert len(scaling.step_mean) == len(scaling.step_scale) == n_step_features
    assert len(scaling.target_mean) == len(scaling.target_scale) == win["hs"] * 3
    assert len(scaling.rel_scale) == 3
    assert scaling.features == list(win["features"])


def test_training_steps_are_standardised(cfg, labelled):
    per_split, _ = build_windows(labelled, SPLITS, cfg["windows"], HZ)
    steps = per_split["train"]["steps"].astype(np.float64)
    varying = steps.std(axis=0) > 0
    np.testing.assert_allclose(steps.mean(axis=0), 0.0, atol=1e-4)
    np.testing.assert_allclose(steps.std(axis=0)[varying], 1.0, atol=1e-3)


def distort(labelled: pd.DataFrame, flights: list[int], features: list[str]) -> pd.DataFrame:
    out = labelled.copy()
    rows = out["flight"].isin(flights)
    for col in [*step_features(features), "e", "n", "u"]:
        out.loc[rows, col] = out.loc[rows, col] * 50.0 + 1e3
    return out


def test_scaler_is_fitted_on_training_flights_only(cfg, labelled):
    win = cfg["windows"]
    _, scaling = build_windows(labelled, SPLITS, win, HZ)
    changed = distort(labelled, SPLITS["val"] + SPLITS["test"], win["features"])
    _, scaling_changed = build_windows(changed, SPLITS, win, HZ)
    assert scaling_changed == scaling


def test_scaler_follows_the_training_flights(cfg, labelled):
    # The counterpart: the same change to a training flight does move the scaler.
    win = cfg["windows"]
    _, scaling = build_windows(labelled, SPLITS, win, HZ)
    _, scaling_changed = build_windows(distort(labelled, [1], win["features"]), SPLITS, win, HZ)
    assert scaling_changed.step_mean != scaling.step_mean


def test_build_windows_raises_when_a_split_has_no_window(cfg, labelled):
    win = {**cfg["windows"], "ws": 5000}
    with pytest.raises(ValueError, match="no window"):
        build_windows(labelled, SPLITS, win, HZ)


def test_build_windows_names_an_unknown_feature(cfg, labelled):
    win = {**cfg["windows"], "features": [*cfg["windows"]["features"], "airspeed"]}
    with pytest.raises(KeyError, match="airspeed"):
        build_windows(labelled, SPLITS, win, HZ)


# gather_inputs and future_targets on hand-made arrays


def identity_scaling(features: list[str], hs: int = 2) -> Scaling:
    n = len(step_features(features))
    return Scaling(features=features, step_mean=[0.0] * n, step_scale=[1.0] * n,
                   rel_scale=[1.0, 1.0, 1.0], target_mean=[0.0] * (3 * hs),
                   target_scale=[1.0] * (3 * hs))


def hand_arrays(n: int = 12) -> dict[str, np.ndarray]:
    t = np.arange(n, dtype=float)
    pos = np.column_stack([2.0 * t, -1.0 * t, 0.5 * t ** 2])
    vel = np.column_stack([np.full(n, 20.0), np.full(n, -10.0), 10.0 * t])
    return {"pos": pos, "vel": vel}


def test_gather_inputs_puts_relative_position_zero_at_the_last_step():
    features = ["ve", "rel_e", "rel_n", "rel_u"]
    a = hand_arrays()
    steps = np.random.default_rng(0).normal(size=(12, 1)).astype(np.float32)
    x = gather_inputs(steps, a["pos"], np.array([4, 9]), 4, identity_scaling(features))
    assert x.shape == (2, 4, 4)
    assert x.dtype == np.float32
    np.testing.assert_array_equal(x[:, -1, 1:], 0.0)
    # One step before the end, rel = pos[end - 1] - pos[end].
    np.testing.assert_allclose(x[1, -2, 1:], a["pos"][8] - a["pos"][9])


def test_gather_inputs_returns_features_in_the_configured_order():
    features = ["vu", "rel_n", "height", "rel_e", "ve", "rel_u"]
    a = hand_arrays()
    n = 12
    # Step columns in step_features order: vu, height, ve.
    steps = np.column_stack([np.full(n, 1.0), np.full(n, 2.0), np.full(n, 3.0)]).astype(
        np.float32)
    x = gather_inputs(steps, a["pos"], np.array([5]), 3, identity_scaling(features))
    window = a["pos"][3:6] - a["pos"][5]
    np.testing.assert_allclose(x[0, :, 0], 1.0)
    np.testing.assert_allclose(x[0, :, 1], window[:, 1])
    np.testing.assert_allclose(x[0, :, 2], 2.0)
    np.testing.assert_allclose(x[0, :, 3], window[:, 0])
    np.testing.assert_allclose(x[0, :, 4], 3.0)
    np.testing.assert_allclose(x[0, :, 5], window[:, 2])


def test_gather_inputs_divides_relative_positions_by_rel_scale():
    features = list(RELATIVE_FEATURES)
    scaling = Scaling(features=features, step_mean=[], step_scale=[], rel_scale=[2.0, 4.0, 8.0],
                      target_mean=[], target_scale=[])
    a = hand_arrays()
    x = gather_inputs(np.zeros((12, 0), np.float32), a["pos"], np.array([6]), 2, scaling)
    np.testing.assert_allclose(x[0, 0], (a["pos"][5] - a["pos"][6]) / [2.0, 4.0, 8.0])


def test_future_targets_displacement_is_relative_to_the_last_input():
    a = hand_arrays()
    y = future_targets(a, np.array([3, 7]), 2, HZ, "displacement")
    assert y.shape == (2, 2, 3)
    np.testing.assert_allclose(y[0], a["pos"][[4, 5]] - a["pos"][3])
    np.testing.assert_allclose(y[1], a["pos"][[8, 9]] - a["pos"][7])


def test_future_targets_absolute_is_the_enu_position():
    a = hand_arrays()
    y = future_targets(a, np.array([3, 7]), 2, HZ, "absolute")
    np.testing.assert_allclose(y[1], a["pos"][[8, 9]])


def test_future_targets_cv_residual_subtracts_constant_velocity():
    a = hand_arrays()
    y = future_targets(a, np.array([3]), 2, HZ, "cv_residual")
    cv = a["vel"][3] * np.array([[0.1], [0.2]])
    np.testing.assert_allclose(y[0], a["pos"][[4, 5]] - a["pos"][3] - cv)


@pytest.mark.parametrize("target", TARGETS)
def test_to_displacement_inverts_future_targets(target):
    a = hand_arrays()
    ends = np.array([2, 5, 8])
    y = future_targets(a, ends, 3, HZ, target)
    np.testing.assert_allclose(to_displacement(y, a, ends, HZ, target),
                               future_targets(a, ends, 3, HZ, "displacement"), atol=1e-12)


def test_future_targets_rejects_an_unknown_target():
    with pytest.raises(ValueError, match=r"windows\.target"):
        future_targets(hand_arrays(), np.array([3]), 2, HZ, "velocity")


# Saved arrays, loaded memory-mapped


def test_load_split_memory_maps_the_saved_arrays(cfg, labelled, tmp_path: Path):
    per_split, _ = build_windows(labelled, SPLITS, cfg["windows"], HZ)
    train = per_split["train"]
    for name, arr in train.items():
        np.save(tmp_path / f"{name}.npy", arr)
    loaded = load_split(tmp_path)
    assert set(loaded) == set(ARRAY_NAMES)
    for name in ARRAY_NAMES:
        assert isinstance(loaded[name], np.memmap), name
        assert loaded[name].dtype == train[name].dtype
        np.testing.assert_array_equal(loaded[name], train[name])
    in_memory = load_split(tmp_path, mmap=False)
    assert not isinstance(in_memory["steps"], np.memmap)
