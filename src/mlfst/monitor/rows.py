"""Raw telemetry rows for the monitor: CSV fields to checked rows of the 21 FLIGHT_COLUMNS.

`RowParser` reads a stream's header, then its rows one at a time (`parse`, which says what is
wrong with a bad row), many at once (`parse_many`) or, for the usual batch of plain good rows,
in one call of a C parser (`parse_plain`). A row is usable when its numbers are finite, it
passes validate's position rules (latitude, longitude, a GPS fix) and its quaternion is not zero.
The header is mapped as validate maps it (`data.reader.map_header`): columns no reader knows
are ignored (`warning` says which), a `ground_alt` column gives each drone's ground altitude
(`grounds`).
"""

from __future__ import annotations

import io
import math
import operator
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import pandas as pd

from mlfst.data.plausibility import NO_FIX_MESSAGE, bad_latitude, bad_longitude, no_fix
from mlfst.data.reader import GROUND_COLUMN, map_header
from mlfst.data.schema import FLIGHT_COLUMNS, DataError
from mlfst.kinematics import QUAT

COL = {c: i for i, c in enumerate(FLIGHT_COLUMNS)}
_QUAT_COLS = [COL[c] for c in QUAT]
MIN_QUAT_NORM = 1e-6  # a quaternion shorter than this gives no orientation


class Row(NamedTuple):
    """One raw telemetry row: the 21 FLIGHT_COLUMNS as float64, and where it came from."""

    drone: str
    values: np.ndarray
    line: int = 0


class BadRow(ValueError):
    """A row the monitor skips; the message says why."""


@dataclass
class RowBatch:
    """Rows of telemetry as one array (the 21 FLIGHT_COLUMNS per row) and the drone of each."""

    drones: list[str]
    values: np.ndarray          # (N, 21) float64
    lines: list[int]

    def __len__(self) -> int:
        return len(self.drones)

    def part(self, a: int, b: int) -> RowBatch:
        return RowBatch(self.drones[a:b], self.values[a:b], self.lines[a:b])

    def take(self, idx: np.ndarray) -> RowBatch:
        """The rows at the indices `idx`, in their order."""
        return RowBatch([self.drones[i] for i in idx.tolist()], self.values[idx],
                        [self.lines[i] for i in idx.tolist()])

    @classmethod
    def of(cls, rows: Sequence[Row]) -> RowBatch:
        values = np.array([r.values for r in rows], dtype=np.float64)
        return cls([r.drone for r in rows], values.reshape(len(rows), len(FLIGHT_COLUMNS)),
                    [r.line for r in rows])


