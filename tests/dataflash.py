"""A tiny ArduPilot DataFlash writer for tests: FMT records, then binary records.

A DataFlash log is a stream of records `A3 95 <type> <payload>`; the FMT record (type 128)
defines each other type: its length (header included), name, struct format characters and
field names (pymavlink's DFReader documents the characters). `copter33_log` writes a CMU
flight as an ArduCopter 3.3 log would hold it: `TimeMS` clocks (the GPS message's `TimeMS` is
the GPS week's, `T` the boot clock), ATT in centidegrees, GPS at `gps_every` rows with
Doppler velocity (Spd, GCrs, VZ), BARO height, IMU in FRD, CURR all zero (`BATT_MONITOR` 0),
`AHRS_EKF_USE` 0 and an EKF1 whose velocity is wrong on purpose (the reader must not use it).
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from mlfst.data.frames import ned_from_cmu_quaternion, ned_velocity_from_cmu

HEAD = b"\xa3\x95"
STRUCT = {"b": "b", "B": "B", "h": "h", "H": "H", "i": "i", "I": "I", "f": "f", "d": "d",
          "n": "4s", "N": "16s", "Z": "64s", "c": "h", "C": "H", "e": "i", "E": "I", "L": "i",
          "M": "B", "q": "q", "Q": "Q"}
SCALE = {"c": 100, "C": 100, "e": 100, "E": 100, "L": 1e7}

COPTER33 = {  # name: (type, format, columns)
    "PARM": (129, "Nf", "Name,Value"),
    "GPS": (130, "BIHBcLLeeEefI", "Status,TimeMS,Week,NSats,HDop,Lat,Lng,RelAlt,Alt,Spd,GCrs,VZ,T"),
    "IMU": (131, "Iffffff", "TimeMS,GyrX,GyrY,GyrZ,AccX,AccY,AccZ"),
    "ATT": (132, "IccccCCCC", "TimeMS,DesRoll,Roll,DesPitch,Pitch,DesYaw,Yaw,ErrRP,ErrYaw"),
    "BARO": (133, "Iffcf", "TimeMS,Alt,Press,Temp,CRt"),
    "CURR": (134, "IhIhhhf", "TimeMS,ThrOut,ThrInt,Volt,Curr,Vcc,CurrTot"),
    "EKF1": (135, "IccCffffffccc", "TimeMS,Roll,Pitch,Yaw,VN,VE,VD,PN,PE,PD,GX,GY,GZ"),
    "MSG": (136, "Z", "Message"),
}


class DataFlashWriter:
    def __init__(self, formats: dict[str, tuple[int, str, str]]) -> None:
        self.formats = formats
        self.out = bytearray()
        self._fmt(128, "FMT", "BBnNZ", "Type,Length,Name,Format,Columns")
        for name, (t, fmt, cols) in formats.items():
            self._fmt(t, name, fmt, cols)

    def _fmt(self, t: int, name: str, fmt: str, cols: str) -> None:
        length = 3 + struct.calcsize("<" + "".join(STRUCT[c] for c in fmt))
        self.out += HEAD + bytes([128]) + struct.pack("<BB4s16s64s", t, length, name.encode(),
                                                      fmt.encode(), cols.encode())

    def add(self, name: str, values: Sequence[Any]) -> None:
        t, fmt, _ = self.formats[name]
        packed = []
        for c, v in zip(fmt, values, strict=True):
            if c in "nNZ":
                packed.append(str(v).encode())
            elif c in "fd":
                packed.append(float(v))
            else:
                packed.append(int(round(float(v) * SCALE.get(c, 1))))
        self.out += HEAD + bytes([t]) + struct.pack("<" + "".join(STRUCT[c] for c in fmt),
                                                    *packed)

    def write(self, path: Path) -> Path:
        path.write_bytes(bytes(self.out))
        return path


def copter33_log(flight: pd.DataFrame, path: Path, gps_every: int = 2,
                 glitch_rows: range | list[int] = (), glitch_m: float = 509.0,
                 glitch_north_deg: float = 0.0, imu: bool = True) -> Path:
    """A CMU flight table written as an ArduCopter 3.3 DataFlash log (module docstring); the
    fixes of `glitch_rows` are `glitch_m` higher and `glitch_north_deg` further north; without
    `imu`, no IMU message (ArduCopter's default LOG_BITMASK)."""
    w = DataFlashWriter(COPTER33)
    w.add("MSG", ["ArduCopter V3.3 (d6053245)"])
    for name, value in (("AHRS_EKF_USE", 0), ("BATT_MONITOR", 0), ("SYSID_THISMAV", 1)):
        w.add("PARM", [name, value])
    q = flight[["orientation_x", "orientation_y", "orientation_z", "orientation_w"]].to_numpy()
    ned = ned_from_cmu_quaternion(q)
    yaw, pitch, roll = np.rad2deg(ned.as_euler("ZYX")).T
    v_ned = ned_velocity_from_cmu(q, flight[["velocity_x", "velocity_y", "velocity_z"]]
                                  .to_numpy())
    alt0 = float(flight["position_z"].iloc[0])
    gps_week_ms = 345_600_000
    for i, r in enumerate(flight.itertuples(index=False)):
        ms = 60_000 + r.time * 1000.0
        w.add("ATT", [ms, roll[i], roll[i], pitch[i], pitch[i], yaw[i] % 360, yaw[i] % 360, 0, 0])
        if imu:
            w.add("IMU", [ms, r.angular_x, r.angular_y, r.angular_z, r.linear_acceleration_x,
                          r.linear_acceleration_y, r.linear_acceleration_z])
        w.add("BARO", [ms, r.position_z - alt0, 98000.0, 20.0, 0.0])
        w.add("CURR", [ms, 0, 0, 0, 0, 5000, 0.0])
        w.add("EKF1", [ms, roll[i], pitch[i], yaw[i] % 360, 5.0, -5.0, 1.0, 0, 0, 0, 0, 0, 0])
        if i % gps_every == 0:
            vn, ve, vd = v_ned[i]
            speed = float(np.hypot(vn, ve))
            course = float(np.rad2deg(np.arctan2(ve, vn)) % 360)
            glitch = i in glitch_rows
            alt = r.position_z + (glitch_m if glitch else 0.0)
            lat = r.position_y + (glitch_north_deg if glitch else 0.0)
            w.add("GPS", [3, gps_week_ms + ms, 1900, 12, 0.8, lat, r.position_x,
                          alt - alt0, alt, speed, course, vd, ms])
    return w.write(path)
