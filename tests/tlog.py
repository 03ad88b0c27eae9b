"""A CMU flight written as a MAVLink telemetry log (`.tlog`: each packet after its 8-byte
big-endian receive time in microseconds), with pymavlink's own message packing."""

from __future__ import annotations

import struct
from pathlib import Path

import pandas as pd
from pymavlink.dialects.v20 import ardupilotmega as mav

from mlfst.data.frames import ned_from_cmu_quaternion, ned_velocity_from_cmu

G = 9.80665


class _Sink:
    def __init__(self) -> None:
        self.buf = bytearray()

    def write(self, b: bytes) -> None:
        self.buf += b


def write_tlog(flight: pd.DataFrame, path: Path, system: int = 1, other: int | None = None,
               position_every: int = 1, imu: bool = True) -> Path:
    """The flight's rows as ATTITUDE_QUATERNION, GLOBAL_POSITION_INT, SCALED_IMU and
    SYS_STATUS of `system` (and, when `other` is given, the same flight moved 0.01 degrees
    north from that system id, interleaved); `position_every` n: a position every n rows only
    (a 5 Hz link of 10 Hz rows), `imu` False: no SCALED_IMU (rates and accelerations derived)."""
    out = bytearray()
    q = flight[["orientation_x", "orientation_y", "orientation_z", "orientation_w"]].to_numpy()
    wxyz = ned_from_cmu_quaternion(q).as_quat()[:, [3, 0, 1, 2]]
    v = ned_velocity_from_cmu(q, flight[["velocity_x", "velocity_y", "velocity_z"]].to_numpy())
    links = [(system, 0.0)] + ([(other, 0.01)] if other is not None else [])
    sinks = {s: _Sink() for s, _ in links}
    conns = {s: mav.MAVLink(sinks[s], srcSystem=s, srcComponent=1) for s, _ in links}
    for i, r in enumerate(flight.itertuples(index=False)):
        ms = int(round(60_000 + r.time * 1000))
        for s, north in links:
            msgs = [mav.MAVLink_attitude_quaternion_message(ms, *wxyz[i], 0, 0, 0, [0, 0, 0, 0]),
                    mav.MAVLink_global_position_int_message(
                        ms, int(round((r.position_y + north) * 1e7)),
                        int(round(r.position_x * 1e7)), int(round(r.position_z * 1000)), 0,
                        *[int(round(x * 100)) for x in v[i]], 0),
                    mav.MAVLink_scaled_imu_message(
                        ms, *[int(round(x * 1000 / G)) for x in (
                            r.linear_acceleration_x, r.linear_acceleration_y,
                            r.linear_acceleration_z)],
                        *[int(round(x * 1000)) for x in (r.angular_x, r.angular_y, r.angular_z)],
                        0, 0, 0, 0),
                    mav.MAVLink_sys_status_message(0, 0, 0, 0, int(r.battery_voltage * 1000),
                                                   int(max(r.battery_current, 0) * 100), 50, 0,
                                                   0, 0, 0, 0, 0)]
            if i % position_every:
                del msgs[1]
            if not imu:
                msgs = [m for m in msgs if m.get_type() != "SCALED_IMU"]
            if i % 10 == 0:
                msgs.insert(0, mav.MAVLink_heartbeat_message(2, 3, 0, 0, 4, 3))
            for m in msgs:
                sinks[s].buf = bytearray()
                conns[s].send(m)
                out += struct.pack(">Q", int((1.7e9 + r.time) * 1e6)) + sinks[s].buf
    path.write_bytes(bytes(out))
    return path