class RowParser:
    """CSV fields to rows, checked: numbers, finite, a GPS fix, a usable quaternion."""

    def __init__(self, header: Sequence[str], source: str, id_column: str = "drone",
                 default_id: str = "0") -> None:
        mapped = map_header(header, FLIGHT_COLUMNS, (id_column, GROUND_COLUMN))
        missing = mapped.missing(FLIGHT_COLUMNS)
        if missing:
            raise DataError(source, f"header lacks column(s) {', '.join(missing)}: expected the "
                                    f"CMU per-flight columns ({', '.join(FLIGHT_COLUMNS)})"
                                    f" and optionally '{id_column}'", row=1, column=missing[0])
        self.names = mapped.names
        self.warning = mapped.warning()   # the columns ignored, said once
        self._idx = [mapped.index[c] for c in FLIGHT_COLUMNS]
        self._take = operator.itemgetter(*self._idx)  # a row's numbers, picked in C
        self._id = mapped.index.get(id_column)
        self._ground = mapped.index.get(GROUND_COLUMN)
        self.default_id = default_id
        # drone -> the first finite ground_alt of its rows (a ground_alt column only)
        self.grounds: dict[str, float] = {}

    def note_grounds(self, rows: Sequence[Sequence[str]], drones: Sequence[str]) -> None:
        """Each new drone's ground altitude from the ground_alt column, when there is one."""
        if self._ground is None:
            return
        g, width = self._ground, len(self.names)
        for f, d in zip(rows, drones, strict=True):
            if d and d not in self.grounds and len(f) == width:
                try:
                    value = float(f[g])
                except ValueError:
                    continue
                if math.isfinite(value):
                    self.grounds[d] = value

    def parse(self, fields: Sequence[str], line: int = 0) -> Row:
        """One row, or BadRow saying what is wrong with it."""
        if len(fields) != len(self.names):
            raise BadRow(f"{len(fields)} field(s), expected {len(self.names)}")
        drone = fields[self._id].strip() if self._id is not None else self.default_id
        if not drone:
            raise BadRow("empty drone id")
        try:
            values = np.array([float(fields[i]) for i in self._idx])
        except ValueError:
            values = np.full(len(FLIGHT_COLUMNS), np.nan)
        if not np.isfinite(values).all():
            for j, i in enumerate(self._idx):
                if not _finite(fields[i]):
                    raise BadRow(f"column '{FLIGHT_COLUMNS[j]}': {fields[i].strip()!r} is not "
                                 "a finite number")
        check_values(values)
        return Row(drone, values, line)

    def parse_many(self, rows: Sequence[Sequence[str]], lines: Sequence[int],
                   ) -> tuple[RowBatch, list[tuple[int, str]]]:
        """Many rows at once, and (line, reason) for those skipped.

        The numbers are converted and checked as one array; a row that fails is read again
        alone by `parse`, whose message says what is wrong.
        """
        width = len(self.names)
        drones = [(f[self._id].strip() if self._id is not None else self.default_id)
                  if len(f) == width else "" for f in rows]
        self.note_grounds(rows, drones)
        try:
            values = np.array([self._take(f) if len(f) == width else _NAN_FIELDS
                               for f in rows], dtype=np.float64)
            good = valid_rows(values.reshape(len(rows), len(FLIGHT_COLUMNS)))
        except ValueError:  # a field that is not a number: row by row below
            values, good = np.full((len(rows), len(FLIGHT_COLUMNS)), np.nan), np.zeros(
                len(rows), dtype=bool)
        good &= np.array([bool(d) for d in drones], dtype=bool)
        bad = []
        for i in np.flatnonzero(~good):
            try:
                values[i] = self.parse(rows[i], lines[i]).values
                good[i] = True
            except BadRow as exc:
                bad.append((lines[i], str(exc)))
        keep = np.flatnonzero(good).tolist()
        return RowBatch([drones[i] for i in keep], values[keep], [lines[i] for i in keep]), bad

    def parse_plain(self, lines: Sequence[str], first_line: int) -> RowBatch | None:
        """Lines that are all good rows of plain fields (no quotes), read in one call of a C
        parser (`read_plain`); None when any line needs the care of `parse_many` (a quote, a
        blank line, a field count, a field that is not a number, a missing value, a value that
        fails the checks), which then reads the whole batch. Numbers are parsed to the same
        bits as float() parses them (tests/test_monitor.py, tests/test_fuzz.py)."""
        text = "\n".join(lines)
        if not lines or '"' in text or "\r" in text or "\x00" in text:
            return None
        if {line.count(",") for line in lines} != {len(self.names) - 1}:
            return None
        try:
            values = read_plain(lines, text, self._idx)
        except ValueError:   # a field that is not a number (pandas' ParserError is one too)
            return None
        if values.shape != (len(lines), len(self._idx)):
            return None
        if self._id is None:
            drones = [self.default_id] * len(lines)
        else:
            drones = [line.split(",", self._id + 1)[self._id].strip() for line in lines]
        if not all(drones) or not valid_rows(values).all():
            return None
        if self._ground is not None:
            self.note_grounds([line.split(",") for line in lines], drones)
        return RowBatch(drones, values, list(range(first_line, first_line + len(lines))))


PANDAS_ROWS = 200   # from this many lines on, pandas' parser (about 0.75 ms a call + 0.65 us a
                    # line here) beats numpy.loadtxt (4.5 us a line)


