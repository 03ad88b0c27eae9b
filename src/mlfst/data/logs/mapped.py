"""Any CSV with a column map: a user's own logger, read without code.

The map is YAML (`<name>.map.yaml` beside the CSV, or `columns.yaml` for every CSV of its
folder): each channel names its column(s), unit and, for vectors, frame.

```yaml
time: {column: t_ms, unit: ms}                       # s, ms, us
latitude: {column: lat, unit: degE7}                 # deg, degE7, rad
longitude: {column: lon, unit: degE7}
altitude: {column: alt_mm, unit: mm}                 # m, cm, mm, ft (above mean sea level)
attitude: {columns: [roll, pitch, yaw], unit: deg, frame: euler}
#   euler: ZYX roll, pitch, yaw of body FRD to NED (deg or rad); quaternion_wxyz or
#   quaternion_xyzw: body FRD -> NED
velocity: {columns: [vn, ve, vd], unit: m/s, frame: ned}      # m/s, cm/s, mm/s; ned, enu, frd
angular: {columns: [p, q, r], unit: rad/s, frame: frd}        # rad/s, deg/s, mrad/s; frd, flu
acceleration: {columns: [ax, ay, az], unit: m/s^2, frame: frd}  # m/s^2, g, mg; frd, flu
height: {column: baro_alt, unit: m}                  # optional: barometric height, any origin
battery_voltage: {column: volts, unit: V}            # optional: V, mV
battery_current: {column: amps, unit: A}             # optional: A, cA, mA
```

The rows are the CSV's own; `channels.to_table` turns them into the CMU columns as it does a
log's. A column, unit or frame the map names that the CSV or this reader does not know is a
DataError naming the map, the channel and what was expected.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import yaml

from mlfst.data.frames import ned_attitude_from_euler, ned_attitude_from_wxyz, swap_axes
from mlfst.data.logs.channels import LogChannels, LogTable, Series, to_table
from mlfst.data.plausibility import Limits
from mlfst.data.schema import DataError

G = 9.80665
UNITS: dict[str, dict[str, float]] = {
    "time": {"s": 1.0, "ms": 1e-3, "us": 1e-6},
    "latitude": {"deg": 1.0, "degE7": 1e-7, "rad": float(np.rad2deg(1.0))},
    "altitude": {"m": 1.0, "cm": 1e-2, "mm": 1e-3, "ft": 0.3048},
    "attitude": {"deg": float(np.deg2rad(1.0)), "rad": 1.0, "": 1.0},
    "velocity": {"m/s": 1.0, "cm/s": 1e-2, "mm/s": 1e-3},
    "angular": {"rad/s": 1.0, "deg/s": float(np.deg2rad(1.0)), "mrad/s": 1e-3},
    "acceleration": {"m/s^2": 1.0, "m/s2": 1.0, "g": G, "mg": G * 1e-3},
    "battery_voltage": {"V": 1.0, "mV": 1e-3},
    "battery_current": {"A": 1.0, "cA": 1e-2, "mA": 1e-3},
}
UNITS["longitude"] = UNITS["latitude"]
UNITS["height"] = UNITS["altitude"]
FRAMES = {"attitude": ("euler", "quaternion_wxyz", "quaternion_xyzw"),
          "velocity": ("ned", "enu", "frd"), "angular": ("frd", "flu"),
          "acceleration": ("frd", "flu")}
REQUIRED = ("time", "latitude", "longitude", "altitude", "attitude", "velocity", "angular",
            "acceleration")


class _Map:
    def __init__(self, spec: Mapping[str, Any], table: pd.DataFrame, csv: Path, map_file: Path
                 ) -> None:
        self.spec, self.table, self.csv, self.map_file = spec, table, csv, map_file

    def error(self, channel: str, problem: str) -> DataError:
        return DataError(self.map_file, f"{channel}: {problem} (mapping {self.csv.name})")

    def values(self, channel: str) -> np.ndarray:
        entry = self.spec.get(channel)
        if not isinstance(entry, Mapping):
            raise self.error(channel, "missing: expected {column: NAME, unit: UNIT}"
                                      + (", frame: FRAME" if channel in FRAMES else ""))
        cols = entry.get("columns", [entry.get("column")])
        absent = [c for c in cols if c not in self.table.columns]
        if absent:
            raise self.error(channel, f"column(s) {absent} not in the CSV (its columns: "
                                      f"{', '.join(map(str, self.table.columns))})")
        unit = str(entry.get("unit", ""))
        units = UNITS[channel]
        if unit not in units:
            raise self.error(channel, f"unit {unit!r}: expected one of {', '.join(units)}")
        try:
            v = self.table[cols].to_numpy(np.float64) * units[unit]
        except ValueError as exc:
            raise self.error(channel, f"a cell is not a number ({exc})") from exc
        return v[:, 0] if len(cols) == 1 else v

    def frame(self, channel: str) -> str:
        frame = str(self.spec[channel].get("frame", FRAMES[channel][0]))
        if frame not in FRAMES[channel]:
            raise self.error(channel, f"frame {frame!r}: expected one of "
                                      f"{', '.join(FRAMES[channel])}")
        return frame


def _flu_to_frd(v: np.ndarray) -> np.ndarray:
    return v * np.array([1.0, -1.0, -1.0])


def read_mapped(csv: str | Path, map_file: str | Path, limits: Limits | None = None
                ) -> LogTable:
    """A CSV through its column map (see the module docstring), as a CMU step table."""
    csv, map_file = Path(csv), Path(map_file)
    try:
        spec = yaml.safe_load(map_file.read_text()) or {}
        table = pd.read_csv(csv)
    except (OSError, yaml.YAMLError, pd.errors.ParserError) as exc:
        raise DataError(map_file if isinstance(exc, yaml.YAMLError) else csv,
                        f"unreadable ({exc})") from exc
    if not isinstance(spec, Mapping):
        raise DataError(map_file, "expected a mapping of channel -> {column, unit, frame}")
    m = _Map(spec, table, csv, map_file)
    t = m.values("time")
    fix = Series.of(t, np.column_stack([m.values("latitude"), m.values("longitude"),
                                        m.values("altitude")]), f"{csv.name} columns")
    att = m.values("attitude")
    kind = m.frame("attitude")
    if kind == "euler":
        rot = ned_attitude_from_euler(att[:, 0], att[:, 1], att[:, 2])
    else:
        rot = ned_attitude_from_wxyz(att if kind == "quaternion_wxyz" else att[:, [3, 0, 1, 2]])
    vel = m.values("velocity")
    vel = {"ned": lambda v: v, "enu": swap_axes, "frd": rot.apply}[m.frame("velocity")](vel)
    gyro, acc = m.values("angular"), m.values("acceleration")
    if m.frame("angular") == "flu":
        gyro = _flu_to_frd(gyro)
    if m.frame("acceleration") == "flu":
        acc = _flu_to_frd(acc)
    missing: dict[str, str] = {"wind": "the column map names no wind"}
    battery = None
    if "battery_voltage" in spec:
        current = (m.values("battery_current") if "battery_current" in spec
                   else np.zeros(len(t)))
        battery = Series.of(t, np.column_stack([m.values("battery_voltage"), current]),
                            "the mapped battery columns")
    else:
        missing["battery"] = "the column map names no battery_voltage"
    height = (Series.of(t, m.values("height"), "the mapped height column")
              if "height" in spec else None)
    order = np.argsort(t, kind="stable")
    keep = np.r_[True, np.diff(t[order]) > 0]
    idx = order[keep]
    ch = LogChannels(str(csv), f"CSV mapped by {map_file.name}", fix, t[idx], rot[idx],
                     f"{csv.name} attitude columns", Series.of(t, vel, "the mapped velocity"),
                     Series.of(t, gyro, "the mapped rates"),
                     Series.of(t, acc, "the mapped accelerations"), height, battery, None,
                     missing)
    return to_table(ch, limits)
