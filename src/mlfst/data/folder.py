"""parameters.csv, and a folder of flights beside it: which flights to read.

`check_parameter_rows` / `check_parameters` collect every problem of parameters.csv (one bad row
costs one flight); `plan_folder` lists a folder's flight CSVs and cross-checks them against it.
`mlfst.data.validate` re-exports both.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from mlfst.data.logs import LOG_SUFFIXES, log_kind
from mlfst.data.problems import Checked, Problem, Rows, check_header, read_rows, row_shape
from mlfst.data.schema import PARAMETER_COLUMNS, DataError, flight_id

log = logging.getLogger(__name__)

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


def _number_logs(logs: list[Path], files: dict[int, Path]) -> list[Problem]:
    """Give each log a flight id: its name's number when it is one (`00000012.BIN`: 12), else
    the next free one after the largest in the folder, in name order; added to `files`."""
    problems, named = [], []
    for p in logs:
        stem = p.name.split(".")[0]
        if stem.isdigit():
            fid = int(stem)
            if fid in files:
                problems.append(Problem(str(p), f"flight id {fid} is also {files[fid].name}: "
                                                "expected one file per flight id"))
                continue
            files[fid] = p
        else:
            named.append(p)
    for p in named:
        fid = max(files, default=0) + 1
        files[fid] = p
        log.info("%s is flight %d", p, fid)
    return problems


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
    logs: list[Path] = []
    for p in sorted(flights_dir.iterdir()):
        if p.name == "parameters.csv" or not p.is_file():
            continue
        if log_kind(p) is not None:
            logs.append(p)
            continue
        if p.suffix != ".csv":
            continue
        try:
            files[flight_id(p)] = p
        except DataError as exc:
            problems.append(Problem(str(p), exc.problem))
    problems += _number_logs(logs, files)
    if not files:
        kinds = ", ".join(sorted(LOG_SUFFIXES))
        raise DataError(flights_dir, "no flight CSV found (nor an autopilot log): expected "
                                     f"flights/<flight id>.csv, or logs ({kinds})")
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