def read_plain(lines: Sequence[str], text: str, columns: Sequence[int]) -> np.ndarray:
    """(len(lines), len(columns)) float64: the fields at `columns` of plain CSV lines (`text`:
    them joined by newlines), by numpy's or, for many lines, pandas' C parser; ValueError for
    a field either cannot read."""
    if len(lines) < PANDAS_ROWS:
        return np.loadtxt(lines, delimiter=",", usecols=columns, dtype=np.float64,
                          comments=None, ndmin=2)
    # usecols come back in file order: picked again in the columns' order
    table = pd.read_csv(io.StringIO(text), header=None, usecols=list(columns),
                        dtype=np.float64, engine="c")
    return table[list(columns)].to_numpy(np.float64)


_NAN_FIELDS = ["nan"] * len(FLIGHT_COLUMNS)


def table_rows(table: Mapping[str, Sequence[Any]], source: str, id_column: str = "drone",
               ) -> tuple[RowBatch, list[tuple[int, str]]]:
    """Rows given as columns (a DataFrame: the FLIGHT_COLUMNS and `id_column`), checked as the
    CSV rows are, and (row, reason) of those that fail; rows are numbered from 0.

    A missing column, or one that is not numbers, is a DataError naming it.
    """
    missing = [c for c in (id_column, *FLIGHT_COLUMNS) if c not in table]
    if missing:
        raise DataError(source, f"lacks column(s) {', '.join(missing)}: expected the CMU "
                                f"per-flight columns ({', '.join(FLIGHT_COLUMNS)}) and "
                                f"'{id_column}'", column=missing[0])
    cols = []
    for c in FLIGHT_COLUMNS:
        try:
            cols.append(np.asarray(table[c], dtype=np.float64))
        except (TypeError, ValueError) as exc:
            raise DataError(source, f"expected numbers ({exc})", column=c) from exc
    values = np.column_stack(cols) if cols[0].size else np.zeros((0, len(FLIGHT_COLUMNS)))
    drones = ["" if d is None or d != d else str(d).strip() for d in table[id_column]]
    good = valid_rows(values) & np.array([bool(d) for d in drones], dtype=bool)
    bad = [(i, row_problem(values[i]) if drones[i] else f"empty '{id_column}'")
           for i in np.flatnonzero(~good).tolist()]
    keep = np.flatnonzero(good).tolist()
    return RowBatch([drones[i] for i in keep], values[keep], keep), bad


def row_problem(values: np.ndarray) -> str:
    """What is wrong with one row's numbers (`valid_rows` said something is)."""
    for c, v in zip(FLIGHT_COLUMNS, values.tolist(), strict=True):
        if not math.isfinite(v):
            return f"column '{c}': {v} is not a finite number"
    try:
        check_values(values)
    except BadRow as exc:
        return str(exc)
    return "unusable row"


def _finite(text: str) -> bool:
    try:
        return math.isfinite(float(text))
    except ValueError:
        return False
def check_values(values: np.ndarray) -> None:
    """BadRow unless one row's numbers are usable (`valid_rows` for many)."""
    lat, lon = values[COL["position_y"]], values[COL["position_x"]]
    if bad_latitude(lat) or bad_longitude(lon):
        raise BadRow(f"latitude {lat} / longitude {lon} out of range (position_y is latitude)")
    if no_fix(lat, lon):
        raise BadRow(NO_FIX_MESSAGE)
    if math.hypot(*values[_QUAT_COLS]) < MIN_QUAT_NORM:
        raise BadRow("the orientation quaternion is zero")


def valid_rows(values: np.ndarray) -> np.ndarray:
    """(N,) bool: the checks of `check_values` (and finiteness) for every row at once."""
    lat, lon = values[:, COL["position_y"]], values[:, COL["position_x"]]
    with np.errstate(invalid="ignore"):
        return (np.isfinite(values).all(axis=1) & ~bad_latitude(lat) & ~bad_longitude(lon)
                & ~no_fix(lat, lon)
                & (np.linalg.norm(values[:, _QUAT_COLS], axis=1) >= MIN_QUAT_NORM))
