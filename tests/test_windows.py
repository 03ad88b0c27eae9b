"""Window ends, per-split arrays, the training-only scaler, and the memory-mapped load."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mlfst import kinematics as kin
from mlfst.data.batches import WindowBatches
from mlfst.data.labels import LABEL_COLUMNS, label_steps
from mlfst.data.prepare import prepare_folder
from mlfst.data.windows import (
    ARRAY_NAMES,
    Scaling,
    build_windows,
    future_displacement,
    future_targets,
    gather_inputs,
    load_split,
    mirror_probability,
    raw_inputs,
    scale_inputs,
    split_arrays,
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
    for col in ["e", "n", "u", "ve", "vn", "vu", "yaw", *LABEL_COLUMNS]:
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


def with_hold(win: dict, hold_s: float) -> dict:
    """The held hovers alone (no low take-offs: below)."""
    return {**win, "augment": {**win["augment"], "hold_s": hold_s, "low_takeoffs": 0}}


def test_build_windows_array_shapes(cfg, labelled):
    win = with_hold(cfg["windows"], 0.0)  # the held hovers and the low take-offs: below
    per_split, scaling = build_windows(labelled, SPLITS, win, HZ)
    channels = kin.channels_for(win["features"], win["frame"])
    assert scaling.channels == channels and scaling.frame == win["frame"] == "heading"
    assert set(per_split) == {"train", "val", "test"}
    for name, arrays in per_split.items():
        assert set(arrays) == set(ARRAY_NAMES)
        n = int(labelled["flight"].isin(SPLITS[name]).sum())
        assert arrays["steps"].shape == (n, len(channels))
        assert arrays["steps"].dtype == np.float32
        assert arrays["pos"].shape == arrays["vel"].shape == (n, 3)
        assert arrays["yaw"].shape == (n,)
        assert arrays["labels"].shape == (n, len(LABEL_COLUMNS))
        assert arrays["airborne"].shape == arrays["flight"].shape == arrays["t"].shape == (n,)
        assert set(np.unique(arrays["flight"])) == set(SPLITS[name])
        assert arrays["ends"].max() + win["hs"] < n
    strides = np.diff(per_split["train"]["ends"])
    assert (strides >= win["stride_train"]).all()
    assert len(scaling.feature_mean) == len(scaling.feature_scale) == len(win["features"])
    assert len(scaling.target_mean) == len(scaling.target_scale) == win["hs"] * 3
    assert scaling.features == list(win["features"])


def assert_only_appended_to_training(augmented: dict, plain: dict) -> int:
    """The validation and test arrays as they were, and the training arrays the plain ones with
    more rows and window ends after them; returns the plain training rows."""
    for name in ("val", "test"):
        for key in ARRAY_NAMES:
            np.testing.assert_array_equal(augmented[name][key], plain[name][key])
    train, real = augmented["train"], plain["train"]
    n = len(real["t"])
    for key in ARRAY_NAMES:
        if key != "ends":
            np.testing.assert_array_equal(train[key][:n], real[key])
    np.testing.assert_array_equal(train["ends"][:len(real["ends"])], real["ends"])
    return n


def test_held_hovers_join_the_training_split_only_as_flights_of_their_own(cfg, labelled):
    win = cfg["windows"]
    plain, _ = build_windows(labelled, SPLITS, with_hold(win, 0.0), HZ)
    held, _ = build_windows(labelled, SPLITS, with_hold(win, 20.0), HZ)
    n = assert_only_appended_to_training(held, plain)
    train, real = held["train"], plain["train"]
    extra = train["ends"][len(real["ends"]):]
    # each held flight is a training flight's own hover, 20 s long, under minus its id
    ids = sorted({int(f) for f in train["flight"][n:]})
    assert ids and all(-f in SPLITS["train"] for f in ids)
    assert len(train["t"]) - n == 200 * len(ids)
    assert len(extra) and (extra >= n).all()
    # what they teach: in the air, hovering, and the drone stays where it is
    assert train["airborne"][extra].all()
    assert (train["labels"][extra][:, 0] == 1).all() and (train["labels"][extra][:, 1:] == 0).all()
    future = future_displacement(train, extra, win["hs"])
    assert np.linalg.norm(future[:, -1, :2], axis=-1).mean() < 0.3
    assert np.abs(future[:, -1, 2]).max() < 0.5


def with_takeoffs(win: dict, count: int) -> dict:
    return {**win, "augment": {**win["augment"], "hold_s": 0.0, "low_takeoffs": count}}


def test_low_takeoffs_join_the_training_split_only_as_take_offs_that_level_off_low(
        cfg, labelled):
    win = cfg["windows"]
    plain, _ = build_windows(labelled, SPLITS, with_takeoffs(win, 0), HZ)
    cut, _ = build_windows(labelled, SPLITS, with_takeoffs(win, 2), HZ)
    n = assert_only_appended_to_training(cut, plain)
    train, real = cut["train"], plain["train"]
    # two copies of each training flight's take-off, under minus (its id + 1000 x the copy)
    ids = sorted({int(f) for f in train["flight"][n:]})
    assert sorted(-f % 1000 for f in ids) == sorted(2 * SPLITS["train"])
    assert {-f // 1000 for f in ids} == {1, 2}
    low, high = win["augment"]["low_takeoff_m"]
    for f in ids:
        rows = np.flatnonzero(train["flight"] == f)
        own = np.flatnonzero(real["flight"] == -f % 1000)
        up = train["pos"][rows, 2] - train["pos"][rows[0], 2]
        # from the ground, up the flight's own climb, which goes on to its cruise...
        assert not train["airborne"][rows[0]] and train["airborne"][rows].any()
        top = (real["pos"][own, 2] - real["pos"][own[0], 2]).max()
        # ...where this one levels off 6 m above a cut in [low, high]
        assert low - 0.5 < up.max() <= high + 6.5 < top
        # and it flies on, its steps no longer than the flight's own
        step = np.linalg.norm(np.diff(train["pos"][rows], axis=0), axis=1)
        assert step.max() <= np.linalg.norm(np.diff(real["pos"][own], axis=0), axis=1).max() + 1e-6
    extra = train["ends"][len(real["ends"]):]
    assert len(extra) and (extra >= n).all()


def test_low_takeoffs_of_flights_numbered_past_1000_keep_ids_of_their_own(cfg, labelled):
    # training flights 1 and 1001: with a fixed step of 1000, flight 1's second copy and flight
    # 1001's first would share an id (and be windowed as one stream)
    number = {1: 1, 2: 1001, 3: 3, 4: 4}
    shifted = labelled.assign(flight=labelled["flight"].map(number))
    splits = {name: [number[f] for f in flights] for name, flights in SPLITS.items()}
    cut, _ = build_windows(shifted, splits, with_takeoffs(cfg["windows"], 2), HZ)
    plain, _ = build_windows(shifted, splits, with_takeoffs(cfg["windows"], 0), HZ)
    extra = cut["train"]["flight"][len(plain["train"]["t"]):]
    ids = {int(f) for f in extra}
    # two copies of each training flight, each under an id of its own: minus (flight + copy x
    # 10,000), none equal to a flight's or a held hover's
    assert sorted(-f % 10_000 for f in ids) == sorted(2 * splits["train"])
    assert {-f // 10_000 for f in ids} == {1, 2}
    for f in ids:  # each is one take-off: one lift-off from the ground
        air = cut["train"]["airborne"][cut["train"]["flight"] == f].astype(int)
        assert (np.diff(air) == 1).sum() == 1


def test_low_takeoffs_must_be_a_count(cfg, labelled):
    with pytest.raises(ValueError, match="low_takeoffs"):
        build_windows(labelled, SPLITS, with_takeoffs(cfg["windows"], -1), HZ)
    with pytest.raises(ValueError, match="low_takeoffs"):
        build_windows(labelled, SPLITS, with_takeoffs(cfg["windows"], 1.5), HZ)


def test_hold_seconds_must_not_be_negative(cfg, labelled):
    with pytest.raises(ValueError, match="hold_s"):
        build_windows(labelled, SPLITS, with_hold(cfg["windows"], -1.0), HZ)


def test_step_arrays_hold_the_labelled_channels_unscaled(cfg, labelled):
    per_split, scaling = build_windows(labelled, SPLITS, cfg["windows"], HZ)
    part = labelled[labelled["flight"].isin(SPLITS["train"])].sort_values(["flight", "segment",
                                                                           "t"])
    train = per_split["train"]
    # the training flights' own steps first; the held hovers after them (below)
    np.testing.assert_array_equal(train["steps"][:len(part)],
                                  part[scaling.channels].to_numpy(np.float32))
    np.testing.assert_array_equal(train["yaw"][:len(part)], part["yaw"].to_numpy())
    np.testing.assert_array_equal(train["pos"][:len(part)], part[["e", "n", "u"]].to_numpy())


def test_training_inputs_are_standardised(cfg, labelled):
    # mirroring off: every feature has mean 0 and (where it varies) sd 1 on the training windows
    win = {**cfg["windows"], "augment": {"mirror": 0.0}}
    per_split, scaling = build_windows(labelled, SPLITS, win, HZ)
    train = per_split["train"]
    assert len(train["ends"]) < 20000  # the scaler saw every window
    x = gather_inputs(train, train["ends"], win["ws"], scaling).reshape(-1, len(win["features"]))
    x = x.astype(np.float64)
    varying = np.asarray(scaling.feature_scale) != 1.0
    assert varying.sum() >= len(win["features"]) - 2
    np.testing.assert_allclose(x.mean(axis=0), 0.0, atol=1e-3)
    np.testing.assert_allclose(x.std(axis=0)[varying], 1.0, atol=1e-3)
    y = future_targets(train, train["ends"], win["hs"], HZ, win["target"], win["frame"])
    np.testing.assert_allclose(y.reshape(len(y), -1).mean(axis=0), scaling.target_mean,
                               atol=1e-6)


def test_with_mirroring_what_flips_sign_has_mean_zero(cfg, labelled):
    win = cfg["windows"]
    assert mirror_probability(win) > 0
    _, mirrored = build_windows(labelled, SPLITS, win, HZ)
    unmirrored = {**win, "augment": {**win["augment"], "mirror": 0.0}}
    _, plain = build_windows(labelled, SPLITS, unmirrored, HZ)
    assert mirrored.feature_scale == plain.feature_scale
    for f, m, p in zip(win["features"], mirrored.feature_mean, plain.feature_mean, strict=True):
        assert m == (0.0 if f in kin.MIRROR_NEGATES else p), f
    tm = np.reshape(mirrored.target_mean, (-1, 3))
    tp = np.reshape(plain.target_mean, (-1, 3))
    np.testing.assert_array_equal(tm[:, kin.MIRROR_AXIS], 0.0)
    assert np.abs(tp[:, kin.MIRROR_AXIS]).max() > 0
    np.testing.assert_array_equal(np.delete(tm, kin.MIRROR_AXIS, 1),
                                  np.delete(tp, kin.MIRROR_AXIS, 1))


def distort(labelled: pd.DataFrame, flights: list[int], channels: list[str]) -> pd.DataFrame:
    out = labelled.copy()
    rows = out["flight"].isin(flights)
    for col in [*channels, "e", "n", "u", "ve", "vn", "vu", "yaw"]:
        out.loc[rows, col] = out.loc[rows, col] * 50.0 + 1e3
    return out


def test_scaler_is_fitted_on_training_flights_only(cfg, labelled):
    win = cfg["windows"]
    _, scaling = build_windows(labelled, SPLITS, win, HZ)
    changed = distort(labelled, SPLITS["val"] + SPLITS["test"], scaling.channels)
    _, scaling_changed = build_windows(changed, SPLITS, win, HZ)
    assert scaling_changed == scaling


def test_scaler_follows_the_training_flights(cfg, labelled):
    # The counterpart: the same change to a training flight does move the scaler.
    win = cfg["windows"]
    _, scaling = build_windows(labelled, SPLITS, win, HZ)
    _, scaling_changed = build_windows(distort(labelled, [1], scaling.channels), SPLITS, win, HZ)
    assert scaling_changed.feature_scale != scaling.feature_scale
    assert scaling_changed.target_scale != scaling.target_scale


def test_build_windows_raises_when_a_split_has_no_window(cfg, labelled):
    win = {**cfg["windows"], "ws": 5000}
    with pytest.raises(ValueError, match="no window"):
        build_windows(labelled, SPLITS, win, HZ)


def test_build_windows_names_an_unknown_feature(cfg, labelled):
    win = {**cfg["windows"], "features": [*cfg["windows"]["features"], "airspeed"],
           "augment": {"mirror": 0.0}}
    with pytest.raises(KeyError, match="airspeed"):
        build_windows(labelled, SPLITS, win, HZ)


def test_scaling_round_trips_through_a_dict_and_names_what_an_old_one_lacks(cfg, labelled):
    _, scaling = build_windows(labelled, SPLITS, cfg["windows"], HZ)
    assert Scaling.from_dict(scaling.to_dict()) == scaling
    old = {k: v for k, v in scaling.to_dict().items() if k not in ("channels", "frame")}
    with pytest.raises(ValueError, match="older version"):
        Scaling.from_dict(old)


# mirror_probability


def test_mirror_probability_of_the_default_config(cfg):
    assert mirror_probability(cfg["windows"]) == 0.5
    assert mirror_probability({**cfg["windows"], "augment": None}) == 0.0
    assert mirror_probability({k: v for k, v in cfg["windows"].items() if k != "augment"}) == 0.0


@pytest.mark.parametrize("feature", ["e", "n", "yaw", "ve", "rel_e", "wind_angle_sin",
                                     "orientation_z"])
def test_mirror_probability_rejects_world_frame_features(cfg, feature):
    win = {**cfg["windows"], "features": [*cfg["windows"]["features"], feature]}
    with pytest.raises(ValueError, match=f"'{feature}'"):
        mirror_probability(win)
    # without mirroring the same feature set is fine
    assert mirror_probability({**win, "augment": {"mirror": 0.0}}) == 0.0


def test_mirror_probability_needs_the_heading_frame_and_a_probability(cfg):
    with pytest.raises(ValueError, match="frame=heading"):
        mirror_probability({**cfg["windows"], "frame": "enu"})
    for p in (-0.1, 1.5):
        with pytest.raises(ValueError, match="probability"):
            mirror_probability({**cfg["windows"], "augment": {"mirror": p}})


# WindowBatches mirrors inputs and targets of the same windows


def test_window_batches_mirror_inputs_and_targets_of_the_same_windows(cfg, labelled):
    win = cfg["windows"]
    per_split, scaling = build_windows(labelled, SPLITS, win, HZ)
    train = per_split["train"]
    args = {"ws": win["ws"], "hs": win["hs"], "hz": HZ, "target": win["target"]}
    windows = np.arange(len(train["ends"]))
    plain = WindowBatches(train, scaling, **args)[windows]
    half = WindowBatches(train, scaling, mirror=0.5, seed=3, **args)[windows]
    every = WindowBatches(train, scaling, mirror=1.0, **args)[windows]
    raw = raw_inputs(train, train["ends"], win["ws"], scaling.channels, scaling.features)
    mirrored_x = scale_inputs(kin.mirror_features(raw, scaling.features,
                                                  np.ones(len(windows), bool)), scaling)
    np.testing.assert_array_equal(every["x"].numpy(), mirrored_x)
    y0, y1 = plain["y_m"].numpy(), every["y_m"].numpy()
    np.testing.assert_array_equal(y1[..., kin.MIRROR_AXIS], -y0[..., kin.MIRROR_AXIS])
    np.testing.assert_array_equal(np.delete(y1, kin.MIRROR_AXIS, -1),
                                  np.delete(y0, kin.MIRROR_AXIS, -1))
    for key in ("state", "airborne"):
        if key in plain:
            np.testing.assert_array_equal(every[key].numpy(), plain[key].numpy())
    # the anticipation targets: the labels 1, 2, 3 s after t, which a mirror leaves alone
    steps = [10, 20, 30]
    ahead = WindowBatches(train, scaling, mirror=1.0, ahead_steps=steps, **args)[windows]
    for j, k in enumerate(steps):
        np.testing.assert_array_equal(ahead["ahead"].numpy()[:, j],
                                      np.asarray(train["labels"])[train["ends"] + k])
    # with p = 0.5 about half the windows are mirrored, the inputs and the target alike (a
    # window on the ground may have a zero target: its inputs still say it was mirrored)
    assert not np.any(np.all(mirrored_x == plain["x"].numpy(), axis=(1, 2)))
    flipped = ~np.all(half["x"].numpy() == plain["x"].numpy(), axis=(1, 2))
    assert 0.3 < flipped.mean() < 0.7
    np.testing.assert_array_equal(half["x"].numpy()[flipped], mirrored_x[flipped])
    np.testing.assert_array_equal(half["x"].numpy()[~flipped], plain["x"].numpy()[~flipped])
    np.testing.assert_array_equal(half["y_m"].numpy()[flipped], y1[flipped])
    np.testing.assert_array_equal(half["y_m"].numpy()[~flipped], y0[~flipped])
    moving = np.abs(y0[..., kin.MIRROR_AXIS]).max(axis=1) > 0.05
    assert (flipped & moving).sum() > 10 and (~flipped & moving).sum() > 10
    # seeded: the same seed mirrors the same windows
    again = WindowBatches(train, scaling, mirror=0.5, seed=3, **args)[windows]
    np.testing.assert_array_equal(again["x"].numpy(), half["x"].numpy())


def test_window_batches_computed_once_are_the_windows_gathered_directly(cfg, labelled):
    """The windows are computed once in chunks; a batch in any order, across the chunks'
    edges, is what gathering its windows directly gives, and mirroring a batch leaves the
    stored windows as they were."""
    win = cfg["windows"]
    per_split, scaling = build_windows(labelled, SPLITS, win, HZ)
    train = per_split["train"]
    args = {"ws": win["ws"], "hs": win["hs"], "hz": HZ, "target": win["target"]}
    pick = np.random.default_rng(0).permutation(len(train["ends"]))[:40]
    ends = np.asarray(train["ends"])[pick]
    direct_x = scale_inputs(raw_inputs(train, ends, win["ws"], scaling.channels,
                                       scaling.features), scaling)
    direct_y = future_targets(train, ends, win["hs"], HZ, win["target"], scaling.frame)
    for chunk in (7, 1024):
        batch = WindowBatches(train, scaling, chunk=chunk, **args)[pick]
        np.testing.assert_array_equal(batch["x"].numpy(), direct_x)
        np.testing.assert_array_equal(batch["y_m"].numpy(), direct_y.astype(np.float32))
        np.testing.assert_array_equal(batch["state"].numpy(),
                                      np.asarray(train["labels"])[ends])
    every = WindowBatches(train, scaling, mirror=1.0, chunk=7, **args)
    first, second = every[pick], every[pick]
    np.testing.assert_array_equal(first["y_m"].numpy(), second["y_m"].numpy())
    np.testing.assert_array_equal(first["x"].numpy(), second["x"].numpy())
    # a split without windows: empty batches of the same shapes
    none = WindowBatches({**train, "ends": np.zeros(0, np.int64)}, scaling, **args)
    assert len(none) == 0
    assert none.windows["x"].shape == (0, win["ws"], len(scaling.features))
    assert none.windows["y"].shape == (0, win["hs"], 3)


# gather_inputs and future_targets on hand-made arrays


def identity_scaling(features: list[str], frame: str = "enu", hs: int = 2) -> Scaling:
    return Scaling(features=features, channels=kin.channels_for(features, frame), frame=frame,
                   feature_mean=[0.0] * len(features), feature_scale=[1.0] * len(features),
                   target_mean=[0.0] * (3 * hs), target_scale=[1.0] * (3 * hs))


def hand_arrays(n: int = 12, steps: np.ndarray | None = None) -> dict[str, np.ndarray]:
    t = np.arange(n, dtype=float)
    pos = np.column_stack([2.0 * t, -1.0 * t, 0.5 * t ** 2])
    vel = np.column_stack([np.full(n, 20.0), np.full(n, -10.0), 10.0 * t])
    return {"pos": pos, "vel": vel, "yaw": 0.3 * t - 1.0,
            "steps": np.zeros((n, 0), np.float32) if steps is None else steps}


def test_gather_inputs_puts_relative_position_zero_at_the_last_step():
    features = ["ve", "rel_e", "rel_n", "rel_u"]
    steps = np.random.default_rng(0).normal(size=(12, 1)).astype(np.float32)
    a = hand_arrays(steps=steps)
    x = gather_inputs(a, np.array([4, 9]), 4, identity_scaling(features))
    assert x.shape == (2, 4, 4)
    assert x.dtype == np.float32
    np.testing.assert_array_equal(x[:, -1, 1:], 0.0)
    # One step before the end, rel = pos[end - 1] - pos[end].
    np.testing.assert_allclose(x[1, -2, 1:], a["pos"][8] - a["pos"][9])
    np.testing.assert_allclose(x[1, :, 0], steps[6:10, 0])


def test_gather_inputs_returns_features_in_the_configured_order():
    features = ["vu", "rel_n", "height", "rel_e", "ve", "rel_u"]
    n = 12
    # Step columns in channels_for order: vu, height, ve.
    assert kin.channels_for(features, "enu") == ["vu", "height", "ve"]
    steps = np.column_stack([np.full(n, 1.0), np.full(n, 2.0), np.full(n, 3.0)]).astype(
        np.float32)
    a = hand_arrays(steps=steps)
    x = gather_inputs(a, np.array([5]), 3, identity_scaling(features))
    window = a["pos"][3:6] - a["pos"][5]
    np.testing.assert_allclose(x[0, :, 0], 1.0)
    np.testing.assert_allclose(x[0, :, 1], window[:, 1])
    np.testing.assert_allclose(x[0, :, 2], 2.0)
    np.testing.assert_allclose(x[0, :, 3], window[:, 0])
    np.testing.assert_allclose(x[0, :, 4], 3.0)
    np.testing.assert_allclose(x[0, :, 5], window[:, 2])


def test_gather_inputs_turns_positions_into_the_heading_frame_and_scales():
    features = ["rel_x", "rel_y", "rel_z", "yaw_rel_cos"]
    a = hand_arrays(steps=(0.3 * np.arange(12) - 1.0)[:, None].astype(np.float32))
    scaling = Scaling(features=features, channels=kin.channels_for(features, "heading"),
                      frame="heading", feature_mean=[1.0, -2.0, 0.5, 0.25],
                      feature_scale=[2.0, 4.0, 8.0, 0.5], target_mean=[], target_scale=[])
    assert scaling.channels == ["yaw"]
    x = gather_inputs(a, np.array([6]), 2, scaling)
    rel = kin.to_heading((a["pos"][5] - a["pos"][6])[None], a["yaw"][[6]])[0]
    want = (np.r_[rel, np.cos(-0.3)] - [1.0, -2.0, 0.5, 0.25]) / [2.0, 4.0, 8.0, 0.5]
    np.testing.assert_allclose(x[0, 0], want, rtol=1e-5)
    # at t: positions relative to t are zero, the yaw relative to t too
    np.testing.assert_allclose(x[0, 1], ([0.0, 0.0, 0.0, 1.0] - np.array([1.0, -2.0, 0.5, 0.25]))
                               / [2.0, 4.0, 8.0, 0.5], rtol=1e-6)


def test_future_targets_displacement_is_relative_to_the_last_input():
    a = hand_arrays()
    y = future_targets(a, np.array([3, 7]), 2, HZ, "displacement", "enu")
    assert y.shape == (2, 2, 3)
    np.testing.assert_allclose(y[0], a["pos"][[4, 5]] - a["pos"][3])
    np.testing.assert_allclose(y[1], a["pos"][[8, 9]] - a["pos"][7])


def test_future_targets_in_the_heading_frame_turn_by_the_yaw_at_t():
    a = hand_arrays()
    y = future_targets(a, np.array([3, 7]), 2, HZ, "displacement", "heading")
    for i, end in enumerate((3, 7)):
        want = kin.rotate_xy((a["pos"][[end + 1, end + 2]] - a["pos"][end])[None],
                             -a["yaw"][[end]])[0]
        np.testing.assert_allclose(y[i], want)
    assert np.abs(y - future_targets(a, np.array([3, 7]), 2, HZ, "displacement", "enu")).max() > 0.1


def test_future_targets_absolute_is_the_enu_position():
    a = hand_arrays()
    y = future_targets(a, np.array([3, 7]), 2, HZ, "absolute", "enu")
    np.testing.assert_allclose(y[1], a["pos"][[8, 9]])
    with pytest.raises(ValueError, match="frame=enu"):
        future_targets(a, np.array([3, 7]), 2, HZ, "absolute", "heading")


def test_future_targets_cv_residual_subtracts_constant_velocity():
    a = hand_arrays()
    y = future_targets(a, np.array([3]), 2, HZ, "cv_residual", "enu")
    cv = a["vel"][3] * np.array([[0.1], [0.2]])
    np.testing.assert_allclose(y[0], a["pos"][[4, 5]] - a["pos"][3] - cv)


@pytest.mark.parametrize(("target", "frame"), [(t, f) for t in kin.TARGETS for f in kin.FRAMES
                                               if (t, f) != ("absolute", "heading")])
def test_to_displacement_inverts_future_targets(target, frame):
    a = hand_arrays()
    ends = np.array([2, 5, 8])
    y = future_targets(a, ends, 3, HZ, target, frame)
    np.testing.assert_allclose(to_displacement(y, a, ends, HZ, target, frame),
                               future_targets(a, ends, 3, HZ, "displacement", "enu"), atol=1e-12)


def test_future_targets_rejects_an_unknown_target():
    with pytest.raises(ValueError, match=r"windows\.target"):
        future_targets(hand_arrays(), np.array([3]), 2, HZ, "velocity", "enu")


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
