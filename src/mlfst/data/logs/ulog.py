"""PX4 ULog logs (`.ulg`) through pyulog, to `LogChannels`.

PX4 renamed topics and fields across versions; each channel lists what it tries, in order, and
takes the first the log holds (instance 0 of a multi-instance topic):

- fixes: `vehicle_global_position` (the estimator's, `lat`/`lon` degrees, `alt` m), else
  `vehicle_gps_position` / `sensor_gps` (`latitude_deg` or `lat` as 1e-7 degrees, and
  `altitude_msl_m` or `alt` in millimetres; `fix_type` >= 3);
- velocity: `vehicle_local_position` `vx, vy, vz` (NED), else `vehicle_global_position`
  `vel_n, vel_e, vel_d` (v1.8), else the GPS's `vel_n_m_s, vel_e_m_s, vel_d_m_s`;
- attitude: `vehicle_attitude` `q[0..3]` (w, x, y, z; body FRD -> NED);
- body rates and specific force: `sensor_combined` `gyro_rad[0..2]`, `accelerometer_m_s2[0..2]`;
- height: `vehicle_air_data` `baro_alt_meter`, else `sensor_combined` `baro_alt_meter` (2017);
- battery: `battery_status` `voltage_v`, `current_a`, cells from `BAT1_N_CELLS` / `BAT_N_CELLS`;
- wind: `wind` (v1.14+), else `wind_estimate`: `windspeed_north, windspeed_east`, the air
  mass's velocity, only when it is not zero throughout (an estimator without wind states logs
  zeros).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mlfst.data.frames import ned_attitude_from_wxyz
from mlfst.data.logs.channels import LogChannels, Series
from mlfst.data.schema import DataError

# channel -> (topic, fields, scale) tried in order; a field list is read in full or not at all
FIX = (("vehicle_global_position", ("lat", "lon", "alt"), (1.0, 1.0, 1.0)),
       ("vehicle_gps_position", ("latitude_deg", "longitude_deg", "altitude_msl_m"),
        (1.0, 1.0, 1.0)),
       ("vehicle_gps_position", ("lat", "lon", "alt"), (1e-7, 1e-7, 1e-3)),
       ("sensor_gps", ("latitude_deg", "longitude_deg", "altitude_msl_m"), (1.0, 1.0, 1.0)),
       ("sensor_gps", ("lat", "lon", "alt"), (1e-7, 1e-7, 1e-3)))
VELOCITY = (("vehicle_local_position", ("vx", "vy", "vz")),
            ("vehicle_global_position", ("vel_n", "vel_e", "vel_d")),
            ("vehicle_gps_position", ("vel_n_m_s", "vel_e_m_s", "vel_d_m_s")),
            ("sensor_gps", ("vel_n_m_s", "vel_e_m_s", "vel_d_m_s")))
ATTITUDE = (("vehicle_attitude", ("q[0]", "q[1]", "q[2]", "q[3]")),)
GYRO = (("sensor_combined", ("gyro_rad[0]", "gyro_rad[1]", "gyro_rad[2]")),
        ("sensor_combined", ("gyro_rad_s[0]", "gyro_rad_s[1]", "gyro_rad_s[2]")))
ACCEL = (("sensor_combined", ("accelerometer_m_s2[0]", "accelerometer_m_s2[1]",
                              "accelerometer_m_s2[2]")),)
HEIGHT = (("vehicle_air_data", ("baro_alt_meter",)), ("sensor_combined", ("baro_alt_meter",)))
BATTERY = (("battery_status", ("voltage_v", "current_a")),)
WIND = (("wind", ("windspeed_north", "windspeed_east")),
        ("wind_estimate", ("windspeed_north", "windspeed_east")))
TOPICS = sorted({t for group in (FIX, VELOCITY, ATTITUDE, GYRO, ACCEL, HEIGHT, BATTERY, WIND)
                 for t, *_ in group})


def _topics(ulog: Any) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for d in sorted(ulog.data_list, key=lambda d: d.multi_id):
        out.setdefault(d.name, d)   # instance 0 (the lowest multi id)
    return out


def _first(topics: dict[str, Any], tried: Sequence[tuple[Any, ...]],
           ) -> tuple[str, np.ndarray, np.ndarray, tuple[Any, ...]] | None:
    """(topic, t seconds, values, the tried entry) of the first candidate the log holds."""
    for entry in tried:
        topic, fields = entry[0], entry[1]
        d = topics.get(topic)
        if d is None or not all(f in d.data for f in fields) or not len(d.data["timestamp"]):
            continue
        t = np.asarray(d.data["timestamp"], dtype=np.float64) * 1e-6
        v = np.column_stack([np.asarray(d.data[f], dtype=np.float64) for f in fields])
        return topic, t, v, entry
    return None


def _need(file: str, found: Any, what: str, tried: Sequence[tuple[Any, ...]]) -> Any:
    if found is None:
        names = "; ".join(f"{t}.{'/'.join(f)}" for t, f, *_ in tried)
        raise DataError(file, f"no {what} in the log: expected one of {names}")
    return found


def _version(release: Any) -> str:
    """PX4's ver_sw_release (0xAABBCCTT: major, minor, patch, type) as vA.B.C."""
    try:
        v = int(release)
    except (TypeError, ValueError):
        return ""
    return f"v{(v >> 24) & 0xFF}.{(v >> 16) & 0xFF}.{(v >> 8) & 0xFF}" if v else ""


