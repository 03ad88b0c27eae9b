"""A flight CSV streamed into float columns, with every problem of its text.

`parse_flight` reads a file through `mlfst.data.reader` (gzip, byte-order marks, over-long and
non-UTF-8 lines, header quirks) in chunks of CHUNK_ROWS rows, so memory holds the numbers
(8 bytes a cell) and one chunk of text, never the whole text: the checks of
`mlfst.data.validate` then run on the columns. A cell is a number as Python's float() reads it
(the monitor's rule); a row whose field count is not the header's is a bad row.
"""

from __future__ import annotations

import csv
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mlfst.data.logs import log_kind, read_log
from mlfst.data.logs.channels import GROUPS
from mlfst.data.problems import MAX_ROWS_PER_CHECK, Problem, capped, one_column
from mlfst.data.reader import GROUND_COLUMN, Header, Lines, map_header, open_path
from mlfst.data.schema import FLIGHT_COLUMNS, DataError

CHUNK_ROWS = 50_000
NAN_WORDS = {"nan", "-nan", "+nan", "na", "n/a", "null", "none"}


def split_line(line: str) -> list[str]:
    """The fields of one CSV line: a plain split when it has no quotes, the csv module's
    reading of that line alone otherwise (a quote never swallows the next line)."""
    if '"' not in line:
        return line.split(",")
    try:
        return next(csv.reader([line]), [])
    except csv.Error:
        return line.split(",")


def is_blank(fields: Sequence[str]) -> bool:
    return not fields or all(not v.strip() for v in fields)


def to_floats(cells: Sequence[str]) -> np.ndarray:
    """float() of each cell, NaN where it is not a number."""
    try:
        return np.asarray(cells, dtype=np.float64)
    except ValueError:
        out = np.empty(len(cells))
        for i, c in enumerate(cells):
            try:
                out[i] = float(c)
            except ValueError:
                out[i] = np.nan
        return out


def cell_message(cell: str) -> str:
    cell = cell.strip()
    if cell == "":
        return "empty cell: expected a finite number"
    if cell.lower() in NAN_WORDS:
        return f"'{cell}' is NaN: expected a finite number"
    v = to_floats([cell])[0]
    if np.isinf(v):
        return f"'{cell}' is infinite: expected a finite number"
    if np.isnan(v) and cell.lower().lstrip("+-") == "nan":
        return f"'{cell}' is NaN: expected a finite number"
    return f"'{cell}' is not a number: expected a finite number"


@dataclass
class Parsed:
    """A flight's numbers: the FLIGHT_COLUMNS present (float64, NaN where a cell is bad) for
    the rows of the header's width, their file lines, and the problems of the text."""

    file: str
    header: Header | None
    cols: dict[str, np.ndarray] = field(default_factory=dict)
    lines: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    problems: list[Problem] = field(default_factory=list)
    ground: float | None = None     # the first finite ground_alt, when the file has one
    rows: int = 0                   # data lines (blank lines between rows included)
    hopeless: bool = False          # no rows could be read: the header is unusable
    # a log's (mlfst.data.logs): the columns it lacks (zeros, not range-checked) and the rows
    # its reader found glitches at, (column, message) by row
    missing: tuple[str, ...] = ()
    glitches: dict[int, tuple[str, str]] = field(default_factory=dict)
    cells: int | None = None        # a log's battery pack (cells), when not the 6S of the limits

    def without(self, lines: set[int]) -> Parsed:
        """The same flight without the rows at these file lines."""
        keep = ~np.isin(self.lines, np.fromiter(lines, dtype=np.int64, count=len(lines)))
        return Parsed(self.file, self.header, {c: v[keep] for c, v in self.cols.items()},
                      self.lines[keep], list(self.problems), self.ground, self.rows,
                      missing=self.missing, cells=self.cells,
                      glitches={r: g for r, g in self.glitches.items() if r not in lines})


