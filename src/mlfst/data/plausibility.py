"""Physically impossible telemetry: the limits (data.plausibility) and the rows that break them.

A glitch is one row that no DJI M100 could have logged: a speed, acceleration or angular rate
beyond the limits, an altitude outside data.site.alt or too far from the first fix, or a fix
that the previous one could not reach in the time between them. Real GNSS logs have the odd
such row; it is one row that is wrong, not the flight.

Pure functions of arrays. `row_checks` needs nothing but the row (validate, and the monitor
before a row can become a drone's first fix); `jump_glitches` (a whole file) and `jump_speed`
(one row on, the monitor) compare a fix with the last good one; `height_glitches` compares the
altitude with the first good fix. validate reports them, prepare drops them (data.on_glitch),
the monitor skips them.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

# what a glitch row costs: the row (prepare drops it and records it), the flight, or the stage
GLITCH_POLICIES = ("drop_row", "skip_flight", "error")
EARTH_RADIUS_M = 6_371_008.8  # mean radius: a jump's length needs metres, not millimetres


@dataclass(frozen=True)
class Limits:
    """data.plausibility. The defaults are those of conf/data (they apply without a project)."""

    max_speed_mps: float = 40.0           # |logged velocity|
    max_jump_speed_mps: float = 60.0      # distance between fixes / the time between them
    max_acceleration_mps2: float = 50.0   # |logged linear acceleration|, gravity included
    max_angular_rate_rps: float = 10.0    # |logged angular velocity|
    # altitude relative to the ground: the drone's ground altitude when known (a ground_alt
    # column, the monitor's --ground-alt), else its first fix when that is on the ground
    # (`height_bounds`)
    height_m: tuple[float, float] = (-50.0, 500.0)
    # the logged quaternion's length (a zero one has no orientation; renormalised otherwise)
    quaternion_norm: tuple[float, float] = (0.5, 1.5)
    battery_voltage_v: tuple[float, float] = (18.0, 26.4)  # the 6S pack: 3.0 to 4.4 V a cell
    battery_current_a: tuple[float, float] = (-50.0, 200.0)
    wind_speed_mps: tuple[float, float] = (0.0, 60.0)
    max_glitch_fraction: float = 0.01     # more glitch rows than this: the flight is bad
    # a stamp further ahead of the last good row than this is a glitch (a day ahead), unless
    # RESYNC_ROWS rows in a row follow it (the log went on after a pause)
    max_time_jump_s: float = 60.0
    # data.airborne.min_current_a: a first row drawing this much is in the air (not a plausibility
    # key; from_config reads it from data.airborne)
    lift_current_a: float = 10.0

    @classmethod
    def from_config(cls, data: Mapping[str, Any]) -> Limits:
        """From the data config; keys it lacks (an older checkpoint's) keep the defaults."""
        p = dict(data.get("plausibility") or {})
        for key, value in p.items():
            if isinstance(value, Sequence) and not isinstance(value, str):
                p[key] = tuple(float(v) for v in value)
        unknown = set(p) - set(cls.__dataclass_fields__) | ({"lift_current_a"} & set(p))
        if unknown:
            raise ValueError(f"data.plausibility has unknown key(s) {sorted(unknown)}: expected "
                             f"{', '.join(cls.__dataclass_fields__)}")
        lift = (data.get("airborne") or {}).get("min_current_a")
        if lift is not None:
            p["lift_current_a"] = float(lift)
        return cls(**p)

    def max_glitch_rows(self, rows: int) -> int:
        """The most glitch rows prepare drops from a flight of `rows` rows (at least one)."""
        return max(1, int(self.max_glitch_fraction * rows))


LIMIT_CELLS = 6   # the pack data.plausibility.battery_voltage_v is for (the M100's 6S)


def for_pack(limits: Limits, cells: int | None) -> Limits:
    """The limits with the battery voltage range scaled from the 6S pack to `cells` cells (a
    log's own pack: 3S, 4S, ...); unchanged for None."""
    if not cells or cells == LIMIT_CELLS:
        return limits
    lo, hi = limits.battery_voltage_v
    return dataclasses.replace(limits, battery_voltage_v=(lo * cells / LIMIT_CELLS,
                                                          hi * cells / LIMIT_CELLS))


def glitch_policy(data: Mapping[str, Any]) -> str:
    policy = str(data.get("on_glitch", "drop_row"))
    if policy not in GLITCH_POLICIES:
        raise ValueError(f"data.on_glitch is {policy!r}: expected one of "
                         f"{', '.join(GLITCH_POLICIES)}")
    return policy


class Check(NamedTuple):
    """One plausibility check over many rows: where it fails, and what to say about row i."""

    column: str
    bad: np.ndarray                   # (N,) bool
    describe: Callable[[int], str]    # the message for row index i (where bad[i])


# (columns, the Limits field, unit, what it is), the norm of each vector against one limit
VECTORS: tuple[tuple[tuple[str, ...], str, str, str], ...] = (
    (("velocity_x", "velocity_y", "velocity_z"), "max_speed_mps", "m/s", "speed"),
    (("linear_acceleration_x", "linear_acceleration_y", "linear_acceleration_z"),
     "max_acceleration_mps2", "m/s^2", "acceleration"),
    (("angular_x", "angular_y", "angular_z"), "max_angular_rate_rps", "rad/s", "angular rate"),
)


def _vector_check(cols: Mapping[str, np.ndarray], names: tuple[str, ...], limit: float,
                  field_name: str, unit: str, what: str) -> list[Check]:
    v = np.column_stack([cols[c] for c in names])
    with np.errstate(over="ignore", invalid="ignore"):
        norm = np.sqrt(np.sum(v * v, axis=1))
    bad = ~(norm <= limit)  # NaN or an overflow to inf fails too
    if not bad.any():
        return []
    # blamed on the component that carries it, so the message names the column to look at
    biggest = np.argmax(np.abs(np.nan_to_num(v, nan=np.inf)), axis=1)
    by_column = []
    for j, name in enumerate(names):
        mask = bad & (biggest == j)
        if mask.any():
            by_column.append(Check(name, mask, lambda i, name=name: (
                f"{what} {norm[i]:.4g} {unit} ({name} = {cols[name][i]:.4g}) is over "
                f"data.plausibility.{field_name} = {limit:g} {unit}: physically impossible "
                "for the drone, a glitch")))
    return by_column


# (column, the Limits field, unit, what it is): a logged value against a range
RANGES: tuple[tuple[str, str, str, str], ...] = (
    ("battery_voltage", "battery_voltage_v", "V", "battery voltage"),
    ("battery_current", "battery_current_a", "A", "battery current"),
    ("wind_speed", "wind_speed_mps", "m/s", "wind speed"),
)
QUATERNION = ("orientation_x", "orientation_y", "orientation_z", "orientation_w")


def _range_check(column: str, values: np.ndarray, bounds: Sequence[float], field_name: str,
                 unit: str, what: str) -> list[Check]:
    lo, hi = float(bounds[0]), float(bounds[1])
    bad = ~((values >= lo) & (values <= hi))
    if not bad.any():
        return []
    return [Check(column, bad, lambda i: (
        f"{what} {values[i]:.6g} {unit} is outside data.plausibility.{field_name} "
        f"[{lo:g}, {hi:g}] {unit}: physically impossible, a glitch"))]


def row_checks(cols: Mapping[str, np.ndarray], limits: Limits,
               alt_range: Sequence[float] | None = None,
               unchecked: Collection[str] = ()) -> list[Check]:
    """The checks a row passes or fails on its own (`cols`: the FLIGHT_COLUMNS as arrays);
    `alt_range` is data.site.alt, the altitudes (position_z, m) the site's flights lie in;
    `unchecked`: columns a log does not have (zeros: no battery monitor, no anemometer), whose
    range is not checked."""
    out: list[Check] = []
    for names, field_name, unit, what in VECTORS:
        out += _vector_check(cols, names, float(getattr(limits, field_name)), field_name, unit,
                             what)
    q = np.column_stack([cols[c] for c in QUATERNION])
    with np.errstate(over="ignore", invalid="ignore"):
        norm = np.sqrt(np.sum(q * q, axis=1))
    out += _range_check("orientation_w", norm, limits.quaternion_norm, "quaternion_norm", "",
                        "the orientation quaternion's length")
    for column, field_name, unit, what in RANGES:
        if column in unchecked:
            continue
        out += _range_check(column, cols[column], getattr(limits, field_name), field_name, unit,
                            what)
    if alt_range is not None:
        alt = cols["position_z"]
        lo, hi = float(alt_range[0]), float(alt_range[1])
        bad = ~((alt >= lo) & (alt <= hi))
        if bad.any():
            out.append(Check("position_z", bad, lambda i: (
                f"altitude {alt[i]:.6g} m is outside data.site.alt [{lo:g}, {hi:g}] m: "
                "a glitch")))
    return out


def failing(checks: Sequence[Check], n: int) -> np.ndarray:
    """(n,) bool: rows that fail any of the checks."""
    bad = np.zeros(n, dtype=bool)
    for c in checks:
        bad |= c.bad
    return bad


def first_failure(checks: Sequence[Check], i: int) -> str:
    """The message of the first check that row i fails, with its column."""
    c = next(c for c in checks if c.bad[i])
    return f"column '{c.column}': {c.describe(i)}"


def ground_distance(lat0: np.ndarray, lon0: np.ndarray, lat1: np.ndarray, lon1: np.ndarray,
                    ) -> np.ndarray:
    """Metres between fixes on a sphere (haversine): exact enough for a limit."""
    p0, p1 = np.deg2rad(lat0), np.deg2rad(lat1)
    h = (np.sin((p1 - p0) / 2) ** 2
         + np.cos(p0) * np.cos(p1) * np.sin(np.deg2rad(lon1 - lon0) / 2) ** 2)
    return 2 * EARTH_RADIUS_M * np.arcsin(np.sqrt(np.clip(h, 0.0, 1.0)))


def jump_speed(t0: np.ndarray, lat0: np.ndarray, lon0: np.ndarray, alt0: np.ndarray,
               t1: np.ndarray, lat1: np.ndarray, lon1: np.ndarray, alt1: np.ndarray,
               ) -> np.ndarray:
    """Speed (m/s) that moving from fix 0 to fix 1 in the time between them takes."""
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        return np.hypot(ground_distance(lat0, lon0, lat1, lon1), alt1 - alt0) / (t1 - t0)


class Jump(NamedTuple):
    row: int        # index of the glitch row
    ref: int        # index of the good row it was compared with
    speed: float    # m/s


def jump_glitches(t: np.ndarray, lat: np.ndarray, lon: np.ndarray, alt: np.ndarray,
                  max_speed: float, first_good: bool = False) -> list[Jump]:
    """Fixes that the last good fix before them could not reach at max_speed (t strictly
    increasing). A fix that fails is not the next one's reference, so a single bad row is one
    record, not two; the first row is the glitch when it alone disagrees with the next two,
    unless `first_good` says it was judged good already (a live stream's fixes, judged a few at
    a time after the last good one)."""
    n = len(t)
    if n < 2:
        return []
    step = jump_speed(t[:-1], lat[:-1], lon[:-1], alt[:-1], t[1:], lat[1:], lon[1:], alt[1:])
    if (step <= max_speed).all():  # every real flight: no scan
        return []
    out, last = [], 0
    if (not first_good and not step[0] <= max_speed
            and (n < 3 or step[1] <= max_speed)):
        out.append(Jump(0, 1, float(step[0])))
        last = 1
    for i in range(last + 1, n):
        s = float(jump_speed(t[last], lat[last], lon[last], alt[last], t[i], lat[i], lon[i],
                             alt[i])) if i != last + 1 else float(step[i - 1])
        if s <= max_speed:
            last = i
        else:
            out.append(Jump(i, last, s))
    return out


def jump_column(lat0: float, lon0: float, alt0: float, lat1: float, lon1: float,
                alt1: float) -> str:
    """The position column a jump is mostly in: position_z (altitude), position_y (latitude)
    or position_x (longitude)."""
    up = abs(alt1 - alt0)
    north = float(ground_distance(lat0, lon0, lat1, lon0))
    east = float(ground_distance(lat1, lon0, lat1, lon1))
    return max((up, "position_z"), (north, "position_y"), (east, "position_x"))[1]


def jump_message(speed: float, dt: float, ref_line: int, limit: float, column: str) -> str:
    metres = speed * dt if math.isfinite(speed) else math.inf
    what = {"position_z": "altitude", "position_y": "latitude", "position_x": "longitude"}[column]
    return (f"the fix jumps {metres:.4g} m ({what} mostly) in {dt:.3g} s from row {ref_line} "
            f"({speed:.4g} m/s, over data.plausibility.max_jump_speed_mps = {limit:g} m/s): a "
            "position glitch")


def height_glitches(alt: np.ndarray, alt0: float, height_m: Sequence[float]) -> np.ndarray:
    """(N,) bool: altitudes outside height_m of the first fix's altitude alt0."""
    u = alt - alt0
    return ~((u >= height_m[0]) & (u <= height_m[1]))


def height_message(alt: float, alt0: float, ref_line: int | None, height_m: Sequence[float]
                   ) -> str:
    where = f" (row {ref_line})" if ref_line is not None else ""
    return (f"altitude {alt:.6g} m is {alt - alt0:.4g} m from the first fix's {alt0:.6g} m"
            f"{where}, outside data.plausibility.height_m [{height_m[0]:g}, {height_m[1]:g}] m:"
            " a glitch")


# --- the position rules, elementwise: a flight file's rows, and each live row in the monitor ----

NO_FIX_DEG = 0.01  # |latitude| and |longitude| both under this (about 1 km of (0, 0)): no fix


def bad_latitude(lat: np.ndarray) -> np.ndarray:
    """Latitudes (position_y, degrees) outside [-90, 90]."""
    return np.abs(lat) > 90


def bad_longitude(lon: np.ndarray) -> np.ndarray:
    """Longitudes (position_x, degrees) outside [-180, 180]."""
    return np.abs(lon) > 180


def no_fix(lat: np.ndarray, lon: np.ndarray) -> np.ndarray:
    """Positions without a GPS fix: at or near (0, 0), a receiver's "no fix" (a real flight
    there would be in the Gulf of Guinea)."""
    return (np.abs(lat) < NO_FIX_DEG) & (np.abs(lon) < NO_FIX_DEG)


NO_FIX_MESSAGE = ("no GPS fix: latitude and longitude at or near (0, 0), a receiver's \"no "
                  "fix\" row; a glitch")


# --- the time rule: strictly increasing from the last good row, and not far ahead of it ------

RESYNC_ROWS = 10   # rejected stamps in a row that follow each other: the clock is theirs


def time_verdict(prev_t: float, t: float, max_ahead_s: float) -> str | None:
    """None when t follows prev_t (the last good row's time); else what is wrong: "repeat",
    "back" or "ahead" (more than max_ahead_s later)."""
    if t == prev_t:
        return "repeat"
    if t < prev_t:
        return "back"
    if t - prev_t > max_ahead_s:
        return "ahead"
    return None


def follow_run(run: tuple[float, int] | None, t: float, max_ahead_s: float
               ) -> tuple[float, int]:
    """The run of rejected stamps that follow each other, with t: (its latest time, length)."""
    if run is not None and 0 < t - run[0] <= max_ahead_s:
        return t, run[1] + 1
    return t, 1


class TimeGlitch(NamedTuple):
    row: int        # index of the row
    verdict: str    # "repeat", "back", "ahead", or "restart": a run of RESYNC_ROWS back
    ref: int        # index of the last good row before it


def time_glitches(t: np.ndarray, max_ahead_s: float, resync: int = RESYNC_ROWS
                  ) -> list[TimeGlitch]:
    """The rows whose time does not follow the last good row's (`time_verdict`), in order.

    A rejected row leaves the clock where the good rows left it, so one stamp a day ahead is
    one record, not every row after it. When `resync` rejected rows in a row follow each other,
    the clock is theirs: the row that completes a run ahead is good (the log went on after a
    pause). `resync` rows in a row behind it: the clock restarted (two logs in one?), verdict
    "restart" for the last of them, which validate names as an error of the file."""
    n = len(t)
    if n < 2:
        return []
    dt = np.diff(t)
    if ((dt > 0) & (dt <= max_ahead_s)).all():  # every real flight: no scan
        return []
    out: list[TimeGlitch] = []
    last, run, back = 0, None, 0
    for i in range(1, n):
        verdict = time_verdict(float(t[last]), float(t[i]), max_ahead_s)
        if verdict is None:
            last, run, back = i, None, 0
            continue
        if verdict == "ahead":  # only a run ahead moves the clock (as the monitor's)
            run = follow_run(run, float(t[i]), max_ahead_s)
            if run[1] >= resync:
                last, run = i, None
                continue
        else:
            run = None
            back += 1
            if back >= resync:  # the clock restarted: validate names it, the monitor skips
                out.append(TimeGlitch(i, "restart", last))
                last, back = i, 0
                continue
        out.append(TimeGlitch(i, verdict, last))
    return out


def time_message(verdict: str, t: float, prev_t: float, ref_line: int | str,
                 max_ahead_s: float) -> str:
    if verdict == "repeat":
        return (f"time {t:g} repeats the previous good row's timestamp (a duplicate timestamp):"
                " expected strictly increasing time")
    if verdict == "back":
        return (f"time {t:g} goes back in time from {prev_t:g} ({ref_line}): expected strictly "
                "increasing time")
    if verdict == "restart":
        return (f"time {t:g} goes back in time from {prev_t:g} ({ref_line}) and "
                f"{RESYNC_ROWS} rows in a row follow it: the clock restarted (two logs in one?)")
    return (f"time {t:g} is {t - prev_t:.6g} s after {prev_t:g} ({ref_line}), over "
            f"data.plausibility.max_time_jump_s = {max_ahead_s:g} s: a stamp far ahead, a glitch")


# --- height: above the ground, not above the first fix when that is in the air ---------------

AIRBORNE_SPEED_MPS = 1.0  # a first row moving this fast is in the air whatever it draws


def airborne_start(current_a: float, speed_mps: float, limits: Limits) -> bool:
    """Whether a first row is in the air: its motors draw lifting current, or it moves."""
    return bool(current_a >= limits.lift_current_a or speed_mps >= AIRBORNE_SPEED_MPS)


def height_bounds(alt0: float, airborne: bool, ground: float | None, limits: Limits
                  ) -> tuple[float, float, str]:
    """The absolute altitudes (m) a drone may log, and what they are relative to.

    height_m is relative to the ground: the ground altitude when it is known; else the first
    fix alt0 when that is on the ground; else, the first fix in the air somewhere between 0 and
    height_m[1] above the ground, the widest range that allows (so a drone joined mid-air may
    descend to its ground and land)."""
    lo, hi = limits.height_m
    if ground is not None and math.isfinite(ground):
        return ground + lo, ground + hi, f"the ground altitude {ground:.6g} m"
    if not airborne:
        return alt0 + lo, alt0 + hi, f"the first fix's {alt0:.6g} m (on the ground)"
    return (alt0 + lo - hi, alt0 + hi,
            f"the first fix's {alt0:.6g} m (in the air: the ground at most {hi:g} m below)")


def height_outside(alt: np.ndarray, lo: np.ndarray | float, hi: np.ndarray | float) -> np.ndarray:
    """(N,) bool: altitudes outside [lo, hi] (NaN fails too)."""
    return ~((alt >= lo) & (alt <= hi))


def bounds_message(alt: float, lo: float, hi: float, what: str, limits: Limits) -> str:
    a, b = limits.height_m
    return (f"altitude {alt:.6g} m is outside [{lo:.6g}, {hi:.6g}] m, data.plausibility."
            f"height_m [{a:g}, {b:g}] m from {what}: a glitch")
