"""Checks of CMU flight CSVs and parameters.csv that collect every problem, not just the first.

`check_flight` streams a file into columns (`mlfst.data.columns`, through the one reader of
telemetry text, `mlfst.data.reader`) and `check_columns` checks them, returning the table with
a list of `Problem` records (file, row, column, problem, severity). `check_parameters` and
`plan_folder` (a folder against its parameters.csv) are in `mlfst.data.folder`;
`validate_paths` is `mlfst validate`. `read_flight` / `read_parameters` (the first problem as a
`DataError`) and the prepare stage use the same checks, so they never disagree.

The row rules are those the monitor applies to each live row (`mlfst.data.plausibility`):
finite numbers, coordinates in range and a GPS fix, time strictly increasing and not far ahead
of the last good row, the physically possible, height within data.plausibility.height_m of the
ground. A row that breaks one is an error of kind "glitch" (validate rejects the file, prepare
may drop the row instead, data.on_glitch) but for a cell that is not a number, a coordinate out
of range or a cut line, which are errors of the file. Severity "warning" (a gap in time, an
unknown column) does not make a file unusable; prepare splits the flight into segments at a
gap. Trailing blank lines are harmless and accepted; a blank line between rows is an error. Row
numbers are file lines: the header is line 1.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from mlfst.data.columns import Parsed, parse_flight
from mlfst.data.folder import (  # noqa: F401 (re-exported: validate is where readers look)
    FolderPlan,
    check_parameter_rows,
    check_parameters,
    plan_folder,
)
from mlfst.data.plausibility import (
    NO_FIX_MESSAGE,
    Check,
    Limits,
    airborne_start,
    bad_latitude,
    bad_longitude,
    bounds_message,
    failing,
    for_pack,
    height_bounds,
    height_outside,
    jump_column,
    jump_glitches,
    jump_message,
    no_fix,
    row_checks,
    time_glitches,
    time_message,
)
from mlfst.data.problems import Checked, Problem, capped
from mlfst.data.schema import FLIGHT_COLUMNS, DataError
from mlfst.data.units import unit_problems


@dataclass(frozen=True)
class FlightRules:
    """What a usable flight is, from the config (defaults: the checks that need no config).

    min_steps: one window plus horizon (windows.ws + windows.hs) on the resample_hz grid.
    site: {"lat": [lo, hi], "lon": [lo, hi], "alt": [lo, hi] (optional)}, the area the flights
    are expected in (data.site); it is what tells latitude and longitude swapped from plausible
    coordinates elsewhere. limits: data.plausibility, the physically possible.
    """

    max_gap_s: float = 1.0
    hz: float = 10.0
    min_steps: int | None = None
    site: Mapping[str, Sequence[float]] | None = None
    limits: Limits = field(default_factory=Limits)

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any], use_site: bool = True) -> FlightRules:
        data, win = cfg["data"], cfg.get("windows")
        return cls(max_gap_s=float(data["max_gap_s"]), hz=float(data["resample_hz"]),
                   min_steps=int(win["ws"]) + int(win["hs"]) if win else None,
                   site=data.get("site") if use_site else None,
                   limits=Limits.from_config(data))


# --- the time axis (shared with prepare's resampling) -----------------------------------------

def segment_bounds(t: np.ndarray, max_gap_s: float) -> list[tuple[int, int]]:
    """Row ranges [start, stop) between gaps longer than max_gap_s."""
    cuts = np.flatnonzero(np.diff(t) > max_gap_s) + 1
    edges = [0, *cuts.tolist(), len(t)]
    return list(itertools.pairwise(edges))


def round6(x: np.ndarray) -> np.ndarray:
    """`round(x, 6)` elementwise: np.round where the two agree, round() where x * 1e6 lies
    within rounding error of a half-way point (the only place where they can differ)."""
    y = x * 1e6
    out = np.rint(y) / 1e6
    near = np.abs(y - np.floor(y) - 0.5) <= 4 * np.spacing(np.abs(y))
    for i in np.flatnonzero(near).tolist():
        out[i] = round(float(x[i]), 6)
    return out


def grid_ranges(t0: np.ndarray, t1: np.ndarray, hz: float) -> tuple[np.ndarray, np.ndarray]:
    """First and last k of the grid times k / hz inside [t0, t1], for arrays of intervals;
    rounding to 6 decimals keeps the grid exact on the logged 0.01 s clock."""
    return (np.ceil(round6(t0 * hz)).astype(np.int64),
            np.floor(round6(t1 * hz)).astype(np.int64))


def uniform_grid(t0: float, t1: float, hz: float) -> np.ndarray:
    """Times k / hz inside [t0, t1] (`grid_ranges` of one interval)."""
    k0, k1 = grid_ranges(np.array([t0], np.float64), np.array([t1], np.float64), hz)
    return np.arange(int(k0[0]), int(k1[0]) + 1) / hz






def _check_gaps(file: str, t: np.ndarray, lines: np.ndarray, max_gap_s: float) -> list[Problem]:
    """A warning per gap longer than max_gap_s between rows in time order."""
    dt = np.diff(t)
    gap = np.flatnonzero(dt > max_gap_s)
    return capped(file, lines[1:][gap].tolist(), "time",
                  lambda i, r: f"gap of {dt[gap[i]]:.2f} s after time {t[gap[i]]:g} (over "
                               f"data.max_gap_s = {max_gap_s:g} s): a new segment starts here",
                  severity="warning")


def _in(values: np.ndarray, bounds: Sequence[float]) -> np.ndarray:
    return (values >= bounds[0]) & (values <= bounds[1])


def _check_position(file: str, lon: np.ndarray, lat: np.ndarray, lines: np.ndarray,
                    site: Mapping[str, Sequence[float]] | None) -> list[Problem]:
    """position_x is longitude and position_y latitude (degrees)."""
    if len(lat) and no_fix(lat, lon).all():
        return [Problem(file, "no GPS fix: latitude and longitude are 0 in every row (a ground "
                              "test such as A1 to A3?): expected GPS positions")]
    bad_lat = np.flatnonzero(bad_latitude(lat))
    out = capped(file, lines[bad_lat].tolist(), "position_y",
                 lambda i, r: f"latitude {lat[bad_lat[i]]:g} is outside [-90, 90]"
                              + (f"; position_x = {lon[bad_lat[i]]:g} would be a latitude: "
                                 "latitude and longitude swapped? (position_y is latitude, "
                                 "position_x longitude)" if abs(lon[bad_lat[i]]) <= 90 else ""))
    bad_lon = np.flatnonzero(bad_longitude(lon))
    out += capped(file, lines[bad_lon].tolist(), "position_x",
                  lambda i, r: f"longitude {lon[bad_lon[i]]:g} is outside [-180, 180]")
    if site is None or out:
        return out
    fixed = ~no_fix(lat, lon)
    lat, lon, lines = lat[fixed], lon[fixed], lines[fixed]
    inside = _in(lat, site["lat"]) & _in(lon, site["lon"])
    swapped = ~inside & _in(lon, site["lat"]) & _in(lat, site["lon"])
    box = _site_box(site)
    if swapped.sum() * 2 > len(lat):
        i = int(np.flatnonzero(swapped)[0])
        return [Problem(file, f"latitude and longitude are swapped: position_y = {lat[i]:g} and "
                              f"position_x = {lon[i]:g} lie in the site only exchanged ({box}); "
                              "expected position_x = longitude, position_y = latitude",
                        row=int(lines[i]), column="position_y")]
    outside = np.flatnonzero(~inside)
    if len(outside) * 2 <= len(lat):  # a few fixes elsewhere: glitches (_check_plausibility)
        return out
    return out + capped(file, lines[outside].tolist(), "position_y",
                        lambda i, r: f"fix (latitude {lat[outside[i]]:g}, longitude "
                                     f"{lon[outside[i]]:g}) is outside the expected site ({box})",
                        kind="site")


def _site_box(site: Mapping[str, Sequence[float]]) -> str:
    return f"data.site: latitude {list(site['lat'])}, longitude {list(site['lon'])}"


Found = list[tuple[int, str, str]]   # (file line, column, problem) of glitch rows


def _check_plausibility(cols: Mapping[str, np.ndarray], lines: np.ndarray, rules: FlightRules,
                        ground: float | None, check_time: bool,
                        unchecked: Sequence[str] = ()) -> tuple[Found, Found]:
    """The glitch rows, in the order found, and the rows whose time restarts (errors).

    Only rows whose numbers and coordinates are valid are judged (the others are errors of
    their own), in the monitor's order: the checks a row passes on its own, then time from the
    last good row, the jump from the last good fix, and the height above the ground
    (`height_bounds`, from the first row that passes the rest).
    """
    lat, lon = cols["position_y"], cols["position_x"]
    ok = ~bad_latitude(lat) & ~bad_longitude(lon)
    for c in FLIGHT_COLUMNS:  # column by column: no (rows, 21) copy of a long flight
        ok &= np.isfinite(cols[c])
    idx = np.flatnonzero(ok)
    sub = dict(cols) if len(idx) == len(ok) else {c: cols[c][idx] for c in FLIGHT_COLUMNS}
    limits, site = rules.limits, rules.site
    la, lo = sub["position_y"], sub["position_x"]
    fixless = no_fix(la, lo)
    checks = [Check("position_y", fixless, lambda i: NO_FIX_MESSAGE)] if (
        fixless.any() and not fixless.all()) else []
    checks += row_checks(sub, limits, site.get("alt") if site else None, unchecked)
    if site is not None:
        lat_out, lon_out = ~_in(la, site["lat"]) & ~fixless, ~_in(lo, site["lon"]) & ~fixless
        if (lat_out | lon_out).sum() * 2 <= len(la):  # most outside: a site error instead
            def where(i: int) -> str:
                return (f"fix (latitude {la[i]:g}, longitude {lo[i]:g}) is outside the expected "
                        f"site ({_site_box(site)}): a glitch")

            checks += [Check("position_y", lat_out, where),
                       Check("position_x", lon_out & ~lat_out, where)]
    found: Found = []
    for i in np.flatnonzero(failing(checks, len(idx))).tolist():
        c = next(c for c in checks if c.bad[i])  # the first rule it breaks, as the monitor says
        found.append((int(lines[idx[i]]), c.column, c.describe(int(i))))
    keep = np.flatnonzero(~failing(checks, len(idx)))
    t, alt = sub["time"], sub["position_z"]
    restarts: Found = []
    if check_time:
        out = []
        for g in time_glitches(t[keep], limits.max_time_jump_s):
            row, ref = keep[g.row], keep[g.ref]
            text = time_message(g.verdict, float(t[row]), float(t[ref]),
                                f"row {int(lines[idx[ref]])}", limits.max_time_jump_s)
            if g.verdict == "restart":
                restarts.append((int(lines[idx[row]]), "time", text))
            else:
                found.append((int(lines[idx[row]]), "time", text))
                out.append(g.row)
        keep = np.delete(keep, out)
    if not restarts:  # the jump check needs time strictly increasing
        jumps = jump_glitches(t[keep], la[keep], lo[keep], alt[keep], limits.max_jump_speed_mps)
        for j in jumps:
            row, ref = keep[j.row], keep[j.ref]
            column = jump_column(la[ref], lo[ref], alt[ref], la[row], lo[row], alt[row])
            found.append((int(lines[idx[row]]), column, jump_message(
                j.speed, abs(float(t[row] - t[ref])), int(lines[idx[ref]]),
                limits.max_jump_speed_mps, column)))
        keep = np.delete(keep, [j.row for j in jumps])
    if len(keep):
        k0 = keep[0]
        speed = float(np.sqrt(sum(sub[c][k0] ** 2 for c in ("velocity_x", "velocity_y",
                                                              "velocity_z"))))
        a, b, what = height_bounds(float(alt[k0]), airborne_start(
            float(sub["battery_current"][k0]), speed, limits), ground, limits)
        what += f" (row {int(lines[idx[k0]])})" if ground is None else ""
        # the first row is the reference, not judged (as in the monitor, where it is the
        # drone's first fix)
        for i in keep[1:][height_outside(alt[keep[1:]], a, b)]:
            found.append((int(lines[idx[i]]), "position_z",
                          bounds_message(float(alt[i]), a, b, what, limits)))
    return found, restarts


def _glitch_problems(file: str, found: Found, kind: str | None = "glitch") -> list[Problem]:
    """The glitch rows as problems, capped per column as every other check is."""
    out = []
    for column in dict.fromkeys(c for _, c, _ in found):
        mine = sorted((r, m) for r, c, m in found if c == column)
        out += capped(file, [r for r, _ in mine], column, lambda i, r, mine=mine: mine[i][1],
                      kind=kind)  # type: ignore[arg-type]
    return out


def longest_segment_steps(t: np.ndarray, max_gap_s: float, hz: float) -> int:
    """Steps of the longest gap-free part after resampling, as prepare lays its grid."""
    return max((len(uniform_grid(t[a], t[b - 1], hz)) for a, b in segment_bounds(t, max_gap_s)),
               default=0)


def check_columns(parsed: Parsed, rules: FlightRules = FlightRules()) -> Checked:
    """Every problem of one flight's columns; the float table when there is none."""
    f, file = parsed.file, Path(parsed.file)
    problems = list(parsed.problems)
    if parsed.hopeless:
        return Checked(file, None, problems)
    if parsed.cells:   # a log's pack: the voltage range per cell
        rules = dataclasses.replace(rules, limits=for_pack(rules.limits, parsed.cells))
    cols, lines = parsed.cols, parsed.lines
    units = unit_problems(f, cols, rules.site, rules.hz)
    problems += units
    time_ok = not any(p.column == "time" for p in units)
    if "position_x" in cols and "position_y" in cols:
        lon, lat = cols["position_x"], cols["position_y"]
        ok = np.isfinite(lon) & np.isfinite(lat)
        problems += _check_position(f, lon[ok], lat[ok], lines[ok], rules.site)
    glitches: dict[int, str] = {}
    if len(cols) == len(FLIGHT_COLUMNS):
        found, restarts = _check_plausibility(cols, lines, rules, parsed.ground, time_ok,
                                              parsed.missing)
        # a log reader's glitches (a GPS fix it left out): rows of its table
        found += [(row, column, message) for row, (column, message) in parsed.glitches.items()]
        problems += _glitch_problems(f, found) + _glitch_problems(f, restarts, None)
        for row, column, message in sorted(found):
            glitches.setdefault(row, f"column '{column}': {message}")
    bad = set(glitches) | {p.row for p in problems if p.severity == "error" and p.row}
    if "time" in cols and time_ok:
        t = cols["time"]
        good = np.isfinite(t) & ~np.isin(lines, np.fromiter(bad, np.int64, len(bad)))
        if (np.diff(t[good]) > 0).all():
            problems += _check_gaps(f, t[good], lines[good], rules.max_gap_s)
    if any(p.severity == "error" for p in problems):
        return Checked(file, None, problems, glitches)
    if rules.min_steps:
        n = longest_segment_steps(cols["time"], rules.max_gap_s, rules.hz)
        if n < rules.min_steps:
            problems.append(Problem(
                f, f"too short: its longest gap-free part gives {n} steps at {rules.hz:g} Hz, "
                   f"expected at least one window plus horizon (windows.ws + windows.hs = "
                   f"{rules.min_steps} steps)", column="time"))
            return Checked(file, None, problems)
    return Checked(file, pd.DataFrame({c: cols[c] for c in FLIGHT_COLUMNS}), problems)