def header_problems(file: str, header: Header, expected: tuple[str, ...]
                    ) -> tuple[list[Problem], bool]:
    """Problems of a header, and whether reading on is hopeless (one column: wrong delimiter,
    or a column missing). Columns no reader knows are one warning, and ignored, unless a
    column is missing (then they are named as what it may have been renamed to)."""
    names = header.names
    one = one_column(file, names, expected)
    if one is not None:
        return [one], True
    missing = header.missing(expected)
    extra = header.unknown
    hint = f" (found unexpected {', '.join(repr(c) for c in extra)}: renamed?)" if extra else ""
    problems = [Problem(file, f"missing column: expected {c}{hint}", column=c) for c in missing]
    if missing:
        problems += [Problem(file, f"unexpected column: expected only {', '.join(expected)}",
                             column=c) for c in extra]
    elif header.warning():
        problems.append(Problem(file, f"{header.warning()}: the columns read are "
                                      f"{', '.join(expected)}", severity="warning"))
    problems += [Problem(file, "the column appears more than once: expected it once", column=c)
                 for c in header.duplicated]
    return problems, bool(missing or header.duplicated)


class _Builder:
    """The rows of a flight, chunk by chunk, into columns."""

    def __init__(self, file: str, header: Header) -> None:
        self.file, self.header = file, header
        self.width = len(header.names)
        self.want = [c for c in (*FLIGHT_COLUMNS, GROUND_COLUMN) if c in header.index]
        self.parts: dict[str, list[np.ndarray]] = {c: [] for c in self.want}
        self.line_parts: list[np.ndarray] = []
        self.chunk: list[list[str]] = []
        self.chunk_lines: list[int] = []
        self.bad_cells: dict[str, list[int]] = {c: [] for c in self.want}
        self.bad_text: dict[str, list[str]] = {c: [] for c in self.want}
        self.blank: list[int] = []
        self.pending_blank: list[int] = []
        self.ragged: list[int] = []
        self.ragged_n: list[int] = []
        self.unreadable: list[tuple[int, str]] = []
        self.rows = 0

    def add(self, line: int, fields: list[str]) -> None:
        if is_blank(fields):
            self.pending_blank.append(line)
            return
        self.rows += len(self.pending_blank) + 1
        self.blank += self.pending_blank
        self.pending_blank = []
        if len(fields) != self.width:
            self.ragged.append(line)
            if len(self.ragged_n) < MAX_ROWS_PER_CHECK:
                self.ragged_n.append(len(fields))
            return
        self.chunk.append(fields)
        self.chunk_lines.append(line)
        if len(self.chunk) >= CHUNK_ROWS:
            self.flush()

    def flush(self) -> None:
        if not self.chunk:
            return
        lines = np.array(self.chunk_lines, dtype=np.int64)
        for c in self.want:
            i = self.header.index[c]
            values = to_floats([f[i] for f in self.chunk])
            self.parts[c].append(values)
            if c == GROUND_COLUMN:
                continue
            bad = np.flatnonzero(~np.isfinite(values))
            self.bad_cells[c] += lines[bad].tolist()
            room = MAX_ROWS_PER_CHECK - len(self.bad_text[c])
            self.bad_text[c] += [self.chunk[j][i] for j in bad[:max(room, 0)].tolist()]
        self.line_parts.append(lines)
        self.chunk, self.chunk_lines = [], []

    def unreadable_line(self, line: int, why: str) -> None:
        self.rows += len(self.pending_blank) + 1
        self.blank += self.pending_blank
        self.pending_blank = []
        self.unreadable.append((line, why))

    def finish(self, parsed: Parsed) -> Parsed:
        self.flush()
        f = self.file
        parsed.rows = self.rows
        for c in self.want:  # one column at a time, its chunks let go: no second copy
            if c != GROUND_COLUMN:
                parsed.cols[c] = (np.concatenate(self.parts[c]) if self.parts[c]
                                  else np.zeros(0))
                self.parts[c] = []
        parsed.lines = (np.concatenate(self.line_parts) if self.line_parts
                        else np.zeros(0, dtype=np.int64))
        if GROUND_COLUMN in self.want and self.parts[GROUND_COLUMN]:
            g = np.concatenate(self.parts[GROUND_COLUMN])
            finite = g[np.isfinite(g)]
            parsed.ground = float(finite[0]) if len(finite) else None
        p = parsed.problems
        p += capped(f, self.blank, None, lambda i, r: "blank line: expected a row of numbers")
        p += capped(f, self.ragged, None,
                    lambda i, r: f"{self.ragged_n[i]} fields: expected {self.width} as in the "
                                 "header (a different delimiter, or a cut line?)")
        p += capped(f, [r for r, _ in self.unreadable], None,
                    lambda i, r: self.unreadable[i][1])
        for c in self.want:
            if c != GROUND_COLUMN:
                p += capped(f, self.bad_cells[c], c,
                            lambda i, r, c=c: cell_message(self.bad_text[c][i]))
        return parsed


