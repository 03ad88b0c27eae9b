"""Checks of CMU flight CSVs and parameters.csv that collect every problem, not just the first.

Pure core: `check_flight_rows` and `check_parameter_rows` take the parsed text (header, and rows
with their file line numbers) and return the table with a list of `Problem` records (file, row,
column, problem, severity). `check_flight` / `check_parameters` read a file, `plan_folder`
cross-checks a folder against its parameters.csv, and `validate_paths` is `mlfst validate`.
`read_flight` / `read_parameters` (the first problem as a `DataError`) and the prepare
stage use the same checks, so they never disagree.

Severity "error" makes a file unusable; "warning" (a gap in time) does not, prepare splits the
flight into segments there. An error of kind "glitch" is one physically impossible row
(`mlfst.data.plausibility`): validate rejects the file, prepare may drop the row instead
(data.on_glitch). Trailing blank lines are harmless and accepted; a blank line between rows is
an error. Row numbers are file lines: the header is line 1.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from mlfst.data.plausibility import (
    Check,
    Limits,
    failing,
    height_glitches,
    height_message,
    jump_column,
    jump_glitches,
    jump_message,
    row_checks,
)
from mlfst.data.problems import (
    Checked,
    Problem,
    Rows,
    capped,
    check_header,
    is_blank,
    read_rows,
    row_shape,
)
from mlfst.data.schema import FLIGHT_COLUMNS, PARAMETER_COLUMNS, DataError, flight_id

NAN_WORDS = {"nan", "-nan", "+nan", "na", "n/a", "null", "none"}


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




def _numeric_column(file: str, name: str, text: pd.Series, lines: np.ndarray
                    ) -> tuple[np.ndarray, list[Problem]]:
    """A text column as float64 (NaN where bad), and a record per cell that is not finite."""
    stripped = text.str.strip()
    values = pd.to_numeric(stripped, errors="coerce").to_numpy(dtype=float, na_value=np.nan)
    bad = np.flatnonzero(~np.isfinite(values))

    def message(i: int, row: int) -> str:
        cell, v = stripped.iloc[bad[i]], values[bad[i]]
        if cell == "":
            return "empty cell: expected a finite number"
        if np.isinf(v):
            return f"'{cell}' is infinite: expected a finite number"
        if cell.lower() in NAN_WORDS:
            return f"'{cell}' is NaN: expected a finite number"
        return f"'{cell}' is not a number: expected a finite number"

    return values, capped(file, lines[bad].tolist(), name, message)


def _check_time(file: str, t: np.ndarray, lines: np.ndarray, max_gap_s: float) -> list[Problem]:
    dt = np.diff(t)
    later = lines[1:]
    repeat, back, gap = (np.flatnonzero(dt == 0), np.flatnonzero(dt < 0),
                         np.flatnonzero(dt > max_gap_s))
    out = capped(file, later[repeat].tolist(), "time",
                  lambda i, r: f"time {t[repeat[i] + 1]:g} repeats the previous row's timestamp "
                               "(a duplicate timestamp): expected strictly increasing time")
    out += capped(file, later[back].tolist(), "time",
                   lambda i, r: f"time {t[back[i] + 1]:g} goes back in time from "
                                f"{t[back[i]]:g} (row {lines[back[i]]}): expected strictly "
                                "increasing time")
    out += capped(file, later[gap].tolist(), "time",
                   lambda i, r: f"gap of {dt[gap[i]]:.2f} s after time {t[gap[i]]:g} (over "
                                f"data.max_gap_s = {max_gap_s:g} s): a new segment starts here",
                   severity="warning")
    return out


def _in(values: np.ndarray, bounds: Sequence[float]) -> np.ndarray:
    return (values >= bounds[0]) & (values <= bounds[1])


# The position rules, elementwise: a flight file here, each live row in the monitor.

def bad_latitude(lat: np.ndarray) -> np.ndarray:
    """Latitudes (position_y, degrees) outside [-90, 90]."""
    return np.abs(lat) > 90


def bad_longitude(lon: np.ndarray) -> np.ndarray:
    """Longitudes (position_x, degrees) outside [-180, 180]."""
    return np.abs(lon) > 180


def no_fix(lat: np.ndarray, lon: np.ndarray) -> np.ndarray:
    """Positions without a GPS fix: latitude and longitude both 0."""
    return (lat == 0) & (lon == 0)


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


def _check_plausibility(file: str, cols: Mapping[str, np.ndarray], lines: np.ndarray,
                        rules: FlightRules, time_ok: bool) -> list[tuple[int, str, str]]:
    """(file line, column, problem) of every physically impossible row, in the order found.

    Only rows whose numbers and coordinates are valid are judged (the others are errors of
    their own). The first fix that passes every check is the reference of the height limit,
    so a glitch in the first row does not condemn the rest of the flight.
    """
    lat, lon = cols["position_y"], cols["position_x"]
    with np.errstate(invalid="ignore"):
        ok = (np.isfinite(np.column_stack([cols[c] for c in FLIGHT_COLUMNS])).all(axis=1)
              & ~bad_latitude(lat) & ~bad_longitude(lon) & ~no_fix(lat, lon))
    idx = np.flatnonzero(ok)
    sub = {c: cols[c][idx] for c in FLIGHT_COLUMNS}
    limits, site = rules.limits, rules.site
    checks = row_checks(sub, limits, site.get("alt") if site else None)
    if site is not None:
        la, lo = sub["position_y"], sub["position_x"]
        lat_out, lon_out = ~_in(la, site["lat"]), ~_in(lo, site["lon"])
        if (lat_out | lon_out).sum() * 2 <= len(la):  # most outside: a site error instead
            def where(i: int) -> str:
                return (f"fix (latitude {la[i]:g}, longitude {lo[i]:g}) is outside the expected "
                        f"site ({_site_box(site)}): a glitch")

            checks += [Check("position_y", lat_out, where),
                       Check("position_x", lon_out & ~lat_out, where)]
    found = [(int(lines[idx[i]]), c.column, c.describe(int(i)))
             for c in checks for i in np.flatnonzero(c.bad)]
    keep = np.flatnonzero(~failing(checks, len(idx)))
    t, lat, lon, alt = (sub[c] for c in ("time", "position_y", "position_x", "position_z"))
    if time_ok:  # the jump check needs time strictly increasing
        jumps = jump_glitches(t[keep], lat[keep], lon[keep], alt[keep],
                              limits.max_jump_speed_mps)
        for j in jumps:
            row, ref = keep[j.row], keep[j.ref]
            column = jump_column(lat[ref], lon[ref], alt[ref], lat[row], lon[row], alt[row])
            found.append((int(lines[idx[row]]), column, jump_message(
                j.speed, abs(float(t[row] - t[ref])), int(lines[idx[ref]]),
                limits.max_jump_speed_mps, column)))
        keep = np.delete(keep, [j.row for j in jumps])
    if len(keep):
        alt0, line0 = float(alt[keep[0]]), int(lines[idx[keep[0]]])
        for i in keep[height_glitches(alt[keep], alt0, limits.height_m)]:
            found.append((int(lines[idx[i]]), "position_z",
                          height_message(float(alt[i]), alt0, line0, limits.height_m)))
    return found


def _glitch_problems(file: str, found: list[tuple[int, str, str]]) -> list[Problem]:
    """The glitch rows as problems, capped per column as every other check is."""
    out = []
    for column in dict.fromkeys(c for _, c, _ in found):
        mine = sorted((r, m) for r, c, m in found if c == column)
        out += capped(file, [r for r, _ in mine], column, lambda i, r, mine=mine: mine[i][1],
                       kind="glitch")
    return out


def longest_segment_steps(t: np.ndarray, max_gap_s: float, hz: float) -> int:
    """Steps of the longest gap-free part after resampling, as prepare lays its grid."""
    return max((len(uniform_grid(t[a], t[b - 1], hz)) for a, b in segment_bounds(t, max_gap_s)),
               default=0)


def check_flight_rows(file: str | Path, header: list[str], rows: Rows,
                      rules: FlightRules = FlightRules()) -> Checked:
    """Every problem of one flight's parsed text; the float table when there is none."""
    f = str(file)
    problems, hopeless = check_header(f, header, FLIGHT_COLUMNS)
    if hopeless:
        return Checked(Path(file), None, problems)
    if all(is_blank(fields) for _, fields in rows):
        return Checked(Path(file), None, [*problems, Problem(
            f, "header only: expected at least one data row")])
    good, shape = row_shape(f, header, rows)
    problems += shape
    lines = np.array([line for line, _ in good], dtype=int)
    text = pd.DataFrame([fields for _, fields in good], columns=range(len(header)), dtype=str)
    cols: dict[str, np.ndarray] = {}
    for name in FLIGHT_COLUMNS:
        if name in header:
            cols[name], cell_problems = _numeric_column(f, name, text[header.index(name)], lines)
            problems += cell_problems
    time_ok = False
    if "time" in cols:
        ok = np.isfinite(cols["time"])
        time_problems = _check_time(f, cols["time"][ok], lines[ok], rules.max_gap_s)
        time_ok = not any(p.severity == "error" for p in time_problems)
        problems += time_problems
    if "position_x" in cols and "position_y" in cols:
        lon, lat = cols["position_x"], cols["position_y"]
        ok = np.isfinite(lon) & np.isfinite(lat)
        problems += _check_position(f, lon[ok], lat[ok], lines[ok], rules.site)
    glitches: dict[int, str] = {}
    if len(cols) == len(FLIGHT_COLUMNS):
        found = _check_plausibility(f, cols, lines, rules, time_ok)
        problems += _glitch_problems(f, found)
        for row, column, message in sorted(found):
            glitches.setdefault(row, f"column '{column}': {message}")
    if any(p.severity == "error" for p in problems):
        return Checked(Path(file), None, problems, glitches)
    if rules.min_steps:
        n = longest_segment_steps(cols["time"], rules.max_gap_s, rules.hz)
        if n < rules.min_steps:
            problems.append(Problem(
                f, f"too short: its longest gap-free part gives {n} steps at {rules.hz:g} Hz, "
                   f"expected at least one window plus horizon (windows.ws + windows.hs = "
                   f"{rules.min_steps} steps)", column="time"))
            return Checked(Path(file), None, problems)
    return Checked(Path(file), pd.DataFrame({c: cols[c] for c in FLIGHT_COLUMNS}), problems)