def read_ulog(path: str | Path) -> LogChannels:
    """A ULog's channels (see the module docstring); a DataError naming the file and the
    topics tried when it lacks what the model needs."""
    from pyulog import ULog

    file = str(path)
    try:
        ulog = ULog(file, TOPICS)
    except Exception as exc:   # pyulog raises anything on a damaged log
        raise DataError(file, f"not a readable ULog ({type(exc).__name__}: {exc}): expected "
                              "a PX4 .ulg") from exc
    topics = _topics(ulog)
    params = ulog.initial_parameters
    topic, t, v, entry = _need(file, _first(topics, FIX), "position", FIX)
    v = v * np.asarray(entry[2])
    if "fix_type" in topics[topic].data:
        ok = np.asarray(topics[topic].data["fix_type"]) >= 3
        if not ok.any():
            raise DataError(file, f"topic {topic}: no fix with fix_type >= 3 (a 3-D lock) in "
                                  f"{len(ok)} message(s): expected GPS positions")
        t, v = t[ok], v[ok]
    fix = Series.of(t, v, topic)
    topic, ta, q, _ = _need(file, _first(topics, ATTITUDE), "attitude", ATTITUDE)
    att = Series.of(ta, q, topic)
    vt, vel_t, vel, _ = _need(file, _first(topics, VELOCITY), "velocity", VELOCITY)
    gt, g_t, gyro, _ = _need(file, _first(topics, GYRO), "body rates", GYRO)
    at_, a_t, acc, _ = _need(file, _first(topics, ACCEL), "accelerations", ACCEL)
    missing: dict[str, str] = {}
    height = None
    if (h := _first(topics, HEIGHT)) is not None:
        height = Series.of(h[1], h[2][:, 0], f"{h[0]}.baro_alt_meter")
    battery = None
    if (b := _first(topics, BATTERY)) is not None and np.any(b[2][:, 0] > 0):
        battery = Series.of(b[1], b[2], f"{b[0]}.voltage_v/current_a")
    else:
        missing["battery"] = "no battery_status with a voltage in the log"
    wind = None
    if (w := _first(topics, WIND)) is not None and np.any(w[2] != 0):
        wind = Series.of(w[1], w[2], f"{w[0]}.windspeed_north/east (the estimator's wind, not "
                                     "an anemometer)")
    else:
        missing["wind"] = "no wind estimate in the log" if w is None else (
            f"{w[0]} is zero throughout")
    cells = next((int(params[k]) for k in ("BAT1_N_CELLS", "BAT_N_CELLS")
                  if params.get(k)), None)
    vehicle = _version(ulog.msg_info_dict.get("ver_sw_release"))
    return LogChannels(file, f"PX4 ULog{f' ({vehicle})' if vehicle else ''}", fix, att.t,
                       ned_attitude_from_wxyz(att.v), f"{topic}.q", Series.of(vel_t, vel, vt),
                       Series.of(g_t, gyro, f"{gt}.gyro_rad"),
                       Series.of(a_t, acc, f"{at_}.accelerometer_m_s2"), height, battery, wind,
                       missing, cells=cells)