def parse_log(path: str | Path) -> Parsed:
    """An autopilot log's (or mapped CSV's) step table as the columns of a flight: rows are
    numbered from 1 in the reader's table; what was read from where is a note, each missing
    channel a warning, said once."""
    f = str(path)
    parsed = Parsed(f, None)
    try:
        log = read_log(path)
    except DataError as exc:
        parsed.problems.append(Problem(f, exc.problem, exc.row, exc.column))
        parsed.hopeless = True
        return parsed
    table = log.table
    parsed.cols = {c: table[c].to_numpy(np.float64) for c in FLIGHT_COLUMNS}
    parsed.lines = np.arange(1, len(table) + 1, dtype=np.int64)
    parsed.rows = len(table)
    parsed.missing = tuple(log.missing_columns)
    parsed.glitches = dict(log.glitches)
    parsed.cells = log.cells
    parsed.problems.append(Problem(f, f"read as a {log.what}; rows are the reader's steps, "
                                      "time in seconds from the first", severity="note"))
    parsed.problems += [Problem(f, f"{channel} from {source}", severity="note")
                        for channel, source in log.sources.items()]
    parsed.problems += [Problem(f, f"no {group}: {', '.join(GROUPS[group])} are 0 ({why})",
                                severity="warning") for group, why in log.missing.items()]
    parsed.problems += [Problem(f, note, severity="note") for note in log.notes]
    for column in dict.fromkeys(c for _, c, _ in log.warnings):   # capped per column
        mine = [(r, m) for r, c, m in log.warnings if c == column]
        parsed.problems += capped(f, [r for r, _ in mine], column,
                                  lambda i, r, mine=mine: mine[i][1], severity="warning")
    return parsed


def parse_flight(path: str | Path) -> Parsed:
    """A flight CSV's columns and the problems of its text (see the module docstring); an
    autopilot log or mapped CSV through its reader (`parse_log`)."""
    if log_kind(path) is not None:
        return parse_log(path)
    f = str(path)
    parsed = Parsed(f, None)
    try:
        reader = open_path(f)
    except DataError as exc:
        parsed.problems.append(Problem(f, exc.problem, exc.row))
        parsed.hopeless = True
        return parsed
    try:
        with reader.stream:
            return _parse(reader, parsed)
    except DataError as exc:
        parsed.problems.append(Problem(f, exc.problem, exc.row, exc.column))
        parsed.hopeless = True
        return parsed
    except OSError as exc:  # a read error part way (a disk, a network share)
        parsed.problems.append(Problem(f, f"read failed: {(exc.strerror or str(exc)).lower()}"))
        parsed.hopeless = True
        return parsed


def _parse(reader: Lines, parsed: Parsed) -> Parsed:
    f = parsed.file
    builder: _Builder | None = None
    for batch in reader.batches(1 << 20):
        first = reader.line - len(batch) + 1
        skipped = dict(reader.take_skipped())
        for k, text in enumerate(batch):
            line = first + k
            if line in skipped:
                if builder is None:
                    parsed.problems.append(Problem(f, f"the header is unreadable: "
                                                      f"{skipped[line]}", row=line))
                    parsed.hopeless = True
                    return parsed
                builder.unreadable_line(line, skipped[line])
                continue
            fields = split_line(text)
            if builder is None:
                if is_blank(fields):
                    continue
                parsed.header = map_header(fields, FLIGHT_COLUMNS, (GROUND_COLUMN,))
                problems, hopeless = header_problems(f, parsed.header, FLIGHT_COLUMNS)
                parsed.problems += problems
                if hopeless:
                    parsed.hopeless = True
                    return parsed
                builder = _Builder(f, parsed.header)
                continue
            builder.add(line, fields)
    if builder is None:
        parsed.hopeless = True
        parsed.problems.append(Problem(f, "empty file: expected a header and rows"
                                          if reader.line == 0 else
                                          "no header: every line is blank, expected a "
                                          "comma-separated header"))
        return parsed
    parsed = builder.finish(parsed)
    if not builder.rows:
        parsed.hopeless = True
        parsed.problems.append(Problem(f, "header only: expected at least one data row"))
    return parsed