def check_flight(path: str | Path, rules: FlightRules = FlightRules(),
                 drop_glitches: bool = False) -> Checked:
    """Read and check one flight CSV. With `drop_glitches`, a flight whose only errors are a
    few glitch rows (data.plausibility.max_glitch_fraction) is checked again without them: its
    table leaves them out and `dropped` lists them."""
    path = Path(path)
    header, rows, problems = read_rows(path)
    if header is None:
        return Checked(path, None, problems)
    checked = check_flight_rows(path, header, rows, rules)
    glitches = checked.glitches
    if (not drop_glitches or checked.ok or not glitches
            or any(p.kind != "glitch" for p in checked.errors)):
        return checked
    most = rules.limits.max_glitch_rows(len(rows))
    if len(glitches) > most:
        fraction = rules.limits.max_glitch_fraction
        checked.problems.insert(0, Problem(  # first: the reason the flight is skipped
            str(path), f"{len(glitches)} rows are physically impossible, more than "
                       f"data.plausibility.max_glitch_fraction = {fraction:g} of its {len(rows)} "
                       f"rows allows to drop ({most}): a column is wrong, not a row or two"))
        return checked
    again = check_flight_rows(path, header, [r for r in rows if r[0] not in glitches], rules)
    again.dropped = dict(glitches)
    return again


