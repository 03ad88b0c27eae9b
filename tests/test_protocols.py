"""The generalisation protocols' streams on synthetic flights, where each answer is known, and
the turned flight as an invariance of the default model (no longer a protocol)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import torch

from mlfst import kinematics as kin
from mlfst.data import streams
from mlfst.data.labels import LABEL_COLUMNS, label_steps
from mlfst.data.prepare import prepare_folder
from mlfst.data.windows import build_windows, flight_windows, future_displacement
from mlfst.evaluation.protocols.leave_out import leave_value_out, parse_held
from mlfst.model.module import MLFSTModule
from mlfst.model.predict import forecast_windows

HZ = 10.0


@pytest.fixture
def labelled(synthetic_raw, cfg) -> pd.DataFrame:
    steps, _ = prepare_folder(synthetic_raw, cfg["data"], routes=["R1"], progress=False)
    return label_steps(steps, HZ, cfg["labels"])


def _one(steps: pd.DataFrame, flight: int) -> pd.DataFrame:
    return steps[steps["flight"] == flight].sort_values(["segment", "t"]).reset_index(drop=True)


# Joined mid-air


def test_a_joined_stream_starts_airborne_at_height_zero_and_drifts_as_drawn(labelled):
    joined, done = streams.joined_midair(labelled, seed=3, drift_m=(3.0, 7.0), min_left_s=20.0)
    assert [d["flight"] for d in done] == sorted(labelled["flight"].unique())
    for d in done:
        new, old = _one(joined, d["flight"]), _one(labelled, d["flight"])
        start = int(np.flatnonzero(np.isclose(old["t"], new["t"].iloc[0]))[0])
        assert new["airborne"].iloc[0] and old["height"].iloc[start] > 0.4
        assert new["height"].iloc[0] == pytest.approx(0.0, abs=1e-9)
        assert 3.0 <= abs(d["drift_m"]) <= 7.0
        # the height is the old one less its value at the join, plus a ramp to the drift
        rest = old.iloc[start:].reset_index(drop=True)
        ramp = new["height"] - (rest["height"] - rest["height"].iloc[0])
        assert ramp.iloc[-1] == pytest.approx(d["drift_m"], abs=0.01)
        assert np.all(np.diff(ramp) * np.sign(d["drift_m"]) >= -1e-9)
        # what happened is unchanged: velocities, labels, the horizontal motion
        np.testing.assert_allclose(new[["ve", "vn", "vu"]], rest[["ve", "vn", "vu"]])
        pd.testing.assert_frame_equal(new[LABEL_COLUMNS], rest[LABEL_COLUMNS])
        np.testing.assert_allclose(np.diff(new["e"]), np.diff(rest["e"]), atol=1e-9)
        assert new["e"].iloc[0] == pytest.approx(0.0) and new["n"].iloc[0] == pytest.approx(0.0)


def test_a_joined_stream_is_seeded(labelled):
    a, da = streams.joined_midair(labelled, seed=3)
    b, db = streams.joined_midair(labelled, seed=3)
    pd.testing.assert_frame_equal(a, b)
    assert da == db
    assert streams.joined_midair(labelled, seed=4)[1] != da


# Hover hold


def test_a_held_hover_stays_put_for_minutes_and_starts_at_height_zero(labelled):
    held, done = streams.hover_hold(labelled, seed=1, hz=HZ, hold_s=60.0, min_stretch_s=1.0,
                                    drift_m=(2.0, 2.0))
    assert done, "the synthetic flights hover after their climb and between legs"
    for d in done:
        s = _one(held, d["flight"])
        assert len(s) == 600 and s["segment"].nunique() == 1
        np.testing.assert_allclose(np.diff(s["t"]), 1 / HZ, atol=1e-9)
        assert s["airborne"].all() and (s[LABEL_COLUMNS[0]] == 1).all()
        assert (s[LABEL_COLUMNS[1:]] == 0).all().all()
        # a hold: the horizontal position never leaves a small box, the yaw is continuous
        assert np.ptp(s["e"]) < 1.0 and np.ptp(s["n"]) < 1.0
        assert np.abs(np.diff(s["yaw"])).max() < 0.1
        # in the air from the first step: height 0 there, the drift down after
        assert s["height"].iloc[0] == pytest.approx(0.0, abs=1e-9)
        assert s["height"].iloc[-1] == pytest.approx(-2.0, abs=0.3)
    # the known answer: the future is a hold, so the truth barely moves and constant velocity
    # errs by no more than the logged velocity's wander
    arrays = flight_windows(held, sorted(held["flight"].unique()), ["yaw"], 30, 30)
    true = future_displacement(arrays, arrays["ends"], 30)
    cv = kin.constant_velocity(np.asarray(arrays["vel"][arrays["ends"]], np.float64), 30, HZ)
    assert np.linalg.norm(true[:, -1, :2], axis=-1).mean() < 0.3
    assert np.linalg.norm((cv - true)[:, -1], axis=-1).mean() < 0.5


def _a_hover_stretch(labelled: pd.DataFrame) -> pd.DataFrame:
    for _, g in labelled.groupby("flight"):
        g = g.sort_values(["segment", "t"]).reset_index(drop=True)
        runs = [r for r in streams.hover_stretches(g) if r[1] - r[0] >= 15]
        if runs:
            return g.iloc[runs[0][0]:runs[0][1]]
    raise AssertionError("the synthetic flights hover after their climb and between legs")


def test_a_held_hover_is_not_its_stretch_repeated_and_its_steps_are_the_stretchs(labelled):
    stretch = _a_hover_stretch(labelled)
    rows = len(stretch)
    # a hover's wander: the synthetic flights hold still, so give the stretch some
    phase = np.linspace(0.0, 3.0 * np.pi, rows)
    stretch = stretch.assign(e=stretch["e"] + 0.2 * np.sin(phase),
                             n=stretch["n"] + 0.1 * np.cos(phase))
    out = streams.held(stretch, 600, HZ, np.random.default_rng(0))
    again = streams.held(stretch, 600, HZ, np.random.default_rng(0))
    pd.testing.assert_frame_equal(out, again)
    assert len(out) == 600 and out["segment"].nunique() == 1
    pos = out[["e", "n", "u"]].to_numpy(np.float64)
    # looping the stretch made the position one period on exactly the position now, which no
    # real hover does; a block bootstrap does so nowhere but by chance
    same = np.linalg.norm(pos[rows:] - pos[:-rows], axis=1) < 1e-9
    assert same.mean() < 0.1
    # every step is one of the stretch's own (net drift out, turned: the same length), seams
    # included, so position and yaw are continuous
    src = stretch[["e", "n", "u"]].to_numpy(np.float64)
    flat = src - src[0] - np.arange(rows)[:, None] / (rows - 1) * (src[-1] - src[0])
    longest = np.linalg.norm(np.diff(flat, axis=0), axis=1).max()
    assert np.linalg.norm(np.diff(pos, axis=0), axis=1).max() <= longest + 1e-9
    assert np.abs(np.diff(out["yaw"])).max() <= np.abs(np.diff(stretch["yaw"])).max() + 1e-9


def test_a_flight_without_an_airborne_hover_has_no_hover_stream(labelled):
    flat = labelled.assign(**{LABEL_COLUMNS[0]: 0})
    with pytest.raises(ValueError, match="no flight has an airborne hover"):
        streams.hover_hold(flat, seed=0, hz=HZ)


# Another pack


def test_another_pack_scales_and_offsets_the_battery_and_nothing_else(labelled):
    packed, done = streams.another_pack(labelled, seed=5)
    for d in done:
        new, old = _one(packed, d["flight"]), _one(labelled, d["flight"])
        np.testing.assert_allclose(new["battery_current"],
                                   old["battery_current"] * d["current_scale"]
                                   + d["current_offset_a"], atol=0.01)
        np.testing.assert_allclose(new["battery_voltage"], old["battery_voltage"] * d["cells"] / 6)
        assert d["cells"] != 6 and 0.5 <= d["current_scale"] <= 2.0
        rest = [c for c in old.columns if not c.startswith("battery_")]
        pd.testing.assert_frame_equal(new[rest], old[rest])


# A low take-off


def test_a_low_take_off_levels_off_near_its_cut_and_keeps_the_real_motion(labelled):
    """Synthetic take-offs climb at 2 m/s to 25 m or more, hover 3 s, turn and fly off: cut at
    1 to 5 m, the stream goes on with the top of the climb (its last 6 m) moved down, so it
    levels off about 6 m above its cut, and ends 3 s after the drone flies off."""
    low, done = streams.low_takeoff(labelled, seed=2, cut_m=(1.0, 5.0), after_s=3.0,
                                    depart_mps=1.0)
    assert [d["flight"] for d in done] == sorted(labelled["flight"].unique())
    for d in done:
        new, old = _one(low, d["flight"]), _one(labelled, d["flight"])
        np.testing.assert_allclose(np.diff(new["t"]), 0.1, atol=1e-6)  # one clock through it
        ground = old["height"].iloc[0]
        assert 1.0 <= d["cut_m"] <= 5.0 and d["climb_mps"] == pytest.approx(2.0, abs=0.05)
        seam = int(np.flatnonzero(new["height"].to_numpy() - ground >= d["cut_m"] - 1e-9)[0])
        # the take-off up to the cut is the flight's own, row for row
        shared = [c for c in new.columns if c in old.columns]
        pd.testing.assert_frame_equal(new[shared].iloc[:seam + 1], old[shared].iloc[:seam + 1])
        # then it levels off about 6 m higher (the top's last 6 m, entered a step below),
        # never climbing on to cruise
        top = new["height"].max() - ground
        assert d["cut_m"] + 5.5 <= top <= d["cut_m"] + 7.0
        assert d["top_m"] >= 24.0 and d["left_out_m"] == pytest.approx(d["top_m"] - top, abs=0.5)
        # continuous: no step longer than the flight's own, no turn at the seam
        steps = np.linalg.norm(np.diff(new[["e", "n", "u"]].to_numpy(), axis=0), axis=1)
        real = np.linalg.norm(np.diff(old[["e", "n", "u"]].to_numpy(), axis=0), axis=1)
        assert steps.max() <= real.max() + 1e-9
        assert abs(new["yaw"].iloc[seam + 1] - new["yaw"].iloc[seam]) < 0.05
        # and it ends 3 s after the drone first flies off
        speed = np.hypot(new["ve"], new["vn"]).to_numpy()
        gone = int(np.flatnonzero(speed >= 1.0)[0])
        assert new["t"].iloc[-1] - new["t"].iloc[gone] == pytest.approx(3.0, abs=0.11)
        # what the drone was doing stays that of the real rows it comes from
        assert set(map(tuple, new[LABEL_COLUMNS].to_numpy())) <= set(
            map(tuple, old[LABEL_COLUMNS].to_numpy()))


def test_a_low_take_off_is_seeded_and_needs_a_climb(labelled):
    a, da = streams.low_takeoff(labelled, seed=2)
    b, db = streams.low_takeoff(labelled, seed=2)
    pd.testing.assert_frame_equal(a, b)
    assert da == db and streams.low_takeoff(labelled, seed=3)[1] != da
    grounded = labelled.assign(**{"state_ASCEND": 0})
    with pytest.raises(ValueError, match="no flight has a take-off climb"):
        streams.low_takeoff(grounded, seed=0)


# Leave one value out


def test_leaving_a_value_out_puts_every_flight_with_it_in_test_and_none_elsewhere():
    plans = pd.DataFrame({"flight": range(20), "altitude": [25, 50, 75, 100] * 5,
                          "date": ["2019-05-06", "2019-06-11"] * 10})
    splits = leave_value_out(plans, "altitude", "100", {"train": 0.7, "val": 0.15, "test": 0.15},
                             seed=0)
    assert splits["test"] == [3, 7, 11, 15, 19]
    assert sorted(splits["train"] + splits["val"] + splits["test"]) == list(range(20))
    assert len(splits["val"]) == 3  # 15 % of the 15 others, of train + val
    by_date = leave_value_out(plans, *parse_held("date=2019-06-11"),
                              {"train": 0.7, "val": 0.15, "test": 0.15}, seed=0)
    assert by_date["test"] == list(range(1, 20, 2))
    with pytest.raises(ValueError, match="no flight has altitude = 60"):
        leave_value_out(plans, "altitude", "60", {"train": 0.7, "val": 0.15, "test": 0.15}, 0)
    with pytest.raises(ValueError, match="COLUMN=VALUE"):
        parse_held("height=3")


# The turned flight: an invariance of the default model, not a protocol


def test_turning_a_flight_turns_the_default_models_predictions_and_nothing_else(labelled, cfg):
    cfg["model"].update(hidden=16, layers=1, head_hidden=8, state_hidden=8)
    flights = sorted(labelled["flight"].unique())
    _, scaling = build_windows(labelled, {"train": flights[:2], "val": flights[2:3],
                                                  "test": flights[3:]}, cfg["windows"], HZ)
    torch.manual_seed(0)
    module = MLFSTModule.from_config(cfg, scaling).eval()
    one = labelled[labelled["flight"] == flights[-1]]
    angle = 2.1

    def forecast(steps: pd.DataFrame):
        arrays = flight_windows(steps, [flights[-1]], scaling.channels, scaling_ws(cfg),
                                int(cfg["windows"]["hs"]), stride=7)
        return forecast_windows(module, arrays, arrays["ends"], scaling, progress=False)

    before, after = forecast(one), forecast(kin.turn_flight(one, angle))
    np.testing.assert_allclose(after.probs, before.probs, atol=1e-5)
    np.testing.assert_allclose(after.disp, kin.rotate_xy(before.disp, np.full(len(before.disp),
                                                                             angle)), atol=1e-3)
    # mirrored, the model sees exactly the mirror image of the inputs (`mirror_features`)
    mirrored = flight_windows(kin.turn_flight(one, 0.0, mirror=True), [flights[-1]],
                              scaling.channels, scaling_ws(cfg), int(cfg["windows"]["hs"]),
                              stride=7)
    plain = flight_windows(one, [flights[-1]], scaling.channels, scaling_ws(cfg),
                           int(cfg["windows"]["hs"]), stride=7)
    from mlfst.data.windows import raw_inputs

    x0 = raw_inputs(plain, plain["ends"], scaling_ws(cfg), scaling.channels, scaling.features)
    x1 = raw_inputs(mirrored, mirrored["ends"], scaling_ws(cfg), scaling.channels,
                    scaling.features)
    np.testing.assert_allclose(x1, kin.mirror_features(x0, scaling.features,
                                                       np.ones(len(x0), dtype=bool)), atol=2e-4)


def scaling_ws(cfg) -> int:
    return int(cfg["windows"]["ws"])
