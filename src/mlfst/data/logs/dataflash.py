"""ArduPilot DataFlash logs (`.bin`) through pymavlink's DFReader, to `LogChannels`.

Field names are resolved by what the log holds, not by a version number:

- time: `TimeUS` (4.x, microseconds since boot), else `TimeMS` (3.x, milliseconds); in 3.x the
  GPS message's `TimeMS` is the GPS week's milliseconds and `T` the boot clock;
- fixes: `GPS` (`Lat`, `Lng` in degrees, `Alt` m, `Status` >= 3: a 3-D fix), instance 0 where the
  message has an instance field (`I`);
- attitude: `ATT` `Roll`, `Pitch`, `Yaw` (degrees, ZYX, body FRD -> NED);
- velocity: the EKF's (`XKF1` / `NKF1` core 0, or 3.x `EKF1`: `VN`, `VE`, `VD`) when the log's
  parameters say the EKF flies the vehicle (`AHRS_EKF_USE` 1 in 3.x, `AHRS_EKF_TYPE` 2 or 3 in
  4.x), else the GPS's Doppler velocity (`Spd`, `GCrs`, `VZ`): with the EKF not in use its
  velocity is poor;
- height: `BARO` `Alt` (anchored at the GPS altitude by `channels.to_table`);
- body rates and specific force: `IMU` (`GyrX..Z` rad/s, `AccX..Z` m/s^2, FRD); a log without
  IMU messages (ArduCopter's default LOG_BITMASK 830 leaves them out) gets the body rates from
  the attitude's change and the specific force from the velocity's (`channels.derived_imu`),
  and says so;
- battery: `BAT` (4.x) or `CURR` (3.x; `Volt` and `Curr` in hundredths when logged as integers),
  missing when `BATT_MONITOR` is 0;
- wind: not read. ArduPilot logs no anemometer; its EKF's wind is an estimate (zero on a copter
  without an airspeed sensor), not the flow the CMU columns hold.

`CHANNEL_MESSAGES` maps each channel to the messages tried, in order; a live MAVLink or tlog
source maps its own messages (`mlfst.data.logs.tlog`).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mlfst.data.frames import ned_attitude_from_euler, ned_from_course
from mlfst.data.logs.channels import LogChannels, Series, derived_imu, require
from mlfst.data.schema import DataError

MAGIC = b"\xa3\x95"
CHANNEL_MESSAGES: dict[str, tuple[str, ...]] = {
    "fix": ("GPS",), "attitude": ("ATT",), "imu": ("IMU",), "height": ("BARO",),
    "ekf": ("XKF1", "NKF1", "EKF1"), "battery": ("BAT", "CURR"), "text": ("MSG",),
}
PARAMS = ("AHRS_EKF_USE", "AHRS_EKF_TYPE", "BATT_MONITOR")


NUMPY = {"b": "i1", "B": "u1", "h": "<i2", "H": "<u2", "i": "<i4", "I": "<u4", "f": "<f4",
         "d": "<f8", "q": "<i8", "Q": "<u8"}


class _Messages:
    """The fields wanted of each message type, gathered from the log."""

    def __init__(self, log: Any, file: str) -> None:
        self.log, self.file = log, file
        self.formats = {fmt.name: fmt for fmt in log.formats.values()}
        self.tables: dict[str, dict[str, np.ndarray]] = {}
        self.fields: dict[str, list[str]] = {}
        self.params: dict[str, float] = {}

    def has(self, name: str) -> bool:
        return name in self.formats

    def count(self, name: str) -> int:
        table = self.tables.get(name)
        return len(next(iter(table.values()))) if table else 0

    def columns(self, name: str) -> list[str]:
        return list(self.formats[name].columns) if name in self.formats else []

    def want(self, name: str, fields: Sequence[str]) -> None:
        cols = self.columns(name)
        missing = [f for f in fields if f not in cols]
        if missing:
            raise DataError(self.file, f"message {name} has no field(s) {', '.join(missing)} "
                                       f"(its fields: {', '.join(cols)}): expected "
                                       f"{', '.join(fields)}")
        self.fields[name] = list(fields)

    def read(self) -> None:
        """Every wanted message's fields as arrays: straight from the log's bytes at the record
        offsets DFReader indexed (numpy) where the format allows, else message by message
        through DFReader (the same values, its multipliers applied)."""
        if "PARM" in self.formats:
            self.fields.setdefault("PARM", ["Name", "Value"])
        slow = []
        for name in self.fields:
            table = self._fast(name)
            if table is None:
                slow.append(name)
            else:
                self.tables[name] = table
        if slow:
            self._slow(slow)
        parm = self.tables.get("PARM", {})
        self.params = {str(k): float(v) for k, v in zip(parm.get("Name", []),
                                                        parm.get("Value", []), strict=True)}

    def _fast(self, name: str) -> dict[str, np.ndarray] | None:
        fmt = self.formats[name]
        offsets, data = getattr(self.log, "offsets", None), getattr(self.log, "data_map", None)
        if offsets is None or data is None:
            return None
        kinds = []
        for n, c in re.findall(r"(\d*)([a-zA-Z])", fmt.msg_struct.lstrip("<")):
            if c == "s":
                kinds.append(f"S{n}")
            elif c in NUMPY and not n:
                kinds.append(NUMPY[c])
            else:
                return None
        try:
            dtype = np.dtype({"names": list(fmt.columns), "formats": kinds})
        except ValueError:
            return None
        if dtype.itemsize != fmt.len - 3:
            return None
        offs = np.asarray(offsets[fmt.type], dtype=np.int64)
        offs = offs[offs + fmt.len <= len(data)]
        raw = np.frombuffer(data, dtype=np.uint8)
        rec = raw[offs[:, None] + 3 + np.arange(dtype.itemsize)].view(dtype).reshape(-1)
        out = {}
        for i, col in enumerate(fmt.columns):
            if col not in self.fields[name]:
                continue
            v = rec[col]
            if v.dtype.kind == "S":
                out[col] = np.array([x.split(b"\0")[0].decode("utf-8", "replace") for x in v],
                                    dtype=object)
                continue
            v = v.astype(np.float64)
            mult = fmt.msg_mults[i]
            if mult is not None:   # as DFReader applies it: dividing by 1e2, 1e7 is exact
                v = v / (1 / mult) if 0 < mult < 1 else v * mult
            out[col] = v
        return out

    def _slow(self, names: list[str]) -> None:
        rows: dict[str, list[tuple[Any, ...]]] = {n: [] for n in names}
        while (m := self.log.recv_match(type=names)) is not None:
            name = m.get_type()
            if name in rows:
                rows[name].append(tuple(getattr(m, f) for f in self.fields[name]))
        for name, got in rows.items():
            cols = list(zip(*got, strict=True)) if got else [[] for _ in self.fields[name]]
            self.tables[name] = {f: np.asarray(c, dtype=object if f in ("Name", "Message")
                                               else np.float64)
                                 for f, c in zip(self.fields[name], cols, strict=True)}

    def array(self, name: str) -> np.ndarray:
        table = self.tables.get(name, {})
        fields = self.fields.get(name, [])
        if not table or not len(table[fields[0]]):
            return np.zeros((0, len(fields)))
        return np.column_stack([table[f].astype(np.float64) for f in fields])


def _time_field(msgs: _Messages, name: str) -> tuple[str, float]:
    cols = msgs.columns(name)
    if "TimeUS" in cols:
        return "TimeUS", 1e-6
    if name == "GPS" and "T" in cols:
        return "T", 1e-3   # 3.x: TimeMS is the GPS week's, T the boot clock
    if "TimeMS" in cols:
        return "TimeMS", 1e-3
    raise DataError(msgs.file, f"message {name} has no TimeUS or TimeMS field (its fields: "
                               f"{', '.join(cols)}): expected a time since boot")


def _instance(msgs: _Messages, name: str) -> list[str]:
    cols = msgs.columns(name)
    return [c for c in ("I", "C", "Instance", "Inst") if c in cols][:1]


NEEDS = {
    "fix": ["Status", "Lat", "Lng", "Alt", "Spd", "GCrs", "VZ"],
    "attitude": ["Roll", "Pitch", "Yaw"],
    "imu": ["GyrX", "GyrY", "GyrZ", "AccX", "AccY", "AccZ"],
    "height": ["Alt"], "ekf": ["VN", "VE", "VD"], "battery": ["Volt", "Curr"],
    "text": ["Message"],
}


def _ask(msgs: _Messages) -> None:
    """Every candidate message the log's formats hold, with its fields, asked for."""
    for channel, names in CHANNEL_MESSAGES.items():
        for name in names:
            if not msgs.has(name):
                continue
            fields = NEEDS[channel]
            if channel != "text":
                fields = [_time_field(msgs, name)[0], *_instance(msgs, name), *fields]
            msgs.want(name, fields)


