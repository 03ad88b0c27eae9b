"""MAVLink telemetry logs (`.tlog`, what a ground station records) through pymavlink, and the
MAVLink message -> channel mapping that the live link (`mlfst monitor --mavlink`) shares.

`MavlinkChannels` takes one vehicle's MAVLink messages one at a time (`add`) and gives
`LogChannels` (`channels`) for `channels.to_table` / `channels.StreamRows`: a tlog is read by
feeding it every message of its first autopilot and taking the table once; the live link
(`mlfst.monitor.mavlink`) keeps one per system id, feeds it the messages as they arrive, takes
the rows no later message can change and drops what is behind them (`prune`), so the same
messages give the same rows from a file and live. Messages and units:

- fixes: `GLOBAL_POSITION_INT` (the autopilot's estimate: `lat`, `lon` 1e-7 degrees, `alt` mm
  above mean sea level), else `GPS_RAW_INT` (`fix_type` >= 3);
- velocity: `GLOBAL_POSITION_INT` `vx, vy, vz` (cm/s NED), else `GPS_RAW_INT` `vel` (cm/s) and
  `cog` (centidegrees), no vertical speed;
- attitude: `ATTITUDE_QUATERNION` `q1..q4` (w, x, y, z), else `ATTITUDE` `roll, pitch, yaw` (rad);
- body rates and specific force: `SCALED_IMU` (mrad/s, milli-g), else `HIGHRES_IMU` (rad/s,
  m/s^2); without either, body rates from `ATTITUDE` (or the attitude's change) and the
  specific force from the velocity's change (`channels.derived_imu`);
- battery: `SYS_STATUS` `voltage_battery` (mV), `current_battery` (cA, -1: not measured);
- wind: ArduPilot's `WIND` (`direction` the wind comes from, degrees; `speed` m/s), when not 0.

Time: the messages' `time_boot_ms` (or `time_usec` since boot) where they have it; a message
without it (SYS_STATUS, WIND, GPS_RAW_INT) is put at the latest boot stamp its vehicle sent
before it. That needs nothing after the message (a live link cannot wait for the whole log) and
no receive clock (a tlog's stamps and a live link's arrival times differ), so a tlog and the
link it was recorded from give the same times; it is late by at most the vehicle's interval
between timed messages (0.1 s at 10 Hz).
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np

from mlfst.data.frames import ned_attitude_from_euler, ned_attitude_from_wxyz, ned_from_course
from mlfst.data.logs.channels import LogChannels, Series, derived_imu
from mlfst.data.schema import DataError

G = 9.80665
FIELDS = {
    "GLOBAL_POSITION_INT": ("lat", "lon", "alt", "vx", "vy", "vz"),
    "GPS_RAW_INT": ("fix_type", "lat", "lon", "alt", "vel", "cog"),
    "ATTITUDE": ("roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed"),
    "ATTITUDE_QUATERNION": ("q1", "q2", "q3", "q4"),
    "SCALED_IMU": ("xgyro", "ygyro", "zgyro", "xacc", "yacc", "zacc"),
    "HIGHRES_IMU": ("xgyro", "ygyro", "zgyro", "xacc", "yacc", "zacc"),
    "SYS_STATUS": ("voltage_battery", "current_battery"),
    "WIND": ("direction", "speed"),
}
AUTOPILOT_TYPES = {"HEARTBEAT"}
FIX_TYPES = ("GLOBAL_POSITION_INT", "GPS_RAW_INT")


class MavlinkChannels:
    """A vehicle's MAVLink messages gathered per type (`add`), as `LogChannels` (`channels`)."""

    def __init__(self, source: str, system: int | None = None) -> None:
        self.source, self.system = source, system
        # message type -> (time, fields...) in arrival order
        self.rows: dict[str, list[tuple[float, ...]]] = defaultdict(list)
        self.clock: float | None = None   # the latest boot stamp (s) of the vehicle's messages

    def add(self, msg: Any) -> bool:
        """One message (pymavlink's), of this vehicle's system id (the first autopilot's when
        none was given); whether it was one the channels read."""
        name = msg.get_type()
        if self.system is None and name == "HEARTBEAT" and msg.get_srcSystem() != 255:
            self.system = msg.get_srcSystem()
        if self.system is not None and msg.get_srcSystem() != self.system:
            return False
        if name not in FIELDS:
            return False
        boot = getattr(msg, "time_boot_ms", None)
        t = boot * 1e-3 if boot is not None else None
        if t is None and name == "HIGHRES_IMU":
            t = msg.time_usec * 1e-6
        if t is not None:
            self.clock = t
        else:   # untimed: at the vehicle's latest stamp (module docstring)
            t = self.clock
        if t is None:   # before any timed message: no time to give it
            return False
        self.rows[name].append((t, *(float(getattr(msg, f)) for f in FIELDS[name])))
        return True

    def prune(self, before: float, fixes_from: float, keep: int = 3) -> None:
        """Drop the messages before `before` (fixes: before `fixes_from` too, the reference of
        the next fix's jump check), but the last `keep` of each type: what the rows after
        `before` interpolate from and differentiate over."""
        for name, rows in self.rows.items():
            cut = min(before, fixes_from) if name in FIX_TYPES else before
            n = 0
            while n < len(rows) and rows[n][0] < cut:
                n += 1
            if n > keep:
                del rows[:n - keep]

    def rates(self) -> dict[str, float]:
        """Message type -> messages per second on the vehicle's clock (the median interval)."""
        out = {}
        for name, rows in self.rows.items():
            t = np.unique([r[0] for r in rows])
            if len(t) > 1:
                out[name] = float(1.0 / np.median(np.diff(t)))
        return out

    def _array(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        a = np.array(self.rows.get(name, []), dtype=np.float64).reshape(-1, 1 + len(FIELDS[name]))
        return a[:, 0], a[:, 1:]

    def _has(self, name: str) -> bool:
        return bool(self.rows.get(name))

    def channels(self) -> LogChannels:
        """The channels of what was added (a DataError naming the source and the messages
        expected when one the model needs never came)."""
        f = self.source

        def need(*names: str) -> str:
            found = next((n for n in names if self._has(n)), None)
            if found is None:
                raise DataError(f, f"no {' or '.join(names)} message"
                                   f"{f' from system {self.system}' if self.system else ''}: "
                                   f"expected {', '.join(FIELDS[names[0]])}")
            return found

        pos = need(*FIX_TYPES)
        t, v = self._array(pos)
        if pos == "GPS_RAW_INT":
            ok = v[:, 0] >= 3
            t, v = t[ok], v[:, 1:][ok]
            vel = ned_from_course(v[:, 3] / 100, v[:, 4] / 100, np.zeros(len(v)))
        else:
            vel = v[:, 3:6] / 100
        fix = Series.of(t, np.column_stack([v[:, 0] * 1e-7, v[:, 1] * 1e-7, v[:, 2] * 1e-3]), pos)
        velocity = Series.of(t, vel, f"{pos} velocity")
        att = need("ATTITUDE_QUATERNION", "ATTITUDE")
        ta, a = self._array(att)
        order = np.argsort(ta, kind="stable")
        ta, a = ta[order], a[order]
        keep = np.r_[True, np.diff(ta) > 0]
        ta, a = ta[keep], a[keep]
        rot = (ned_attitude_from_wxyz(a) if att == "ATTITUDE_QUATERNION"
               else ned_attitude_from_euler(a[:, 0], a[:, 1], a[:, 2]))
        imu = next((n for n in ("SCALED_IMU", "HIGHRES_IMU") if self._has(n)), None)
        if imu is not None:
            ti, iv = self._array(imu)
            if imu == "SCALED_IMU":
                iv = iv * np.array([1e-3] * 3 + [G * 1e-3] * 3)
            gyro = Series.of(ti, iv[:, :3], f"{imu} gyro")
            accel = Series.of(ti, iv[:, 3:], f"{imu} acc")
        else:   # no IMU stream requested: the attitude's rates, the velocity's change
            gyro, accel = derived_imu(ta, rot, velocity)
            if self._has("ATTITUDE"):
                tr, r = self._array("ATTITUDE")
                gyro = Series.of(tr, r[:, 3:6], "ATTITUDE rollspeed/pitchspeed/yawspeed")
        missing: dict[str, str] = {}
        battery = None
        if self._has("SYS_STATUS"):
            tb, b = self._array("SYS_STATUS")
            if (b[:, 0] > 0).any():
                battery = Series.of(tb, np.column_stack([b[:, 0] * 1e-3,
                                                         np.maximum(b[:, 1], 0) * 1e-2]),
                                    "SYS_STATUS voltage_battery/current_battery")
        if battery is None:
            missing["battery"] = "no SYS_STATUS with a battery voltage"
        wind = None
        if self._has("WIND"):
            tw, w = self._array("WIND")
            if (w[:, 1] != 0).any():   # blowing towards direction + 180
                to = np.deg2rad(w[:, 0] + 180.0)
                wind = Series.of(tw, np.column_stack([w[:, 1] * np.cos(to), w[:, 1] * np.sin(to)]),
                                 "WIND (the autopilot's estimate, not an anemometer)")
        if wind is None:
            missing["wind"] = "no WIND message with a speed"
        return LogChannels(f, f"MAVLink telemetry log (system {self.system})", fix, ta, rot,
                           att, velocity, gyro, accel, None, battery, wind, missing)


def read_tlog(path: str | Path) -> LogChannels:
    """A tlog's channels, of its first autopilot's system id."""
    from pymavlink import mavutil

    file = str(path)
    try:
        conn = mavutil.mavlink_connection(file, dialect="ardupilotmega", robust_parsing=True)
    except Exception as exc:   # pymavlink raises anything on a damaged log
        raise DataError(file, f"not a readable tlog ({type(exc).__name__}: {exc}): expected a "
                              "MAVLink telemetry log") from exc
    out = MavlinkChannels(file)
    types = [*FIELDS, *AUTOPILOT_TYPES]
    while (msg := conn.recv_match(type=types)) is not None:
        out.add(msg)
    conn.close()
    return out.channels()