def check_flight(path: str | Path, rules: FlightRules = FlightRules(),
                 drop_glitches: bool = False) -> Checked:
    """Read and check one flight CSV. With `drop_glitches`, a flight whose only errors are a
    few glitch rows (data.plausibility.max_glitch_fraction) is checked again without them: its
    table leaves them out and `dropped` lists them."""
    parsed = parse_flight(path)
    checked = check_columns(parsed, rules)
    glitches = checked.glitches
    if (not drop_glitches or checked.ok or not glitches
            or any(p.kind != "glitch" for p in checked.errors)):
        return checked
    most = rules.limits.max_glitch_rows(parsed.rows)
    if len(glitches) > most:
        fraction = rules.limits.max_glitch_fraction
        checked.problems.insert(0, Problem(  # first: the reason the flight is skipped
            str(path), f"{len(glitches)} rows are physically impossible, more than "
                       f"data.plausibility.max_glitch_fraction = {fraction:g} of its "
                       f"{parsed.rows} rows allows to drop ({most}): a column is wrong, not a "
                       "row or two"))
        return checked
    again = check_columns(parsed.without(set(glitches)), rules)
    again.dropped = dict(glitches)
    return again


# --- mlfst validate ----------------------------------------------------------------------------

def validate_paths(paths: Sequence[str | Path], rules: FlightRules = FlightRules(),
                   routes: Sequence[str] | None = None) -> dict[str, list[Problem]]:
    """Every problem per file (an empty list: usable) of flight CSVs, parameters.csv or folders."""
    out: dict[str, list[Problem]] = {}
    for path in map(Path, paths):
        if path.is_dir():
            try:
                plan = plan_folder(path, routes)
            except DataError as exc:
                out.setdefault(exc.file, []).append(Problem(exc.file, exc.problem, exc.row,
                                                            exc.column))
                continue
            if plan.params is not None:
                out[str(plan.params_file)] = []
            for p in plan.problems:
                out.setdefault(p.file, []).append(p)
            for fid in plan.chosen:
                out[str(plan.files[fid])] = check_flight(plan.files[fid], rules).problems
        elif path.name == "parameters.csv":
            out[str(path)] = check_parameters(path).problems
        else:
            out[str(path)] = check_flight(path, rules).problems
    return out