# --- parameters.csv ----------------------------------------------------------------------------

def check_parameter_rows(file: str | Path, header: list[str], rows: Rows) -> Checked:
    """parameters.csv checked row by row. The table holds every row with an integer flight id
    (indexed by flight, so a duplicated id appears twice); a problem of one row names its flight,
    so one bad row costs that flight only. Problems without a flight concern the whole file.
    """
    f = str(file)
    problems, hopeless = check_header(f, header, PARAMETER_COLUMNS)
    if hopeless or problems:
        return Checked(Path(file), None, problems)
    good, problems = row_shape(f, header, rows)
    table = pd.DataFrame([fields for _, fields in good], columns=header, dtype=str)
    table = table.apply(lambda s: s.str.strip())
    table["_row"] = [line for line, _ in good]
    ids = pd.to_numeric(table["flight"], errors="coerce")
    whole = ids.notna() & (ids == ids.round())
    for _, r in table[~whole].iterrows():
        problems.append(Problem(f, f"flight id '{r['flight']}' is not an integer", row=r["_row"],
                                column="flight"))
    table = table[whole].assign(flight=ids[whole].astype(int))
    first: dict[int, int] = {}
    for fid, row in zip(table["flight"], table["_row"], strict=True):
        if fid in first:
            problems.append(Problem(f, f"flight {fid} is listed twice (first at row {first[fid]}): "
                                       "expected one row per flight", row=row, column="flight",
                                    flight=fid))
        else:
            first[fid] = row
    for col in ("speed", "payload", "altitude"):
        values = pd.to_numeric(table[col], errors="coerce")
        for fid, row, cell in zip(table["flight"][values.isna()], table["_row"][values.isna()],
                                  table[col][values.isna()], strict=True):
            problems.append(Problem(f, f"'{cell}' is not a number", row=row, column=col,
                                    flight=fid))
        table[col] = values
    for fid, row in zip(table["flight"][table["route"] == ""],
                        table["_row"][table["route"] == ""], strict=True):
        problems.append(Problem(f, "empty route: expected a route name such as R1", row=row,
                                column="route", flight=fid))
    return Checked(Path(file), table.set_index("flight"), problems)


