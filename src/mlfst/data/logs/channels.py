"""An autopilot log's channels, as its reader resolved them, to the CMU per-flight step table.

Every reader (DataFlash, ULog, tlog, a mapped CSV) fills one `LogChannels`: time series in the
autopilot's own frames and SI units (the fix in degrees and metres, NED velocity, the FRD -> NED
attitude, FRD body rates and specific force, barometric height, battery, wind), each with the
source it was read from. `to_table` turns it into a DataFrame with exactly the CMU columns
(`schema.FLIGHT_COLUMNS`) and conventions (`mlfst.data.frames`), so prepare, the plausibility
checks, the windows, the kinematics and the monitor read it unchanged. A live MAVLink source
can fill the same `LogChannels` from messages as they come and call `to_table` on each batch.

Rows: the pipeline resamples every flight to data.resample_hz itself (prepare, the monitor), so
nothing is resampled to a grid here. The rows lie on the attitude's own clock (the highest-rate
channel the model needs; thinned to at most MAX_ROW_HZ), every other channel is
interpolated linearly onto it but the IMU's, whose samples are averaged over each row's
interval (a vibrating 400 Hz accelerometer point-sampled would alias into the rows); a row
whose neighbouring fixes are more than MAX_FIX_GAP_S apart is left out, so prepare starts a new
segment there rather than inventing positions across an outage.

GPS glitches: a fix that the last good one could not reach at data.plausibility's jump speed
(`plausibility.jump_glitches`, the rule the rows get) is left out of the interpolation and
returned as a glitch of the row at its time, so `mlfst validate` names it and prepare drops that
row (data.on_glitch). A fix that jumps in altitude only, where the barometer gives the table's
altitude, keeps its latitude and longitude and is left out of the barometer's anchor: the table
does not use its altitude, so it is named as a warning (the file stays usable, and a jump that
lasts minutes does not cost the flight).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np
import pandas as pd
from scipy.spatial.transform import Rotation, Slerp

from mlfst.data.frames import (
    bearing_deg,
    body_rates,
    cmu_body_velocity,
    cmu_quaternion,
    specific_force,
)
from mlfst.data.plausibility import Limits, ground_distance, jump_column, jump_glitches
from mlfst.data.schema import FLIGHT_COLUMNS, DataError

MAX_ROW_HZ = 25.0      # rows at most this often (the pipeline's grid is 10 Hz)
MAX_FIX_GAP_S = 1.0    # no row between two fixes further apart than this (data.max_gap_s)
FULL_CELL_V = 4.2      # a charged LiPo cell: a pack's cells from its highest voltage


@dataclass
class Series:
    """One channel over time: `t` seconds (any origin, the log's clock), `v` (n,) or (n, k)."""

    t: np.ndarray
    v: np.ndarray
    source: str

    @classmethod
    def of(cls, t: np.ndarray, v: np.ndarray, source: str) -> Series:
        """Sorted by time, with repeated stamps and non-finite rows left out."""
        t = np.asarray(t, dtype=np.float64)
        v = np.asarray(v, dtype=np.float64)
        flat = v.reshape(len(v), -1) if len(v) else v.reshape(0, 1)
        ok = np.isfinite(t) & np.isfinite(flat).all(axis=1)
        t, v = t[ok], v[ok]
        order = np.argsort(t, kind="stable")
        t, v = t[order], v[order]
        keep = np.ones(len(t), dtype=bool)
        keep[1:] = np.diff(t) > 0
        return cls(t[keep], v[keep], source)

    def __len__(self) -> int:
        return len(self.t)

    def at(self, t: np.ndarray) -> np.ndarray:
        """Linearly interpolated at times t (held at the ends)."""
        if self.v.ndim == 1:
            return np.interp(t, self.t, self.v)
        return np.column_stack([np.interp(t, self.t, self.v[:, j])
                                for j in range(self.v.shape[1])])

    def mean_since(self, t: np.ndarray) -> np.ndarray:
        """At each time of `t` (increasing), the mean of the samples since the previous time
        (after it, up to and including this one): a high-rate sensor (a 50 to 1000 Hz IMU) on a
        slower row clock without aliasing its vibration into the rows; where no sample falls
        in a row's interval, the value interpolated at its time."""
        prev = np.r_[t[0] - (t[1] - t[0] if len(t) > 1 else 0.0), t[:-1]]
        hi = np.searchsorted(self.t, t, side="right")
        lo = np.searchsorted(self.t, prev, side="right")
        flat = self.v.reshape(len(self.v), -1)
        cs = np.vstack([np.zeros((1, flat.shape[1])), np.cumsum(flat, axis=0)])
        n = (hi - lo)[:, None]
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = (cs[hi] - cs[lo]) / n
        out = np.where(n > 0, mean, self.at(t).reshape(len(t), -1))
        return out.reshape((len(t), *self.v.shape[1:]))

    def rate_hz(self) -> float:
        """Samples per second (the median step's)."""
        return float(1.0 / np.median(np.diff(self.t))) if len(self.t) > 1 else 0.0


@dataclass
class LogChannels:
    """What a reader found in a log, in autopilot conventions (NED, FRD, SI units)."""

    file: str
    what: str                         # the format and vehicle, as said to the user
    fix: Series                       # lat (deg), lon (deg), alt (m above mean sea level)
    attitude_t: np.ndarray            # seconds
    attitude: Rotation                # body FRD -> NED
    attitude_source: str
    velocity: Series                  # north, east, down (m/s)
    gyro: Series                      # FRD rad/s
    accel: Series                     # FRD m/s^2 (specific force: about -9.8 on z at rest)
    height: Series | None = None      # barometric height (m, any origin)
    battery: Series | None = None     # volts, amps
    wind: Series | None = None        # the air mass's velocity north, east (m/s)
    missing: dict[str, str] = field(default_factory=dict)   # channel -> why it is missing
    notes: list[str] = field(default_factory=list)
    cells: int | None = None          # the battery's cells, when the log says (else estimated)


@dataclass
class LogTable:
    """The CMU step table of a log, and what its reader chose and could not find."""

    table: pd.DataFrame
    sources: dict[str, str]           # CMU channel group -> where it came from
    missing: dict[str, str]           # CMU channel group -> why it is missing (zeros)
    glitches: dict[int, tuple[str, str]]   # 1-based row -> (column, message)
    what: str
    notes: list[str]
    cells: int | None = None
    # (row, column, message): what the table does not use (a GPS altitude under the barometer)
    warnings: list[tuple[int, str, str]] = field(default_factory=list)

    @property
    def missing_columns(self) -> list[str]:
        return [c for group in self.missing for c in GROUPS[group]]


GROUPS = {
    "battery": ("battery_voltage", "battery_current"),
    "wind": ("wind_speed", "wind_angle"),
}


def derived_imu(t_att: np.ndarray, attitude: Rotation, velocity: Series
                ) -> tuple[Series, Series]:
    """Body rates from successive attitudes and specific force from the velocity's change,
    for a log without IMU samples (`frames.body_rates`, `frames.specific_force`)."""
    tg, g = body_rates(t_att, attitude)
    tv = velocity.t[(velocity.t >= t_att[0]) & (velocity.t <= t_att[-1])]
    att_v = Slerp(t_att, attitude)(tv)
    f = specific_force(tv, velocity.at(tv), att_v)
    return (Series.of(tg, g, "the attitude's change (no gyro samples in the log)"),
            Series.of(tv, f, f"the change of {velocity.source.split(' (')[0]} (no "
                             "accelerometer samples in the log)"))


def require(file: str, series: Series | None, what: str, expected: str) -> Series:
    """The series, or a DataError naming the file, what is missing and what was expected."""
    if series is None or len(series) < 2:
        found = "no samples" if series is None else f"{len(series)} sample(s)"
        raise DataError(file, f"{what}: {found}; expected {expected}")
    return series


def _row_clock(ch: LogChannels) -> np.ndarray:
    needed = [ch.fix.t, ch.velocity.t, ch.gyro.t, ch.accel.t, ch.attitude_t]
    lo = max(t[0] for t in needed)
    hi = min(t[-1] for t in needed)
    t = ch.attitude_t[(ch.attitude_t >= lo) & (ch.attitude_t <= hi)]
    if len(t) > 1:   # thin to at most MAX_ROW_HZ: keep a row when 1 / MAX_ROW_HZ has passed
        keep, last = [0], t[0]
        min_dt = 1.0 / MAX_ROW_HZ - 1e-6
        for i in np.flatnonzero(np.diff(t) > 0) + 1:
            if t[i] - last >= min_dt:
                keep.append(int(i))
                last = t[i]
        t = t[keep]
    if len(t) < 2:
        raise DataError(ch.file, f"the attitude ({ch.attitude_source}), the fixes "
                                 f"({ch.fix.source}), the velocity and the IMU do not overlap in "
                                 "time: expected a log with all of them over the same flight")
    return t


class Glitch(NamedTuple):
    time: float          # log time (s) of the fix
    column: str          # the CMU column it is mostly in
    message: str
    severity: str        # "error": the fix is left out; "warning": its altitude alone is


def _fix_glitches(fix: Series, limits: Limits, baro: bool
                  ) -> tuple[Series, np.ndarray, list[Glitch]]:
    """The fixes without those that jump horizontally, a mask of those whose altitude is
    good, and what was found. With a barometer for the altitude, a fix that jumps only in
    altitude keeps its latitude and longitude (a warning: the table does not use its altitude);
    otherwise a jumping fix is left out (an error: validate calls the file BAD)."""
    lat, lon, alt = fix.v[:, 0], fix.v[:, 1], fix.v[:, 2]
    jumps = jump_glitches(fix.t, lat, lon, alt, limits.max_jump_speed_mps)
    found, drop, alt_bad = [], np.zeros(len(fix), dtype=bool), np.zeros(len(fix), dtype=bool)
    for j in jumps:
        r, i = j.ref, j.row
        dt = fix.t[i] - fix.t[r]
        flat = float(ground_distance(lat[r], lon[r], lat[i], lon[i])) / dt
        column = jump_column(lat[r], lon[r], alt[r], lat[i], lon[i], alt[i])
        what = {"position_z": "altitude", "position_y": "latitude",
                "position_x": "longitude"}[column]
        text = (f"{fix.source} fix at log time {fix.t[i]:.2f} s jumps {j.speed * dt:.4g} m "
                f"({what} mostly: altitude {alt[r]:.1f} -> {alt[i]:.1f} m) in {dt:.3g} s from "
                f"the last good fix ({j.speed:.4g} m/s, over "
                f"data.plausibility.max_jump_speed_mps = {limits.max_jump_speed_mps:g} m/s): a "
                "GPS glitch")
        if baro and flat <= limits.max_jump_speed_mps:
            alt_bad[i] = True
            found.append(Glitch(float(fix.t[i]), "position_z", text + "; its altitude is left "
                                "out of the barometer's anchor (position_z is the barometer's)",
                                "warning"))
        else:
            drop[i] = True
            found.append(Glitch(float(fix.t[i]), column, text + "; the fix is left out",
                                "error"))
    keep = ~drop
    return Series(fix.t[keep], fix.v[keep], fix.source), ~alt_bad[keep], found


def _fix_gaps(fix_t: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(n,) bool: rows whose neighbouring fixes lie within MAX_FIX_GAP_S of each other."""
    k = np.clip(np.searchsorted(fix_t, t), 1, len(fix_t) - 1)
    return (fix_t[k] - fix_t[k - 1]) <= MAX_FIX_GAP_S


def _altitude(ch: LogChannels, fix: Series, alt_ok: np.ndarray, t: np.ndarray,
              sources: dict[str, str]) -> np.ndarray:
    """position_z: the barometric height anchored at the GPS altitude (GPS altitude drifts by
    metres against it), else the GPS altitude."""
    if ch.height is None or len(ch.height) < 2:
        sources["position_z"] = f"{fix.source} altitude (no barometer in the log)"
        return fix.at(t)[:, 2]
    baro_at_fix = ch.height.at(fix.t[alt_ok])
    offset = float(np.median(fix.v[alt_ok, 2] - baro_at_fix))
    rms = float(np.sqrt(np.mean((fix.v[alt_ok, 2] - baro_at_fix - offset) ** 2)))
    sources["position_z"] = (f"{ch.height.source} (barometric height) anchored at the "
                             f"{fix.source} altitude: median offset {offset:.2f} m, the fixes' "
                             f"altitude against it {rms:.2f} m RMS")
    return ch.height.at(t) + offset


def to_table(ch: LogChannels, limits: Limits | None = None) -> LogTable:
    """The CMU per-flight table of a log's channels (see the module docstring)."""
    limits = limits or Limits()
    fix = require(ch.file, ch.fix, "GPS fixes", "at least two fixes with a 3-D lock")
    baro = ch.height is not None and len(ch.height) >= 2
    fix, alt_ok, found = _fix_glitches(fix, limits, baro)
    t = _row_clock(ch)
    t = t[_fix_gaps(fix.t, t)]
    if len(t) < 2:
        raise DataError(ch.file, f"no two rows with fixes ({fix.source}) within "
                                 f"{MAX_FIX_GAP_S:g} s of each other: expected a GPS lock")
    sources = {"position_x, position_y": f"{fix.source} longitude, latitude "
                                         f"({fix.rate_hz():.1f} Hz, {len(fix)} fixes)"}
    pos = fix.at(t)
    alt = _altitude(ch, fix, alt_ok, t, sources)
    i = np.searchsorted(ch.attitude_t, t)
    att = ch.attitude[np.clip(i, 0, len(ch.attitude_t) - 1)]
    exact = ch.attitude_t[np.clip(i, 0, len(ch.attitude_t) - 1)] == t
    if not exact.all():   # only where the clock is not the attitude's own
        att = Slerp(ch.attitude_t, ch.attitude)(np.clip(t, ch.attitude_t[0], ch.attitude_t[-1]))
    q = cmu_quaternion(att)
    att_hz = Series(ch.attitude_t, ch.attitude_t, "").rate_hz()
    att_hz = min(att_hz, MAX_ROW_HZ)
    sources["orientation"] = f"{ch.attitude_source} ({att_hz:.1f} Hz, the row clock)"
    vel = cmu_body_velocity(att, ch.velocity.at(t))
    sources["velocity"] = f"{ch.velocity.source} ({ch.velocity.rate_hz():.1f} Hz)"
    out = {"time": t - t[0]}
    zeros = np.zeros(len(t))
    if ch.wind is not None:
        w = ch.wind.at(t)
        out["wind_speed"], out["wind_angle"] = np.hypot(w[:, 0], w[:, 1]), bearing_deg(w[:, 0],
                                                                                       w[:, 1])
        sources["wind"] = ch.wind.source
    else:
        out["wind_speed"], out["wind_angle"] = zeros, zeros
    if ch.battery is not None:
        b = ch.battery.at(t)
        out["battery_voltage"], out["battery_current"] = b[:, 0], b[:, 1]
        cells, how = ch.cells, "the log's parameter"
        if not cells:
            cells, how = max(1, round(float(b[:, 0].max()) / FULL_CELL_V)), (
                f"estimated from its highest voltage at {FULL_CELL_V:g} V a cell")
        sources["battery"] = f"{ch.battery.source}, a {cells}-cell pack ({how})"
        ch.cells = cells
    else:
        out["battery_voltage"], out["battery_current"] = zeros, zeros
    out["position_x"], out["position_y"], out["position_z"] = pos[:, 1], pos[:, 0], alt
    for j, c in enumerate(("x", "y", "z", "w")):
        out[f"orientation_{c}"] = q[:, j]
    for j, c in enumerate("xyz"):
        out[f"velocity_{c}"] = vel[:, j]
    g, a = ch.gyro.mean_since(t), ch.accel.mean_since(t)
    sources["angular"] = f"{ch.gyro.source} ({ch.gyro.rate_hz():.0f} Hz, the mean over each row)"
    sources["linear_acceleration"] = (f"{ch.accel.source} ({ch.accel.rate_hz():.0f} Hz, the mean "
                                      "over each row)")
    for j, c in enumerate("xyz"):
        out[f"angular_{c}"] = g[:, j]
        out[f"linear_acceleration_{c}"] = a[:, j]
    table = pd.DataFrame({c: out[c] for c in FLIGHT_COLUMNS})
    glitches: dict[int, tuple[str, str]] = {}
    warnings: list[tuple[int, str, str]] = []
    for g in found:
        row = int(min(np.searchsorted(t, g.time), len(t) - 1)) + 1
        if g.severity == "error":
            glitches.setdefault(row, (g.column, g.message))
        else:
            warnings.append((row, g.column, g.message))
    missing = {k: v for k, v in ch.missing.items() if k in GROUPS}
    # the choices travel with the table too (pandas attrs), for whoever holds only the frame
    table.attrs.update({"log": ch.what, "sources": dict(sources), "missing": dict(missing),
                        "cells": ch.cells})
    return LogTable(table, sources, missing, glitches, ch.what, list(ch.notes), ch.cells,
                    warnings)