PREFIX = {"warning": "warning: ", "note": "note: "}


def format_report(results: Mapping[str, list[Problem]]) -> tuple[str, bool]:
    """The per-file lines `mlfst validate` prints, and whether every file is usable."""
    lines, usable = [], 0
    for file, problems in results.items():
        errors = [p for p in problems if p.severity == "error"]
        usable += not errors
        lines.append(f"{'OK  ' if not errors else 'BAD '} {file}")
        lines += [f"     {PREFIX.get(p.severity, '')}{p.describe()}" for p in problems]
    lines.append(f"{usable} of {len(results)} file(s) usable")
    return "\n".join(lines), usable == len(results)


# --- readers: the first problem as a DataError ---------------------------------------------------

def _first_error_or(checked: Checked) -> pd.DataFrame:
    """The checked table, or a DataError for the first problem (saying how many more there are)."""
    if checked.errors:
        first, n = checked.errors[0], len(checked.errors) - 1
        more = f" (and {n} more problem(s): mlfst validate {first.file})" if n else ""
        raise DataError(first.file, first.problem + more, row=first.row, column=first.column)
    assert checked.table is not None
    return checked.table


def read_flight(path: str | Path) -> pd.DataFrame:
    """One flight as float64 columns, validated: numeric, finite, time strictly increasing.

    Raises a DataError for the first problem that `check_flight` finds (it collects all of
    them). Row numbers in messages are file lines (the header is line 1).
    """
    return _first_error_or(check_flight(path))


def read_parameters(path: str | Path) -> pd.DataFrame:
    """parameters.csv indexed by flight id (int), one row per flight; any problem is an error.

    The prepare stage uses `check_parameters`, where one bad row costs one flight.
    """
    return _first_error_or(check_parameters(path)).drop(columns="_row")
