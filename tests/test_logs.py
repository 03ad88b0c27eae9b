"""Autopilot logs as CMU step tables: the frames, the DataFlash and ULog readers, and the doors
that read them (validate, prepare, the folder plan, the model's choice, the monitor's checks).

A CMU flight written as an ArduCopter 3.3 DataFlash log (`tests/dataflash.py`) must read back as
the same steps within the log's units; the public samples in ../shared/datasets/autopilot-samples
(skipped when absent) check the readers on logs real autopilot software wrote.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.spatial.transform import Rotation

from dataflash import COPTER33, DataFlashWriter, copter33_log
from mlfst import choice
from mlfst.data import frames
from mlfst.data.folder import plan_folder
from mlfst.data.logs import log_kind, missing_channels, read_log
from mlfst.data.prepare import prepare_flight
from mlfst.data.schema import FLIGHT_COLUMNS, DataError
from mlfst.data.validate import check_flight, format_report, validate_paths
from mlfst.kinematics import relative_change, rotate_body_to_enu
from mlfst.monitor.checks import RowChecks
from synthetic import make_flight

REPO = Path(__file__).resolve().parents[1]
SAMPLES = REPO.parent / "shared" / "datasets" / "autopilot-samples"
RAW = REPO / "data" / "raw" / "flights"
QUAT = ["orientation_x", "orientation_y", "orientation_z", "orientation_w"]
needs_samples = pytest.mark.skipif(not SAMPLES.is_dir(),
                                   reason="../shared autopilot samples absent")


# --- frames -------------------------------------------------------------------------------------

def test_a_vehicle_nosing_east_is_the_m100_flying_along_body_y_to_the_east() -> None:
    ned = frames.ned_attitude_from_euler(np.zeros(1), np.zeros(1), np.full(1, np.pi / 2))
    q = frames.cmu_quaternion(ned)
    # the CMU body +y (forward) points east, +x (right) south, +z up
    np.testing.assert_allclose(Rotation.from_quat(q).apply([0, 1, 0]), [[1, 0, 0]], atol=1e-12)
    np.testing.assert_allclose(Rotation.from_quat(q).apply([1, 0, 0]), [[0, -1, 0]], atol=1e-12)
    np.testing.assert_allclose(Rotation.from_quat(q).apply([0, 0, 1]), [[0, 0, 1]], atol=1e-12)
    # flying forward at 5 m/s (NED: east): the body velocity is +y, and prepare's rotation
    # gives the ENU velocity east
    vel = frames.cmu_body_velocity(ned, np.array([[0.0, 5.0, 0.0]]))
    np.testing.assert_allclose(vel, [[0, 5, 0]], atol=1e-12)
    np.testing.assert_allclose(rotate_body_to_enu(q, vel), [[5, 0, 0]], atol=1e-12)


def test_pitch_up_and_climb_keep_their_sense() -> None:
    # nose up 10 degrees (FRD pitch > 0) while climbing at 2 m/s (NED down -2)
    ned = frames.ned_attitude_from_euler(np.zeros(1), np.full(1, np.deg2rad(10)), np.zeros(1))
    q = frames.cmu_quaternion(ned)
    nose = Rotation.from_quat(q).apply([0, 1, 0])[0]
    assert nose[1] > 0.98 and nose[2] == pytest.approx(np.sin(np.deg2rad(10)))
    v_enu = rotate_body_to_enu(q, frames.cmu_body_velocity(ned, np.array([[0.0, 0, -2.0]])))
    np.testing.assert_allclose(v_enu, [[0, 0, 2.0]], atol=1e-12)


def test_attitude_and_velocity_round_trip() -> None:
    rng = np.random.default_rng(0)
    ned = Rotation.random(200, random_state=1)
    v = rng.normal(size=(200, 3)) * 5
    q = frames.cmu_quaternion(ned)
    back = frames.ned_from_cmu_quaternion(q)
    assert np.allclose((back.inv() * ned).magnitude(), 0, atol=1e-9)
    np.testing.assert_allclose(frames.ned_velocity_from_cmu(q, frames.cmu_body_velocity(ned, v)),
                               v, atol=1e-9)
    wxyz = ned.as_quat()[:, [3, 0, 1, 2]]
    assert np.allclose((frames.ned_attitude_from_wxyz(wxyz).inv() * ned).magnitude(), 0,
                       atol=1e-9)
    np.testing.assert_allclose(frames.ned_from_course(np.array([2.0]), np.array([90.0]),
                                                      np.array([-1.0])), [[0, 2, -1]], atol=1e-12)
    np.testing.assert_allclose(frames.bearing_deg(np.array([0.0, 1, -1]), np.array([1.0, 0, 0])),
                               [90, 0, 180])


def test_an_absent_battery_gives_zero_relative_change_not_nan() -> None:
    change = relative_change(np.zeros((4, 30)), 1.0)
    assert np.isfinite(change).all() and (change == 0).all()


# --- a CMU flight written as an ArduCopter 3.3 log ------------------------------------------------

def _same_steps(table: pd.DataFrame, flight: pd.DataFrame) -> None:
    assert len(table) == len(flight)
    np.testing.assert_allclose(table["time"], flight["time"] - flight["time"].iloc[0], atol=1e-9)
    for c in ("position_x", "position_y"):          # 1e-7 degrees
        np.testing.assert_allclose(table[c], flight[c], atol=1.1e-7)
    np.testing.assert_allclose(table["position_z"], flight["position_z"], atol=0.02)   # cm
    ours = Rotation.from_quat(table[QUAT].to_numpy())
    theirs = Rotation.from_quat(flight[QUAT].to_numpy())   # normalised (float32 as logged)
    assert (ours.inv() * theirs).magnitude().max() < np.deg2rad(0.03)   # three centidegrees
    for c in ("velocity_x", "velocity_y", "velocity_z"):   # cm/s and centidegrees of course
        np.testing.assert_allclose(table[c], flight[c], atol=0.02)
    for c in FLIGHT_COLUMNS:
        if c.startswith(("angular", "linear")):           # float32
            np.testing.assert_allclose(table[c], flight[c], atol=1e-4)
    for c in ("battery_voltage", "battery_current", "wind_speed", "wind_angle"):
        assert (table[c] == 0).all()


def test_a_synthetic_flight_reads_back_as_its_steps(tmp_path: Path) -> None:
    flight, _ = make_flight(seed=3)
    flight = flight.iloc[np.r_[True, np.diff(flight["time"]) > 0.002]].reset_index(drop=True)
    log = read_log(copter33_log(flight, tmp_path / "synthetic.BIN", gps_every=1))
    _same_steps(log.table, flight)
    assert "AHRS_EKF_USE = 0" in log.sources["velocity"] and "GPS" in log.sources["velocity"]
    assert "BARO" in log.sources["position_z"]
    assert set(log.missing) == {"battery", "wind"} and "BATT_MONITOR = 0" in log.missing["battery"]
    assert log.table.attrs["sources"] == log.sources and log.table.attrs["missing"] == log.missing


@pytest.mark.skipif(not (RAW / "10.csv").exists(), reason="data/raw absent: dvc pull")
def test_a_real_cmu_flight_reads_back_and_prepares_to_the_same_steps(tmp_path: Path,
                                                                     cfg: dict) -> None:
    flight = pd.read_csv(RAW / "10.csv")
    log = read_log(copter33_log(flight, tmp_path / "10.bin", gps_every=1))
    _same_steps(log.table, flight)
    data = dict(cfg["data"])
    ours = prepare_flight(check_flight(tmp_path / "10.bin").table, 10, data)
    theirs = prepare_flight(flight, 10, data)
    assert len(ours) == len(theirs)
    for c, tol in (("e", 0.02), ("n", 0.02), ("u", 0.02), ("ve", 0.03), ("vn", 0.03),
                   ("vu", 0.03), ("yaw", 1e-3)):
        np.testing.assert_allclose(ours[c], theirs[c], atol=tol, err_msg=c)


def test_gps_at_5_hz_is_interpolated_onto_the_attitude_clock(tmp_path: Path) -> None:
    flight, _ = make_flight(seed=4)
    flight = flight.iloc[np.r_[True, np.diff(flight["time"]) > 0.002]].reset_index(drop=True)
    log = read_log(copter33_log(flight, tmp_path / "a.bin", gps_every=2))
    assert len(log.table) >= len(flight) - 2 and "the row clock" in log.sources["orientation"]
    np.testing.assert_allclose(log.table["position_y"], flight["position_y"][:len(log.table)],
                               atol=2e-6)


def _glitch_log(tmp_path: Path, **glitch: object) -> Path:
    flight, _ = make_flight(seed=5)
    flight = flight.iloc[np.r_[True, np.diff(flight["time"]) > 0.002]].reset_index(drop=True)
    return copter33_log(flight, tmp_path / "glitch.bin", gps_every=2, **glitch)


def test_validate_names_the_missing_channels_once_and_a_gps_altitude_jump(tmp_path: Path
                                                                           ) -> None:
    path = _glitch_log(tmp_path, glitch_rows=[400])
    text, ok = format_report(validate_paths([path]))
    assert text.count("no battery") == 1 and text.count("no wind") == 1, text
    assert "BATT_MONITOR = 0" in text
    glitch = [line for line in text.splitlines() if "GPS glitch" in line]
    assert len(glitch) == 1 and "column 'position_z'" in glitch[0] and "509" in glitch[0]
    # the table's altitude is the barometer's: the file is usable, the jump a warning
    assert ok and "warning:" in glitch[0] and "barometer" in glitch[0]
    checked = check_flight(path, drop_glitches=True)
    assert checked.ok and not checked.dropped
    # the battery's range is not checked where the log has none: no row is a glitch for it
    assert not any("battery" in p.problem and p.severity == "error" for p in checked.problems)
    np.testing.assert_allclose(checked.table["position_z"].max(),
                               read_log(_glitch_log(tmp_path)).table["position_z"].max())


def test_an_altitude_jump_that_lasts_costs_no_row_and_is_said_in_six_lines(tmp_path: Path
                                                                           ) -> None:
    path = _glitch_log(tmp_path, glitch_rows=range(400, 700))
    text, ok = format_report(validate_paths([path]))
    assert ok and text.count("GPS glitch") == 5 and "more row(s) like these" in text


def test_a_horizontal_gps_jump_is_a_glitch_row_that_prepare_drops(tmp_path: Path) -> None:
    path = _glitch_log(tmp_path, glitch_rows=[400], glitch_m=0.0, glitch_north_deg=0.01)
    text, ok = format_report(validate_paths([path]))
    assert not ok
    glitch = [line for line in text.splitlines() if "GPS glitch" in line]
    assert len(glitch) == 1 and "column 'position_y'" in glitch[0], text
    assert "the fix is left out" in glitch[0]
    checked = check_flight(path, drop_glitches=True)
    assert checked.ok and len(checked.dropped) == 1


def test_a_folder_mixes_logs_and_csvs_with_flight_ids(tmp_path: Path) -> None:
    flight, _ = make_flight(seed=6)
    flight.to_csv(tmp_path / "7.csv", index=False)
    copter33_log(flight, tmp_path / "00000012.BIN")
    copter33_log(flight, tmp_path / "field day.bin")
    plan = plan_folder(tmp_path)
    assert plan.files[7].name == "7.csv" and plan.files[12].name == "00000012.BIN"
    assert plan.files[13].name == "field day.bin" and not plan.problems
    assert missing_channels([tmp_path]) == {str(tmp_path / "00000012.BIN"): ["battery", "wind"],
                                            str(tmp_path / "field day.bin"): ["battery", "wind"]}


def test_bad_logs_are_errors_naming_the_file_and_what_was_expected(tmp_path: Path) -> None:
    cut = tmp_path / "cut.bin"
    cut.write_bytes(b"\xa3\x95\x80" + b"\x00" * 7)
    with pytest.raises(DataError, match=r"cut\.bin"):
        read_log(cut)
    no_gps = {k: v for k, v in COPTER33.items() if k != "GPS"}
    w = DataFlashWriter(no_gps)
    for i in range(5):
        w.add("ATT", [i * 100, 0, 0, 0, 0, 0, 0, 0, 0])
        w.add("IMU", [i * 100, 0, 0, 0, 0, 0, -9.8])
    with pytest.raises(DataError, match=r"nogps.bin: no GPS message in the log: expected fix"):
        read_log(w.write(tmp_path / "nogps.bin"))
    problems = validate_paths([tmp_path / "nogps.bin"])[str(tmp_path / "nogps.bin")]
    assert "no GPS message" in problems[0].problem


def test_log_kind_by_content_then_suffix(tmp_path: Path) -> None:
    flight, _ = make_flight(seed=7)
    copter33_log(flight, tmp_path / "named.dat")
    assert log_kind(tmp_path / "named.dat") == "dataflash"
    (tmp_path / "x.tlog").write_bytes(b"")
    assert log_kind(tmp_path / "x.tlog") == "tlog"
    flight.to_csv(tmp_path / "1.csv", index=False)
    assert log_kind(tmp_path / "1.csv") is None


# --- the model's choice and the monitor's checks --------------------------------------------------

def test_the_portable_model_is_chosen_when_a_log_lacks_what_the_default_reads(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture) -> None:
    monkeypatch.setattr(choice, "resolve", lambda p: tmp_path / p)
    for folder in ("models", "models_portable"):
        (tmp_path / folder).mkdir()
        (tmp_path / folder / "model.ckpt").write_bytes(b"")
    default = ["rel_x", "vel_x", "wind_x", "battery_current_rel"]
    assert choice.portable_features(default) == ["rel_x", "vel_x"]
    monkeypatch.setattr(choice, "model_features", lambda p: choice.portable_features(default)
                        if "models_portable" in str(p) else default)
    assert choice.choose_model(None, {"a.bin": []}) is None
    picked = choice.choose_model(None, {"a.bin": ["battery", "wind"]})
    assert picked == str(tmp_path / "models_portable" / "model.ckpt")
    assert "using the portable model" in caplog.text and "a.bin (battery, wind)" in caplog.text
    # an explicit model is kept, with a warning
    assert choice.choose_model("mine.ckpt", {"a.bin": ["battery"]}) == "mine.ckpt"


def test_the_monitor_checks_follow_a_logs_pack_and_missing_battery(cfg: dict) -> None:
    rows = np.zeros((3, len(FLIGHT_COLUMNS)))
    col = {c: i for i, c in enumerate(FLIGHT_COLUMNS)}
    rows[:, col["orientation_w"]] = 1.0
    rows[:, col["linear_acceleration_z"]] = -9.8
    checks = RowChecks(cfg["data"])
    assert not checks.on_their_own(rows)[0].any()       # 0 V: outside the 6S pack
    checks.adapt(["battery_voltage", "battery_current", "wind_speed", "wind_angle"], None)
    assert checks.on_their_own(rows)[0].all()
    four = RowChecks(cfg["data"])
    four.adapt([], 4)
    rows[:, col["battery_voltage"]] = 15.5
    assert four.on_their_own(rows)[0].all()
    four.adapt([], 4)    # a second 4S log (mlfst live's next file): scaled from 6S, not again
    assert four.on_their_own(rows)[0].all()


# --- the public samples ---------------------------------------------------------------------------

@needs_samples
def test_the_arduplane_sample_reads_with_the_ekf_velocity_and_its_pack() -> None:
    log = read_log(SAMPLES / "ardupilot" / "pymavlink_test.BIN")
    assert "NKF1" in log.sources["velocity"] and "AHRS_EKF_TYPE = 2" in log.sources["velocity"]
    assert log.cells == 3 and "wind" in log.missing and "battery" not in log.missing
    t = log.table
    assert t["position_y"].between(-35.4, -35.3).all() and t["position_x"].between(149, 149.2).all()
    assert t["linear_acceleration_z"].mean() == pytest.approx(-9.8, abs=0.3)
    assert validate_paths([SAMPLES / "ardupilot" / "pymavlink_test.BIN"])  # too short: named


@needs_samples
@pytest.mark.parametrize(("name", "fix"), [
    ("px4ulogtests_14_19_29.ulg", "vehicle_global_position"),        # v1.8 names
    ("pyulog_sample_px4_events.ulg", "vehicle_global_position"),     # v1.14+ names
    ("pyulog_sample_log_small.ulg", "vehicle_gps_position"),         # lat as 1e-7 deg ints
])
def test_px4_ulogs_of_several_versions_read(name: str, fix: str) -> None:
    log = read_log(SAMPLES / "px4" / name)
    t = log.table
    assert fix in log.sources["position_x, position_y"]
    assert t["position_y"].between(-90, 90).all() and (t["position_y"].abs() > 1).all()
    assert t["linear_acceleration_z"].median() == pytest.approx(-9.8, abs=0.5)
    q = np.linalg.norm(t[QUAT].to_numpy(), axis=1)
    np.testing.assert_allclose(q, 1.0, atol=1e-6)
    assert np.diff(t["time"]).min() > 0


@needs_samples
def test_a_ulog_without_gps_says_which_topics_it_tried() -> None:
    with pytest.raises(DataError, match=r"pyulog_sample.ulg: no position in the log: expected "
                                        r"one of vehicle_global_position"):
        read_log(SAMPLES / "px4" / "pyulog_sample.ulg")


def test_a_tlog_reads_back_as_its_steps_for_its_first_autopilot(tmp_path: Path) -> None:
    from tlog import write_tlog

    flight, _ = make_flight(seed=8)
    flight = flight.iloc[np.r_[True, np.diff(flight["time"]) > 0.002]].reset_index(drop=True)
    log = read_log(write_tlog(flight, tmp_path / "two.tlog", system=1, other=2))
    t = log.table
    assert len(t) == len(flight) and "system 1" in log.what
    np.testing.assert_allclose(t["position_y"], flight["position_y"], atol=1.1e-7)
    np.testing.assert_allclose(t["position_z"], flight["position_z"], atol=2e-3)   # mm
    for c in ("velocity_x", "velocity_y", "velocity_z"):
        np.testing.assert_allclose(t[c], flight[c], atol=0.02)                        # cm/s
    for c in ("angular_x", "linear_acceleration_z"):
        np.testing.assert_allclose(t[c], flight[c], atol=6e-3)                 # mrad/s, milli-g
    np.testing.assert_allclose(t["battery_voltage"], flight["battery_voltage"], atol=1e-3)
    assert set(log.missing) == {"wind"}


MAP = """\
time: {column: t_ms, unit: ms}
latitude: {column: lat, unit: degE7}
longitude: {column: lon, unit: degE7}
altitude: {column: alt_mm, unit: mm}
attitude: {columns: [roll, pitch, yaw], unit: deg, frame: euler}
velocity: {columns: [ve, vn, vu], unit: cm/s, frame: enu}
angular: {columns: [p, q, r], unit: deg/s, frame: flu}
acceleration: {columns: [ax, ay, az], unit: g, frame: frd}
battery_voltage: {column: volts, unit: V}
"""


def _user_csv(flight: pd.DataFrame) -> pd.DataFrame:
    q = flight[QUAT].to_numpy()
    yaw, pitch, roll = np.rad2deg(frames.ned_from_cmu_quaternion(q).as_euler("ZYX")).T
    v_enu = frames.swap_axes(frames.ned_velocity_from_cmu(
        q, flight[["velocity_x", "velocity_y", "velocity_z"]].to_numpy()))
    g = 9.80665
    return pd.DataFrame({
        "t_ms": flight["time"] * 1000, "lat": np.round(flight["position_y"] * 1e7),
        "lon": np.round(flight["position_x"] * 1e7), "alt_mm": flight["position_z"] * 1000,
        "roll": roll, "pitch": pitch, "yaw": yaw,
        "ve": v_enu[:, 0] * 100, "vn": v_enu[:, 1] * 100, "vu": v_enu[:, 2] * 100,
        "p": np.rad2deg(flight["angular_x"]), "q": -np.rad2deg(flight["angular_y"]),
        "r": -np.rad2deg(flight["angular_z"]),
        "ax": flight["linear_acceleration_x"] / g, "ay": flight["linear_acceleration_y"] / g,
        "az": flight["linear_acceleration_z"] / g, "volts": flight["battery_voltage"]})


def test_a_users_csv_reads_through_its_column_map(tmp_path: Path) -> None:
    flight, _ = make_flight(seed=9)
    flight = flight.iloc[np.r_[True, np.diff(flight["time"]) > 0.002]].reset_index(drop=True)
    _user_csv(flight).to_csv(tmp_path / "mine.csv", index=False)
    (tmp_path / "mine.map.yaml").write_text(MAP)
    assert log_kind(tmp_path / "mine.csv") == "mapped"
    t = read_log(tmp_path / "mine.csv").table
    for c in ("position_x", "position_y", "position_z", "velocity_x", "velocity_y",
              "velocity_z", "angular_y", "angular_z", "linear_acceleration_z",
              "battery_voltage"):
        np.testing.assert_allclose(t[c], flight[c], atol=1e-6, err_msg=c)
    assert (t["battery_current"] == 0).all()
    assert check_flight(tmp_path / "mine.csv").ok


def test_a_column_map_that_names_a_missing_column_says_so(tmp_path: Path) -> None:
    flight, _ = make_flight(seed=9)
    _user_csv(flight).drop(columns="vn").to_csv(tmp_path / "mine.csv", index=False)
    (tmp_path / "columns.yaml").write_text(MAP.replace("unit: g,", "unit: furlongs,"))
    with pytest.raises(DataError, match=r"columns.yaml: velocity: column\(s\) \['vn'\] not in"):
        read_log(tmp_path / "mine.csv")
    _user_csv(flight).to_csv(tmp_path / "mine.csv", index=False)
    with pytest.raises(DataError, match=r"acceleration: unit 'furlongs': expected one of"):
        read_log(tmp_path / "mine.csv")


@pytest.mark.parametrize("which", ["copter33", "sample"])
def test_dataflash_fields_read_from_the_bytes_equal_dfreaders(tmp_path: Path, which: str) -> None:
    from pymavlink import DFReader

    from mlfst.data.logs import dataflash

    if which == "sample":
        if not SAMPLES.is_dir():
            pytest.skip("../shared autopilot samples absent")
        path = SAMPLES / "ardupilot" / "pymavlink_test.BIN"
    else:
        flight, _ = make_flight(seed=10)
        path = copter33_log(flight, tmp_path / "c.bin")
    tables = []
    for fast in (True, False):
        msgs = dataflash._Messages(DFReader.DFReader_binary(str(path)), str(path))
        dataflash._ask(msgs)
        if fast:
            msgs.read()
        else:
            msgs.fields.setdefault("PARM", ["Name", "Value"])
            msgs._slow(list(msgs.fields))
        tables.append(msgs)
    fast, slow = tables
    assert set(fast.fields) == set(slow.tables)
    for name in fast.fields:
        assert fast.count(name) == slow.count(name), name
        for field in fast.fields[name]:
            a, b = fast.tables[name][field], slow.tables[name][field]
            if a.dtype == object:
                assert list(a) == list(b), (name, field)
            else:
                np.testing.assert_array_equal(a, b.astype(np.float64), err_msg=f"{name}.{field}")


def test_a_fast_imu_is_averaged_over_each_row_not_point_sampled() -> None:
    from mlfst.data.logs.channels import Series

    t = np.arange(0, 2, 0.0025)                       # 400 Hz
    vib = np.where(np.arange(len(t)) % 2 == 0, 30.0, -30.0)   # +-30 m/s^2 at 200 Hz
    s = Series.of(t, np.column_stack([vib, vib, -9.8 + vib]), "IMU")
    rows = np.arange(0.1, 2, 0.1)                     # 10 Hz rows
    mean = s.mean_since(rows)
    np.testing.assert_allclose(mean[:, 2], -9.8, atol=1e-9)
    np.testing.assert_allclose(mean[:, :2], 0.0, atol=1e-9)


@pytest.mark.skipif(not (RAW / "10.csv").exists(), reason="data/raw absent: dvc pull")
def test_without_imu_messages_rates_and_accelerations_are_derived_in_the_cmu_frames(
        tmp_path: Path) -> None:
    # the M100's own gyro and accelerometer against what its attitude and velocity imply,
    # through the frames of `mlfst.data.frames`: every axis agrees in sign and shape
    flight = pd.read_csv(RAW / "10.csv")
    log = read_log(copter33_log(flight, tmp_path / "noimu.bin", gps_every=2, imu=False))
    assert "no gyro samples" in log.sources["angular"]
    assert "no accelerometer samples" in log.sources["linear_acceleration"]
    t = log.table
    for c, least in (("angular_x", 0.4), ("angular_y", 0.5), ("angular_z", 0.8),
                     ("linear_acceleration_x", 0.8), ("linear_acceleration_y", 0.7),
                     ("linear_acceleration_z", 0.6)):
        r = np.corrcoef(t[c], flight[c][:len(t)])[0, 1]
        assert r > least, (c, r)
    assert t["linear_acceleration_z"].mean() == pytest.approx(-9.8, abs=0.05)


def test_the_monitor_replays_a_log_and_says_what_it_read(
        ckpt: Path, tmp_path: Path, capsys: pytest.CaptureFixture,
        caplog: pytest.LogCaptureFixture) -> None:
    from mlfst.cli import main

    flight, _ = make_flight(seed=11)
    flight = flight.iloc[np.r_[True, np.diff(flight["time"]) > 0.002]].reset_index(drop=True)
    path = copter33_log(flight, tmp_path / "00000007.BIN")
    assert main(["monitor", str(path), "--model", str(ckpt), "--speed", "0"]) == 0
    out, err = capsys.readouterr()
    lines = out.splitlines()
    assert len(lines) > 100 and all('"drone":"00000007"' in line for line in lines)
    assert "read as a DataFlash log (ArduCopter V3.3)" in err
    assert err.count("warning: no battery") == 1 and "0 bad row(s) skipped" in err
    # an explicit model that reads the battery and wind is kept, with a warning
    assert "reads them as 0" in caplog.text


@needs_samples
def test_validate_reads_a_folder_mixing_every_kind(tmp_path: Path) -> None:
    from tlog import write_tlog

    flight, _ = make_flight(seed=12)
    flight = flight.iloc[np.r_[True, np.diff(flight["time"]) > 0.002]].reset_index(drop=True)
    flight.to_csv(tmp_path / "1.csv", index=False)
    copter33_log(flight, tmp_path / "2.bin")
    write_tlog(flight, tmp_path / "3.tlog")
    (tmp_path / "4.ulg").symlink_to(SAMPLES / "px4" / "px4ulogtests_14_19_29.ulg")
    results = validate_paths([tmp_path], routes=None)
    assert sorted(Path(f).name for f in results) == ["1.csv", "2.bin", "3.tlog", "4.ulg"]
    kinds = {Path(f).name: next((p.problem for p in ps if p.severity == "note"), "")
             for f, ps in results.items()}
    assert "DataFlash" in kinds["2.bin"] and "MAVLink" in kinds["3.tlog"]
    assert "PX4 ULog" in kinds["4.ulg"] and kinds["1.csv"] == ""


def test_evaluate_flights_reads_a_folder_of_logs_without_parameters(
        ckpt: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    from mlfst.cli import main

    for seed in (13, 14):
        flight, _ = make_flight(seed=seed)
        flight = flight.iloc[np.r_[True, np.diff(flight["time"]) > 0.002]]
        copter33_log(flight.reset_index(drop=True), tmp_path / f"flight {seed}.bin")
    assert main(["evaluate", "--flights", str(tmp_path), "--model", str(ckpt), "--no-mlflow",
                 "--any-site"]) == 0
    out = capsys.readouterr().out
    assert "2 flights" in out and "constant velocity" in out


def test_leave_one_value_out_is_skipped_and_said_for_flights_without_plans(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, cfg: dict) -> None:
    import json

    from mlfst.evaluation.stages import leave_out, leave_out_train

    for module in (leave_out, leave_out_train):
        monkeypatch.setattr(module, "resolve", lambda p: tmp_path / p)
    (tmp_path / "data" / "labelled").mkdir(parents=True)
    pd.DataFrame({"flight": [1, 2], "t": [0.0, 0.0]}).to_parquet(
        tmp_path / "data" / "labelled" / "steps.parquet")
    assert "no parameters.csv" in leave_out_train.run(cfg)["skipped"]
    out = leave_out.run(cfg)
    assert out["held"] == cfg["evaluate"]["leave_out"]["pipeline"] and "skipped" in out
    assert json.loads((tmp_path / "reports" / "leave_out" / "results.json").read_text()) == out
