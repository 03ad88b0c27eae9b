"""Resampling raw flights onto the 10 Hz grid in local ENU metres."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pymap3d
import pytest
from scipy.spatial.transform import Rotation

from mlfst.data.prepare import (
    began_in_air,
    mark_airborne,
    prepare_checked,
    prepare_flight,
    prepare_folder,
    run,
    segment_bounds,
    uniform_grid,
)
from mlfst.data.schema import FLIGHT_COLUMNS, DataError
from mlfst.data.validate import FlightRules
from mlfst.kinematics import rotate_body_to_enu, sign_continuous
from synthetic import ORIGIN, make_flight, write_dataset


def still_flight(seconds: float = 10.0, dt: float = 0.1) -> pd.DataFrame:
    """A valid flight table resting at ORIGIN, level, facing north, motors on."""
    t = np.round(np.arange(0.0, seconds + 1e-9, dt), 2)
    df = pd.DataFrame(0.0, index=range(len(t)), columns=list(FLIGHT_COLUMNS))
    df["time"] = t
    df["position_y"], df["position_x"], df["position_z"] = ORIGIN
    df["orientation_w"] = 1.0
    df["battery_current"] = 20.0
    return df


# uniform_grid and segment_bounds


def test_uniform_grid_covers_the_interval_on_multiples_of_the_step():
    grid = uniform_grid(0.0, 1.0, 10.0)
    np.testing.assert_array_equal(grid, np.arange(11) / 10.0)


def test_uniform_grid_starts_and_ends_inside_the_interval():
    grid = uniform_grid(0.05, 0.95, 10.0)
    assert grid[0] == pytest.approx(0.1)
    assert grid[-1] == pytest.approx(0.9)
    assert len(grid) == 9


def test_uniform_grid_keeps_end_points_despite_float_rounding():
    # 0.1 + 0.2 is 0.30000000000000004: the step at 0.3 must not be lost.
    grid = uniform_grid(0.1 + 0.2, 0.7, 10.0)
    assert len(grid) == 5
    assert grid[0] == pytest.approx(0.3)


def test_segment_bounds_splits_only_at_gaps_longer_than_max_gap():
    t = np.array([0.0, 0.1, 0.3, 1.3, 1.4, 3.0, 3.1])
    # 0.3 -> 1.3 is exactly 1.0 s (kept together); 1.4 -> 3.0 is 1.6 s (cut).
    assert segment_bounds(t, 1.0) == [(0, 5), (5, 7)]


def test_segment_bounds_without_gaps_is_one_segment():
    assert segment_bounds(np.arange(0.0, 5.0, 0.2), 1.0) == [(0, 25)]


def test_flight_with_a_gap_gives_two_segments_and_no_step_inside_the_gap(cfg):
    df, _ = make_flight(seed=2, gap_at_s=40.0, gap_s=2.5)
    t = df["time"].to_numpy()
    before, after = t[t <= 40.0].max(), t[t >= 42.5].min()
    steps = prepare_flight(df, 7, cfg["data"])
    assert sorted(steps["segment"].unique()) == [0, 1]
    inside = (steps["t"] > before + 1e-9) & (steps["t"] < after - 1e-9)
    assert not inside.any()
    first, second = (steps[steps["segment"] == s]["t"] for s in (0, 1))
    assert first.max() <= before + 1e-9
    assert second.min() >= after - 1e-9
    assert (steps["flight"] == 7).all()


def test_segment_shorter_than_min_segment_is_dropped(cfg):
    df = still_flight(seconds=20.0)
    # Remove 2 s to leave a 3 s tail after the gap: too short for min_segment_s = 6.
    df = df[(df["time"] <= 15.0) | (df["time"] >= 17.0)].reset_index(drop=True)
    steps = prepare_flight(df, 1, cfg["data"])
    assert steps["segment"].unique().tolist() == [0]
    assert steps["t"].max() == pytest.approx(15.0)


def test_grid_is_uniform_10hz_within_each_segment(cfg):
    df, _ = make_flight(seed=5)
    steps = prepare_flight(df, 1, cfg["data"])
    np.testing.assert_allclose(np.diff(steps["t"].to_numpy()), 0.1, atol=1e-9)


# ENU positions


def test_first_fix_is_the_enu_origin(cfg):
    df = still_flight()
    lat, lon, alt = pymap3d.enu2geodetic(30.0, -20.0, 5.0, *ORIGIN)
    df.loc[1:, ["position_y", "position_x", "position_z"]] = (lat, lon, alt)
    steps = prepare_flight(df, 1, cfg["data"])
    first = steps.iloc[0]
    assert first["t"] == 0.0
    assert (first["e"], first["n"], first["u"]) == pytest.approx((0.0, 0.0, 0.0), abs=1e-9)
    assert first["height"] == first["u"]


def test_point_100m_north_is_n_100(cfg):
    df = still_flight()
    lat, lon, alt = pymap3d.enu2geodetic(0.0, 100.0, 0.0, *ORIGIN)
    df.loc[1:, ["position_y", "position_x", "position_z"]] = (lat, lon, alt)
    steps = prepare_flight(df, 1, cfg["data"])
    last = steps.iloc[-1]
    assert last["n"] == pytest.approx(100.0, abs=1e-3)
    assert last["e"] == pytest.approx(0.0, abs=1e-3)
    assert last["u"] == pytest.approx(0.0, abs=1e-3)


# Velocities in ENU

YAW_90 = Rotation.from_euler("z", 90, degrees=True).as_quat()


def test_body_y_with_zero_yaw_points_north():
    v = rotate_body_to_enu(np.array([[0.0, 0.0, 0.0, 1.0]]), np.array([[0.0, 5.0, 0.0]]))
    np.testing.assert_allclose(v, [[0.0, 5.0, 0.0]], atol=1e-12)


def test_body_y_with_yaw_90_degrees_points_west():
    # Yaw +90 degrees turns the nose (body +y) counter-clockwise seen from above: north to west.
    v = rotate_body_to_enu(YAW_90[None, :], np.array([[0.0, 5.0, 0.0]]))
    np.testing.assert_allclose(v, [[-5.0, 0.0, 0.0]], atol=1e-12)


def test_body_up_stays_up_under_yaw():
    v = rotate_body_to_enu(YAW_90[None, :], np.array([[0.0, 0.0, 2.0]]))
    np.testing.assert_allclose(v, [[0.0, 0.0, 2.0]], atol=1e-12)


@pytest.mark.parametrize("axis", ["e", "n", "u"])
def test_enu_velocity_matches_the_derivative_of_position(cfg, axis):
    df, _ = make_flight(seed=4, speed=8.0)
    steps = prepare_flight(df, 1, cfg["data"])
    v = steps["v" + axis].to_numpy()
    fd = np.gradient(steps[axis].to_numpy(), steps["t"].to_numpy())
    assert np.corrcoef(v, fd)[0, 1] > 0.95
    # The same scale too, not only the same shape.
    assert np.abs(v).max() == pytest.approx(np.abs(fd).max(), rel=0.15)


# Quaternion signs


def test_sign_continuous_removes_sign_flips_and_keeps_the_rotations():
    rng = np.random.default_rng(0)
    yaw = np.cumsum(rng.normal(0.0, 0.05, 300))
    q = Rotation.from_euler("z", yaw[:, None]).as_quat()
    flipped = q * np.where(rng.random(len(q)) < 0.2, -1.0, 1.0)[:, None]
    assert (np.einsum("ij,ij->i", flipped[1:], flipped[:-1]) < 0).any()
    out = sign_continuous(flipped)
    assert (np.einsum("ij,ij->i", out[1:], out[:-1]) > 0).all()
    np.testing.assert_array_equal(out[0], flipped[0])
    np.testing.assert_allclose(Rotation.from_quat(out).as_matrix(),
                               Rotation.from_quat(flipped).as_matrix(), atol=1e-12)


def test_sign_continuous_does_not_modify_its_input():
    q = np.array([[0.0, 0.0, 0.0, 1.0], [0.0, 0.0, 0.0, -1.0]])
    sign_continuous(q)
    assert q[1, 3] == -1.0


# Airborne flag


AIRBORNE = {"min_current_a": 10.0, "min_height_m": 0.5, "smooth_s": 1.0}


def test_airborne_needs_both_current_and_height():
    current = np.r_[np.zeros(20), np.full(60, 20.0), np.zeros(20)]
    height = np.r_[np.zeros(30), np.full(60, 10.0), np.zeros(10)]
    air = mark_airborne(current, height, AIRBORNE, 10.0)
    np.testing.assert_array_equal(air, (current >= 10.0) & (height >= 0.5))
    assert air[30:80].all()
    assert not air[:30].any()
    assert not air[80:].any()


def test_airborne_flickers_shorter_than_smooth_s_are_removed():
    current = np.full(100, 20.0)
    height = np.full(100, 10.0)
    current[50:53] = 0.0          # a 0.3 s dip in the current
    height[10:12] = 0.0           # a 0.2 s dip in GPS height
    assert mark_airborne(current, height, AIRBORNE, 10.0).all()
    height[60:80] = 0.0           # a real 2 s landing stays
    air = mark_airborne(current, height, AIRBORNE, 10.0)
    assert not air[60:80].any()
    assert air[:60].all()


def climbing_flight(current_a: np.ndarray | float) -> pd.DataFrame:
    """A still flight that climbs 2 m from its 5th second, drawing `current_a`."""
    df = still_flight(seconds=20.0)
    up = np.clip(df["time"].to_numpy() - 5.0, 0.0, 2.0)
    lat, lon, alt = pymap3d.enu2geodetic(0.0, 0.0, up, *ORIGIN)
    df["position_y"], df["position_x"], df["position_z"] = lat, lon, alt
    df["battery_current"] = current_a
    return df


@pytest.mark.parametrize("current_a", [0.0, -1.0, 20.0])
def test_a_current_that_never_changes_cannot_tell_lift_so_the_height_does(cfg, current_a):
    # no battery monitor (0 A), a simulator's constant reading (PX4 SITL: -1 A) and a constant
    # lifting current alike: airborne from 0.5 m up
    steps = prepare_flight(climbing_flight(current_a), 1, cfg["data"])
    air, height = steps["airborne"].to_numpy(bool), steps["height"].to_numpy()
    assert air.any() and not air[height < 0.3].any() and air[height > 0.7].all()


def test_a_current_that_changes_below_the_lifting_level_says_on_the_ground(cfg):
    df = climbing_flight(0.0)
    df["battery_current"] = np.where(df["time"] >= 5.0, 8.0, 2.0)   # under min_current_a
    assert not prepare_flight(df, 1, cfg["data"])["airborne"].any()
    df["battery_current"] = np.where(df["time"] >= 5.0, 18.0, 2.0)  # a hover's current
    assert prepare_flight(df, 1, cfg["data"])["airborne"].any()


def flight_with_height(up_m: np.ndarray, current_a: np.ndarray) -> pd.DataFrame:
    """A still flight (`still_flight`, 10 Hz) whose altitude is `up_m` above its first fix."""
    df = still_flight(seconds=(len(up_m) - 1) / 10.0)
    lat, lon, alt = pymap3d.enu2geodetic(0.0, 0.0, up_m, *ORIGIN)
    df["position_y"], df["position_x"], df["position_z"] = lat, lon, alt
    df["battery_current"] = current_a
    return df


def test_a_log_that_began_in_the_air_is_airborne_where_its_current_lifts(cfg):
    # a hover log: lifting current from its first row, its GPS altitude drifting 3 m below the
    # first fix over a minute, then 10 s on the ground with the motors off
    up = np.r_[np.linspace(0.0, -3.0, 600), np.full(100, -3.0)]
    current = np.r_[np.full(600, 18.0), np.full(100, 0.5)]
    df = flight_with_height(up, current)
    assert began_in_air(current, up, cfg["data"]["airborne"])
    air = prepare_flight(df, 1, cfg["data"])["airborne"].to_numpy(bool)
    assert air[:595].all() and not air[606:].any()
    # the rule of a log that starts on the ground would call the whole hover landed
    assert not mark_airborne(current, up, cfg["data"]["airborne"], 10.0).any()


def test_a_log_that_starts_at_its_lift_off_keeps_the_height_rule(cfg):
    # as two R1 flights start: 33 A at the first row, climbing away from the first fix
    up = np.minimum(np.arange(300) / 10.0 * 3.0, 20.0)
    current = np.full(300, 33.0)
    assert not began_in_air(current, up, cfg["data"]["airborne"])
    steps = prepare_flight(flight_with_height(up, current), 1, cfg["data"])
    air, height = steps["airborne"].to_numpy(bool), steps["height"].to_numpy()
    assert not air[height < 0.3].any() and air[height > 0.7].all()
    # nor does a first row without lifting current, whatever the altitude does later
    current[:5] = 2.0
    assert not began_in_air(current, -up, cfg["data"]["airborne"])


# prepare_folder


def test_prepare_folder_keeps_only_the_selected_route(cfg, synthetic_raw):
    # Flight 5 is an A1 ground test with no GPS fix: reading it would fail.
    steps, dropped = prepare_folder(synthetic_raw, cfg["data"], routes=["R1"], progress=False)
    assert sorted(steps["flight"].unique()) == [1, 2, 3, 4]
    assert dropped == []
    params = pd.read_csv(synthetic_raw / "parameters.csv").set_index("flight")
    for f, part in steps.groupby("flight"):
        assert (part["speed"] == params.loc[f, "speed"]).all()


def test_prepare_folder_raises_when_no_flight_is_on_the_route(cfg, synthetic_raw):
    with pytest.raises(DataError) as info:
        prepare_folder(synthetic_raw, cfg["data"], routes=["R9"], progress=False)
    assert "parameters.csv" in str(info.value)
    assert info.value.column == "route"
    assert "R9" in str(info.value)


def test_prepare_folder_raises_when_a_listed_flight_file_is_missing(cfg, synthetic_raw):
    (synthetic_raw / "flights" / "3.csv").unlink()
    cfg["data"]["on_bad_flight"] = "error"
    with pytest.raises(DataError) as info:
        prepare_folder(synthetic_raw, cfg["data"], routes=["R1"], progress=False)
    assert info.value.file.endswith("3.csv")
    assert "missing" in str(info.value) and "on_bad_flight is error" in str(info.value)


# bad flights under data.on_bad_flight


def quality_of(report: Path) -> dict:
    return json.loads(report.read_text())


def corrupt_cell(path: Path, line: int, column: str, value: str) -> None:
    df = pd.read_csv(path, dtype=str)
    df.loc[line - 2, column] = value
    df.to_csv(path, index=False)


def test_skip_records_a_bad_flight_and_uses_the_others(cfg, synthetic_raw, tmp_path):
    corrupt_cell(synthetic_raw / "flights" / "2.csv", 9, "battery_current", "??")
    report = tmp_path / "data_quality.json"
    result = prepare_checked(synthetic_raw, cfg["data"], routes=["R1"], progress=False,
                             report=report)
    assert sorted(result.steps["flight"].unique()) == [1, 3, 4]
    q = quality_of(report)
    assert (q["flights_selected"], q["flights_used"], q["flights_skipped"]) == (4, 3, 1)
    (skipped,) = q["skipped"]
    assert skipped["flight"] == 2 and skipped["file"].endswith("flights/2.csv")
    assert skipped["reason"] == ("row 9, column 'battery_current': '??' is not a number: "
                                 "expected a finite number")
    assert q["not_selected"] == [5] and q["error"] is None
    assert result.dropped == [{"flight": 2, "file": skipped["file"], "reason": skipped["reason"]}]


def test_error_policy_names_file_row_and_column(cfg, synthetic_raw):
    corrupt_cell(synthetic_raw / "flights" / "2.csv", 9, "battery_current", "??")
    cfg["data"]["on_bad_flight"] = "error"
    with pytest.raises(DataError) as info:
        prepare_folder(synthetic_raw, cfg["data"], routes=["R1"], progress=False)
    err = info.value
    assert err.file.endswith("2.csv") and (err.row, err.column) == (9, "battery_current")
    assert "expected a finite number" in str(err)


def test_unknown_policy_is_refused(cfg, synthetic_raw):
    cfg["data"]["on_bad_flight"] = "ignore"
    with pytest.raises(ValueError, match="on_bad_flight is 'ignore': expected one of skip, error"):
        prepare_folder(synthetic_raw, cfg["data"], routes=["R1"], progress=False)


def test_a_duplicated_parameters_row_skips_that_flight_only(cfg, synthetic_raw, tmp_path):
    params = pd.read_csv(synthetic_raw / "parameters.csv")
    pd.concat([params, params.iloc[[2]]]).to_csv(synthetic_raw / "parameters.csv", index=False)
    result = prepare_checked(synthetic_raw, cfg["data"], routes=["R1"], progress=False)
    assert sorted(result.steps["flight"].unique()) == [1, 2, 4]
    (d,) = result.dropped
    assert d["flight"] == 3 and "flight 3 is listed twice" in d["reason"]
    assert d["file"].endswith("parameters.csv")
    cfg["data"]["on_bad_flight"] = "error"
    with pytest.raises(DataError, match="flight 3 is listed twice") as info:
        prepare_folder(synthetic_raw, cfg["data"], routes=["R1"], progress=False)
    assert (info.value.row, info.value.column) == (7, "flight")


def test_a_csv_without_a_parameters_row_is_skipped(cfg, synthetic_raw):
    params = pd.read_csv(synthetic_raw / "parameters.csv")
    params[params["flight"] != 4].to_csv(synthetic_raw / "parameters.csv", index=False)
    result = prepare_checked(synthetic_raw, cfg["data"], routes=["R1"], progress=False)
    assert sorted(result.steps["flight"].unique()) == [1, 2, 3]
    assert "flight 4 is not in parameters.csv" in result.dropped[0]["reason"]


def test_a_listed_flight_without_its_csv_is_skipped(cfg, synthetic_raw):
    (synthetic_raw / "flights" / "3.csv").unlink()
    result = prepare_checked(synthetic_raw, cfg["data"], routes=["R1"], progress=False)
    assert sorted(result.steps["flight"].unique()) == [1, 2, 4]
    assert "but the file is missing" in result.dropped[0]["reason"]


def test_a_flight_shorter_than_one_window_plus_horizon_is_skipped(cfg, synthetic_raw):
    df = pd.read_csv(synthetic_raw / "flights" / "4.csv")
    df[df["time"] <= 4.0].to_csv(synthetic_raw / "flights" / "4.csv", index=False)
    rules = FlightRules.from_config(cfg)
    assert rules.min_steps == cfg["windows"]["ws"] + cfg["windows"]["hs"]
    result = prepare_checked(synthetic_raw, cfg["data"], routes=["R1"], rules=rules,
                             progress=False)
    assert sorted(result.steps["flight"].unique()) == [1, 2, 3]
    reason = result.dropped[0]["reason"]
    assert "too short" in reason and "windows.ws + windows.hs = 60 steps" in reason


def test_gaps_are_recorded_as_warnings_and_the_flight_is_used(cfg, tmp_path):
    raw = write_dataset(tmp_path / "raw", n_flights=2, gap_flight=2)
    result = prepare_checked(raw, cfg["data"], routes=["R1"], progress=False)
    assert sorted(result.steps["flight"].unique()) == [1, 2]
    (w,) = result.quality.warnings
    assert w["file"].endswith("2.csv") and w["column"] == "time" and "gap of" in w["problem"]


def test_no_flight_left_stops_with_an_error_and_a_record(cfg, synthetic_raw, tmp_path):
    for f in (1, 2, 3, 4):
        corrupt_cell(synthetic_raw / "flights" / f"{f}.csv", 5, "time", "x")
    report = tmp_path / "data_quality.json"
    with pytest.raises(DataError, match="no usable flight left: all 4 selected flight"):
        prepare_checked(synthetic_raw, cfg["data"], routes=["R1"], progress=False, report=report)
    q = quality_of(report)
    assert q["flights_skipped"] == 4 and "no usable flight left" in q["error"]


def test_stage_writes_the_quality_report(cfg, synthetic_raw, tmp_path, monkeypatch):
    from mlfst.paths import repo_root

    corrupt_cell(synthetic_raw / "flights" / "1.csv", 3, "position_y", "inf")
    cfg["data"]["raw_dir"] = str(synthetic_raw)
    monkeypatch.setenv("MLFST_ROOT", str(tmp_path))
    repo_root.cache_clear()
    try:
        summary = run(cfg)
    finally:
        monkeypatch.delenv("MLFST_ROOT")
        repo_root.cache_clear()
    assert summary["flights"] == 3 and summary["skipped_flights"] == 1
    q = quality_of(tmp_path / "reports" / "data_quality.json")
    assert q["skipped"][0]["file"] == "raw/flights/1.csv"  # relative to the project root
    assert "row 3, column 'position_y': 'inf' is infinite" in q["skipped"][0]["reason"]
    assert json.loads((tmp_path / "reports" / "prepare.json").read_text())["dropped"] == \
        [{"flight": 1, "file": "raw/flights/1.csv", "reason": q["skipped"][0]["reason"]}]