def check_parameters(path: str | Path) -> Checked:
    path = Path(path)
    header, rows, problems = read_rows(path)
    if header is None:
        return Checked(path, None, problems)
    return check_parameter_rows(path, header, rows)


# --- a folder: flights/*.csv (or *.csv) beside parameters.csv -----------------------------------

@dataclass
class FolderPlan:
    """Which flights of a folder to read, and what is wrong before any flight is read.

    `problems` are per flight (flight set: that flight is unusable) or per file (flight None).
    `files` maps flight id to CSV; `selected` are the flights the route filter keeps (with a CSV
    or not); `chosen` are those to read, problem-free so far; `not_selected` the other CSVs.
    """

    root: Path
    flights_dir: Path
    files: dict[int, Path]
    params: pd.DataFrame | None
    params_file: Path
    selected: list[int]
    chosen: list[int]
    not_selected: list[int]
    problems: list[Problem]


def plan_folder(raw_dir: str | Path, routes: Sequence[str] | None = None) -> FolderPlan:
    """List the flight CSVs, check parameters.csv and both against each other, select routes.

    Raises DataError for what no policy can skip: parameters.csv with a header it does not know,
    no flight CSV at all, or a route filter that selects no flight.
    """
    raw_dir = Path(raw_dir)
    flights_dir = raw_dir / "flights" if (raw_dir / "flights").is_dir() else raw_dir
    params_file = raw_dir / "parameters.csv"
    problems: list[Problem] = []
    files: dict[int, Path] = {}
    for p in sorted(flights_dir.glob("*.csv")):
        if p.name == "parameters.csv":
            continue
        try:
            files[flight_id(p)] = p
        except DataError as exc:
            problems.append(Problem(str(p), exc.problem))
    if not files:
        raise DataError(flights_dir, "no flight CSV found: expected flights/<flight id>.csv")
    params = None
    if params_file.exists():
        checked = check_parameters(params_file)
        if checked.table is None:  # a header it does not know: stop, whatever the policy
            raise checked.errors[0].error()
        params, problems = checked.table, problems + checked.problems
    listed = set(params.index) if params is not None else set(files)
    if params is not None and routes is not None:
        on_route = set(params.index[params["route"].isin(list(routes))])
        if not on_route:
            raise DataError(params_file, f"no flight is on route(s) {', '.join(routes)}; routes "
                                         f"present: {', '.join(sorted(params['route'].unique()))}",
                            column="route")
    else:
        on_route = listed
    for fid in sorted(on_route - set(files)):
        problems.append(Problem(str(flights_dir / f"{fid}.csv"), f"listed in {params_file.name} "
                                f"(row {int(np.atleast_1d(params.loc[fid, '_row'])[0])}) but the "
                                "file is missing", flight=fid))
    for fid in sorted(set(files) - listed):
        problems.append(Problem(str(files[fid]), f"flight {fid} is not in {params_file.name}: its "
                                "route and parameters are unknown", flight=fid))
    bad = {p.flight for p in problems if p.flight is not None and p.severity == "error"}
    # a CSV missing from parameters.csv has no route: it counts as selected, to be recorded
    selected = sorted(on_route | (set(files) - listed))
    return FolderPlan(raw_dir, flights_dir, files, params, params_file, selected,
                      chosen=sorted((on_route & set(files)) - bad),
                      not_selected=sorted(set(files) & listed - on_route), problems=problems)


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


def format_report(results: Mapping[str, list[Problem]]) -> tuple[str, bool]:
    """The per-file lines `mlfst validate` prints, and whether every file is usable."""
    lines, usable = [], 0
    for file, problems in results.items():
        errors = [p for p in problems if p.severity == "error"]
        usable += not errors
        lines.append(f"{'OK  ' if not errors else 'BAD '} {file}")
        lines += [f"     {'warning: ' if p.severity == 'warning' else ''}{p.describe()}"
                  for p in problems]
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
