"""An autopilot log's channels, as its reader resolved them, to the CMU per-flight step table.

Every reader (DataFlash, ULog, tlog, a mapped CSV) fills one `LogChannels`: time series in the
autopilot's own frames and SI units (the fix in degrees and metres, NED velocity, the FRD -> NED
attitude, FRD body rates and specific force, barometric height, battery, wind), each with the
source it was read from. `to_table` turns it into a DataFrame with exactly the CMU columns
(`schema.FLIGHT_COLUMNS`) and conventions (`mlfst.data.frames`), so prepare, the plausibility
checks, the windows, the kinematics and the monitor read it unchanged.

`StreamRows` makes the same rows as the channels grow (a live MAVLink link,
`mlfst.monitor.mavlink`): each `take` gives the rows no later message can change, carrying from
one take to the next what the rows depend on before them (the first row's time, the clock's
thinning, the fixes judged, the barometer's anchor, the pack). `to_table` is one complete take
of a whole log, so a log and a live link that carry the same messages give the same rows.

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
    # the last samples a later one may still change (np.gradient's one-sided end): a stream's
    # rows wait for them to settle
    unsettled: int = 0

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

    def mean_since(self, t: np.ndarray, before: float | None = None) -> np.ndarray:
        """At each time of `t` (increasing), the mean of the samples since the previous time
        (after it, up to and including this one; `before` is the time before the first, else
        one step before it): a high-rate sensor (a 50 to 1000 Hz IMU) on a slower row clock
        without aliasing its vibration into the rows; where no sample falls in a row's
        interval, the value interpolated at its time."""
        first = (t[0] - (t[1] - t[0] if len(t) > 1 else 0.0)) if before is None else before
        prev = np.r_[first, t[:-1]]
        hi = np.searchsorted(self.t, t, side="right")
        lo = np.searchsorted(self.t, prev, side="right")
        flat = self.v.reshape(len(self.v), -1)
        n = (hi - lo)[:, None]
        sums = np.zeros((len(t), flat.shape[1]))
        some = n[:, 0] > 0
        if some.any():   # each row's own samples summed (consecutive intervals): a sum that
            # does not depend on the samples before them, as a running sum would
            sums[some] = np.add.reduceat(flat[:hi[some][-1]], lo[some], axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = sums / n
        out = np.where(n > 0, mean, self.at(t).reshape(len(t), -1))
        return out.reshape((len(t), *self.v.shape[1:]))

    def rate_hz(self) -> float:
        """Samples per second (the median step's)."""
        return float(1.0 / np.median(np.diff(self.t))) if len(self.t) > 1 else 0.0

    def settled(self) -> float:
        """The time up to which no later sample changes this series (-inf: none yet)."""
        return float(self.t[-1 - self.unsettled]) if len(self.t) > self.unsettled else -np.inf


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
    accel = Series.of(tv, f, f"the change of {velocity.source.split(' (')[0]} (no "
                             "accelerometer samples in the log)")
    accel.unsettled = 1   # np.gradient at the last velocity changes when the next one comes
    return Series.of(tg, g, "the attitude's change (no gyro samples in the log)"), accel


def require(file: str, series: Series | None, what: str, expected: str) -> Series:
    """The series, or a DataError naming the file, what is missing and what was expected."""
    if series is None or len(series) < 2:
        found = "no samples" if series is None else f"{len(series)} sample(s)"
        raise DataError(file, f"{what}: {found}; expected {expected}")
    return series


class Glitch(NamedTuple):
    time: float          # log time (s) of the fix
    column: str          # the CMU column it is mostly in
    message: str
    severity: str        # "error": the fix is left out; "warning": its altitude alone is


def _fix_glitches(fix: Series, limits: Limits, baro: bool, first_good: bool = False
                  ) -> list[Glitch]:
    """The fixes that jump from the last good one (`first_good`: the first fix is it). With a
    barometer for the altitude, a fix that jumps only in altitude keeps its latitude and
    longitude (a warning: the table does not use its altitude); otherwise a jumping fix is left
    out (an error: validate calls the file BAD)."""
    lat, lon, alt = fix.v[:, 0], fix.v[:, 1], fix.v[:, 2]
    found = []
    for j in jump_glitches(fix.t, lat, lon, alt, limits.max_jump_speed_mps, first_good):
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
            found.append(Glitch(float(fix.t[i]), "position_z", text + "; its altitude is left "
                                "out of the barometer's anchor (position_z is the barometer's)",
                                "warning"))
        else:
            found.append(Glitch(float(fix.t[i]), column, text + "; the fix is left out",
                                "error"))
    return found


def _fix_gaps(fix_t: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(n,) bool: rows whose neighbouring fixes lie within MAX_FIX_GAP_S of each other."""
    k = np.clip(np.searchsorted(fix_t, t), 1, len(fix_t) - 1)
    return (fix_t[k] - fix_t[k - 1]) <= MAX_FIX_GAP_S


def _altitude(ch: LogChannels, fix: Series, alt_ok: np.ndarray, t: np.ndarray,
              sources: dict[str, str], offset: float | None) -> tuple[np.ndarray, float | None]:
    """position_z: the barometric height anchored at the GPS altitude (GPS altitude drifts by
    metres against it; `offset`: the anchor an earlier take found), else the GPS altitude."""
    if ch.height is None or len(ch.height) < 2:
        sources["position_z"] = f"{fix.source} altitude (no barometer in the log)"
        return fix.at(t)[:, 2], None
    baro_at_fix = ch.height.at(fix.t[alt_ok])
    if offset is None:
        offset = float(np.median(fix.v[alt_ok, 2] - baro_at_fix))
    rms = float(np.sqrt(np.mean((fix.v[alt_ok, 2] - baro_at_fix - offset) ** 2)))
    sources["position_z"] = (f"{ch.height.source} (barometric height) anchored at the "
                             f"{fix.source} altitude: median offset {offset:.2f} m, the fixes' "
                             f"altitude against it {rms:.2f} m RMS")
    return ch.height.at(t) + offset, offset


class StreamRows:
    """The CMU step table of channels that grow (module docstring): `take` gives the rows that
    no later sample can change and that no earlier take gave, numbered on from them."""

    def __init__(self, limits: Limits | None = None, wait_s: float = 2.0) -> None:
        self.limits = limits or Limits()
        self.wait_s = wait_s        # how long a row waits for a battery or wind sample
        self.start: float | None = None   # every channel the rows need has begun by then
        self.last = -np.inf         # the last row given (log time)
        self.scanned = -np.inf      # the attitude stamps the row clock has looked at
        self.kept = -np.inf         # the last stamp it kept (thinning to MAX_ROW_HZ)
        self.t0: float | None = None      # the first row's time: `time` counts from it
        self.rows = 0               # rows given
        self.judged = -np.inf       # fixes up to this time are judged
        self.ref = -np.inf          # the last fix no jump was found at: the next one's reference
        self.bad: set[float] = set()      # fixes left out (their times)
        self.alt_bad: set[float] = set()  # fixes whose altitude is left out of the anchor
        self.offset: float | None = None  # the barometer's anchor
        self.cells: int | None = None
        self.cells_how = ""

    def forget(self, before: float) -> None:
        """Drop what is kept of fixes before this time (a stream's pruned messages)."""
        self.bad = {t for t in self.bad if t >= before}
        self.alt_bad = {t for t in self.alt_bad if t >= before}

    def _fixes(self, ch: LogChannels, baro: bool) -> tuple[Series, np.ndarray, list[Glitch]]:
        """The good fixes, a mask of those whose altitude is good, and the jumps found among
        the fixes not judged before (each judged once, from the last good fix before it)."""
        fix = require(ch.file, ch.fix, "GPS fixes", "at least two fixes with a 3-D lock")
        if self.bad:
            keep = ~np.isin(fix.t, np.fromiter(self.bad, float))
            fix = Series(fix.t[keep], fix.v[keep], fix.source)
        a = int(np.searchsorted(fix.t, self.ref))   # the reference, or every fix at first
        new = fix.t > self.judged
        found = [g for g in _fix_glitches(Series(fix.t[a:], fix.v[a:], fix.source),
                                          self.limits, baro, first_good=a < len(fix)
                                          and fix.t[a] == self.ref)
                 if g.time > self.judged]
        flagged = {g.time for g in found}
        self.bad |= {g.time for g in found if g.severity == "error"}
        self.alt_bad |= {g.time for g in found if g.severity == "warning"}
        clean = fix.t[new & ~np.isin(fix.t, np.fromiter(flagged, float))]
        if len(clean):
            self.ref = float(clean[-1])
        if new.any():
            self.judged = float(fix.t[-1])
        keep = ~np.isin(fix.t, np.fromiter(self.bad, float))
        fix = Series(fix.t[keep], fix.v[keep], fix.source)
        return fix, ~np.isin(fix.t, np.fromiter(self.alt_bad, float)), found

    def _until(self, ch: LogChannels, fix: Series, complete: bool) -> float:
        """The last time a row may have: where every channel it reads has a settled sample at or
        after it (a whole log: where the last of those the rows need ends; a battery or wind
        sample is held at the ends, and waited for at most wait_s)."""
        if complete:   # as the log's fixes end, glitches included
            return min(ch.attitude_t[-1], *(s.t[-1] for s in (ch.fix, ch.velocity, ch.gyro,
                                                               ch.accel)))
        until = min(ch.attitude_t[-1], *(s.settled() for s in (fix, ch.velocity, ch.gyro,
                                                                ch.accel)))
        for s in (ch.battery, ch.wind):
            if s is not None and s.settled() > until - self.wait_s:
                until = min(until, s.settled())
        return until

    def _clock(self, ch: LogChannels, until: float) -> np.ndarray:
        """The attitude's stamps after those scanned, up to `until`, thinned to MAX_ROW_HZ
        (a stamp is kept when 1 / MAX_ROW_HZ has passed since the last kept)."""
        ta = ch.attitude_t
        t = ta[(ta >= self.start) & (ta > self.scanned) & (ta <= until)]
        keep, last = [], self.kept
        min_dt = 1.0 / MAX_ROW_HZ - 1e-6
        for i, ti in enumerate(t.tolist()):
            if last == -np.inf or ti - last >= min_dt:
                keep.append(i)
                last = ti
        return t[keep]

    def take(self, ch: LogChannels, complete: bool = False) -> LogTable | None:
        """The new rows (None when there are none yet); `complete`: the channels are all there
        will be (a whole log), so every row up to their end is given, and a log without two
        rows is a DataError naming what it lacks."""
        baro = ch.height is not None and len(ch.height) >= 2
        fix, alt_ok, found = self._fixes(ch, baro)
        # the rows start where every channel they need has begun (the log's first fix, a
        # glitch or not)
        needed = [ch.fix.t, ch.velocity.t, ch.gyro.t, ch.accel.t, ch.attitude_t]
        if min(len(t) for t in needed) == 0:
            if complete:
                raise DataError(ch.file, self._overlap(ch))
            return None
        start = max(t[0] for t in needed) if self.start is None else self.start
        until = self._until(ch, fix, complete)
        scanned, kept, self.start = self.scanned, self.kept, start
        t = self._clock(ch, until)
        if complete and self.t0 is None and len(t) < 2:
            raise DataError(ch.file, self._overlap(ch))
        scan_to = float(t[-1]) if len(t) else scanned
        thinned_kept = scan_to if len(t) else kept
        t = t[_fix_gaps(fix.t, t)] if len(fix) > 1 else t[:0]
        if self.t0 is None and len(t) < 2:   # the first rows: two at least (the IMU's interval)
            self.scanned, self.kept = scanned, kept
            if complete:
                raise DataError(ch.file, f"no two rows with fixes ({fix.source}) within "
                                         f"{MAX_FIX_GAP_S:g} s of each other: expected a GPS "
                                         "lock")
            return None
        self.scanned, self.kept = scan_to, thinned_kept
        if not len(t):
            return None
        out = self._table(ch, fix, alt_ok, found, t)
        self.rows += len(t)
        self.last = float(t[-1])
        return out

    def _overlap(self, ch: LogChannels) -> str:
        return (f"the attitude ({ch.attitude_source}), the fixes ({ch.fix.source}), the "
                "velocity and the IMU do not overlap in time: expected a log with all of them "
                "over the same flight")

    def _table(self, ch: LogChannels, fix: Series, alt_ok: np.ndarray, found: list[Glitch],
               t: np.ndarray) -> LogTable:
        """The CMU columns at the rows' times `t`."""
        first = self.t0 is None
        if first:
            self.t0 = float(t[0])
        sources = {"position_x, position_y": f"{fix.source} longitude, latitude "
                                             f"({fix.rate_hz():.1f} Hz, {len(fix)} fixes)"}
        pos = fix.at(t)
        alt, self.offset = _altitude(ch, fix, alt_ok, t, sources, self.offset)
        i = np.searchsorted(ch.attitude_t, t)
        att = ch.attitude[np.clip(i, 0, len(ch.attitude_t) - 1)]
        exact = ch.attitude_t[np.clip(i, 0, len(ch.attitude_t) - 1)] == t
        if not exact.all():   # only where the clock is not the attitude's own
            att = Slerp(ch.attitude_t, ch.attitude)(np.clip(t, ch.attitude_t[0],
                                                            ch.attitude_t[-1]))
        q = cmu_quaternion(att)
        att_hz = Series(ch.attitude_t, ch.attitude_t, "").rate_hz()
        att_hz = min(att_hz, MAX_ROW_HZ)
        sources["orientation"] = f"{ch.attitude_source} ({att_hz:.1f} Hz, the row clock)"
        vel = cmu_body_velocity(att, ch.velocity.at(t))
        sources["velocity"] = f"{ch.velocity.source} ({ch.velocity.rate_hz():.1f} Hz)"
        out = {"time": t - self.t0}
        zeros = np.zeros(len(t))
        if ch.wind is not None:
            w = ch.wind.at(t)
            out["wind_speed"] = np.hypot(w[:, 0], w[:, 1])
            out["wind_angle"] = bearing_deg(w[:, 0], w[:, 1])
            sources["wind"] = ch.wind.source
        else:
            out["wind_speed"], out["wind_angle"] = zeros, zeros
        if ch.battery is not None:
            b = ch.battery.at(t)
            out["battery_voltage"], out["battery_current"] = b[:, 0], b[:, 1]
            if not self.cells:   # once: a stream's from its first rows
                self.cells, self.cells_how = ch.cells, "the log's parameter"
                if not self.cells:
                    self.cells = max(1, round(float(b[:, 0].max()) / FULL_CELL_V))
                    self.cells_how = (f"estimated from its highest voltage at {FULL_CELL_V:g} V "
                                      "a cell")
            sources["battery"] = (f"{ch.battery.source}, a {self.cells}-cell pack "
                                  f"({self.cells_how})")
            ch.cells = self.cells
        else:
            out["battery_voltage"], out["battery_current"] = zeros, zeros
        out["position_x"], out["position_y"], out["position_z"] = pos[:, 1], pos[:, 0], alt
        for j, c in enumerate(("x", "y", "z", "w")):
            out[f"orientation_{c}"] = q[:, j]
        for j, c in enumerate("xyz"):
            out[f"velocity_{c}"] = vel[:, j]
        before = None if first else self.last
        g, a = ch.gyro.mean_since(t, before), ch.accel.mean_since(t, before)
        sources["angular"] = (f"{ch.gyro.source} ({ch.gyro.rate_hz():.0f} Hz, the mean over "
                              "each row)")
        sources["linear_acceleration"] = (f"{ch.accel.source} ({ch.accel.rate_hz():.0f} Hz, the "
                                          "mean over each row)")
        for j, c in enumerate("xyz"):
            out[f"angular_{c}"] = g[:, j]
            out[f"linear_acceleration_{c}"] = a[:, j]
        # one float64 block: a fraction of a dict of columns' cost, a stream takes rows often
        table = pd.DataFrame(np.column_stack([out[c] for c in FLIGHT_COLUMNS]),
                             columns=list(FLIGHT_COLUMNS))
        glitches: dict[int, tuple[str, str]] = {}
        warnings: list[tuple[int, str, str]] = []
        for gl in found:   # the row at its time, numbered over every take
            row = self.rows + int(min(np.searchsorted(t, gl.time), len(t) - 1)) + 1
            if gl.severity == "error":
                glitches.setdefault(row, (gl.column, gl.message))
            else:
                warnings.append((row, gl.column, gl.message))
        missing = {k: v for k, v in ch.missing.items() if k in GROUPS}
        # the choices travel with the table too (pandas attrs), for whoever holds only the
        # frame
        table.attrs.update({"log": ch.what, "sources": dict(sources), "missing": dict(missing),
                            "cells": self.cells})
        return LogTable(table, sources, missing, glitches, ch.what, list(ch.notes), self.cells,
                        warnings)


def to_table(ch: LogChannels, limits: Limits | None = None) -> LogTable:
    """The CMU per-flight table of a log's channels (see the module docstring): one complete
    take of `StreamRows`."""
    out = StreamRows(limits).take(ch, complete=True)
    assert out is not None   # a complete take gives the rows or raises
    return out