def _plan(msgs: _Messages) -> dict[str, str | None]:
    """Which message each channel is read from: the first candidate with messages."""
    plan = {channel: next((n for n in names if msgs.count(n)), None)
            for channel, names in CHANNEL_MESSAGES.items()}
    for channel in ("fix", "attitude"):
        if plan[channel] is None:
            raise DataError(msgs.file, f"no {' or '.join(CHANNEL_MESSAGES[channel])} message in "
                                       f"the log: expected {channel} "
                                       f"({', '.join(NEEDS[channel])})")
    return plan


def _series(msgs: _Messages, name: str, cols: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """(t seconds, values) of instance 0 of a message; `cols` index its asked-for fields
    after the time (and the instance field, when it has one)."""
    a = msgs.array(name)
    _, scale = _time_field(msgs, name)
    inst = _instance(msgs, name)
    if inst and len(a):
        a = a[a[:, 1] == 0]
    skip = 1 + len(inst)
    return a[:, 0] * scale, a[:, [skip + c for c in cols]]


def _ekf_in_use(params: dict[str, float]) -> tuple[bool, str]:
    if "AHRS_EKF_USE" in params:
        use = params["AHRS_EKF_USE"] != 0
        return use, f"AHRS_EKF_USE = {params['AHRS_EKF_USE']:g}"
    if "AHRS_EKF_TYPE" in params:
        use = params["AHRS_EKF_TYPE"] in (2, 3)
        return use, f"AHRS_EKF_TYPE = {params['AHRS_EKF_TYPE']:g}"
    return False, "no AHRS_EKF_USE or AHRS_EKF_TYPE parameter in the log"


def read_dataflash(path: str | Path) -> LogChannels:
    """A DataFlash log's channels (see the module docstring); a DataError naming the file and
    the message or field when it lacks what the model needs."""
    from pymavlink import DFReader

    file = str(path)
    try:   # pymavlink raises anything on a damaged log
        log = DFReader.DFReader_binary(file, zero_time_base=True)
        msgs = _Messages(log, file)
        _ask(msgs)
        msgs.read()
    except DataError:
        raise
    except Exception as exc:
        raise DataError(file, f"not a readable DataFlash log ({type(exc).__name__}: {exc}): "
                              "expected an ArduPilot .bin") from exc
    plan = _plan(msgs)
    params = msgs.params
    gps = str(plan["fix"])
    t, v = _series(msgs, gps, range(7))
    good = v[:, 0] >= 3
    if not good.any():
        raise DataError(file, f"message {gps}: no fix with Status >= 3 (a 3-D lock) in "
                              f"{len(v)} message(s): expected GPS positions")
    t_fix, v = t[good], v[good]
    fix = Series.of(t_fix, v[:, 1:4], gps)
    att_name = str(plan["attitude"])
    ta, a = _series(msgs, att_name, range(3))
    order = np.argsort(ta, kind="stable")
    ta, a = ta[order], a[order]
    keep = np.r_[True, np.diff(ta) > 0]
    ta, a = ta[keep], np.deg2rad(a[keep])
    require(file, Series(ta, a, att_name), f"message {att_name}", "attitude samples")
    attitude = ned_attitude_from_euler(a[:, 0], a[:, 1], a[:, 2])
    ekf_use, why = _ekf_in_use(params)
    notes = []
    if ekf_use and plan["ekf"] is not None:
        te, ve = _series(msgs, str(plan["ekf"]), range(3))
        velocity = Series.of(te, ve, f"{plan['ekf']}.VN/VE/VD (the EKF flies the vehicle: {why})")
    else:
        velocity = Series.of(t_fix, ned_from_course(v[:, 4], v[:, 5], v[:, 6]),
                             f"{gps}.Spd/GCrs/VZ (GPS velocity: the EKF is not in use, {why})")
    if plan["imu"] is not None:
        imu = str(plan["imu"])
        ti, iv = _series(msgs, imu, range(6))
        gyro = Series.of(ti, iv[:, :3], f"{imu}.GyrX/Y/Z")
        accel = Series.of(ti, iv[:, 3:], f"{imu}.AccX/Y/Z")
    else:   # LOG_BITMASK without IMU (ArduCopter's default 830): derived, and said
        gyro, accel = derived_imu(ta, attitude, velocity)
    height = None
    if plan["height"] is not None:
        th, hv = _series(msgs, str(plan["height"]), [0])
        height = Series.of(th, hv[:, 0], f"{plan['height']}.Alt")
    missing, battery = {}, None
    monitor = params.get("BATT_MONITOR")
    if monitor == 0 or plan["battery"] is None:
        missing["battery"] = ("BATT_MONITOR = 0: the battery is not monitored" if monitor == 0
                              else "no BAT or CURR message")
    else:
        name = str(plan["battery"])
        tb, bv = _series(msgs, name, range(2))
        fmt = msgs.formats[name]
        scale = [0.01 if fmt.format[fmt.columns.index(f)] in "hHiI" else 1.0
                 for f in ("Volt", "Curr")]
        battery = Series.of(tb, bv * np.array(scale), f"{name}.Volt/Curr")
    missing["wind"] = "ArduPilot logs no anemometer"
    texts = [str(x) for x in msgs.tables.get("MSG", {}).get("Message", [])]
    vehicle = next((s for s in texts if s.startswith(("Ardu", "APM:"))), "ArduPilot")
    return LogChannels(file, f"DataFlash log ({vehicle.split(' (')[0].strip()})", fix, ta,
                       attitude, f"{att_name}.Roll/Pitch/Yaw", velocity, gyro, accel, height,
                       battery, None, missing, notes)
