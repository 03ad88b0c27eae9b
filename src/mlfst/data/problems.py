"""The record of a problem in an input file, and CSV text read into rows to check.

A `Problem` names the file, row (file line: the header is line 1) and column, and says what was
expected; `Checked` is a checked file. `read_rows` reads a CSV's header and rows, `check_header`
and `row_shape` are the checks every CSV here gets. `mlfst.data.validate` builds on them.
"""

from __future__ import annotations

import csv
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import pandas as pd

from mlfst.data.reader import open_path
from mlfst.data.schema import DataError

# Rows reported one by one per check and column; the rest are counted in one more record, so a
# corrupt column of 5000 rows gives six lines, not 5000.
MAX_ROWS_PER_CHECK = 5
OTHER_DELIMITERS = (";", "\t", "|")

# "note": what a reader of a log read from where (neither an error nor a warning)
Severity = Literal["error", "warning", "note"]
# "glitch": one physically impossible row (droppable); "site": a fix outside data.site
Kind = Literal["glitch", "site"] | None


@dataclass(frozen=True)
class Problem:
    """One thing wrong with one file, where it is (row = file line), and what was expected."""

    file: str
    problem: str
    row: int | None = None
    column: str | None = None
    severity: Severity = "error"
    flight: int | None = None
    kind: Kind = None

    @property
    def where(self) -> str:
        parts = ([f"row {self.row}"] if self.row is not None else []) + (
            [f"column '{self.column}'"] if self.column is not None else [])
        return ", ".join(parts)

    def describe(self) -> str:
        """The problem with its row and column, without the file."""
        return f"{self.where}: {self.problem}" if self.where else self.problem

    def __str__(self) -> str:
        return f"{self.file}, {self.describe()}" if self.where else f"{self.file}: {self.problem}"

    def error(self) -> DataError:
        return DataError(self.file, self.problem, row=self.row, column=self.column)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass
class Checked:
    """A checked file: its table (None when it has errors) and every problem found."""

    file: Path
    table: pd.DataFrame | None
    problems: list[Problem] = field(default_factory=list)
    # every glitch row (file line -> what is wrong), not capped as `problems` are
    glitches: dict[int, str] = field(default_factory=dict)
    # the glitch rows left out of `table` (prepare under data.on_glitch = drop_row)
    dropped: dict[int, str] = field(default_factory=dict)

    @property
    def errors(self) -> list[Problem]:
        return [p for p in self.problems if p.severity == "error"]

    @property
    def warnings(self) -> list[Problem]:
        return [p for p in self.problems if p.severity == "warning"]

    @property
    def ok(self) -> bool:
        return not self.errors


# --- reading text -------------------------------------------------------------------------------

Rows = list[tuple[int, list[str]]]


def read_rows(path: Path) -> tuple[list[str] | None, Rows, list[Problem]]:
    """The header and (file line, fields) rows of a small CSV (parameters.csv), read through
    the reader of telemetry text (`mlfst.data.reader`), or the problem that stops reading it."""
    f = str(path)
    try:
        lines = open_path(f)
        with lines.stream:
            text = [line for batch in lines.batches() for line in batch]
    except DataError as exc:
        return None, [], [Problem(f, exc.problem)]
    if not text:
        return None, [], [Problem(f, "empty file: expected a header and rows")]
    skipped = lines.take_skipped()
    if skipped:
        return None, [], [Problem(f, why, row=line) for line, why in skipped[:1]]
    reader = csv.reader(text)
    rows: Rows = []
    try:
        header = next(reader, None)
        for fields in reader:
            rows.append((reader.line_num, fields))
    except csv.Error as exc:
        return None, [], [Problem(f, f"not a readable CSV ({exc})", row=reader.line_num)]
    if not header:
        return None, [], [Problem(f, "no header: line 1 is blank, expected a comma-separated "
                                     "header")]
    return [c.strip() for c in header], rows, []


def capped(file: str, rows: Iterable[int], column: str | None, message: Any,
            severity: Severity = "error", kind: Kind = None) -> list[Problem]:
    """One record per row for the first MAX_ROWS_PER_CHECK rows, then one counting the rest.

    `message(i, row)` gives the text for the i-th offending row.
    """
    rows = list(rows)
    out = [Problem(file, message(i, r), row=r, column=column, severity=severity, kind=kind)
           for i, r in enumerate(rows[:MAX_ROWS_PER_CHECK])]
    if len(rows) > MAX_ROWS_PER_CHECK:
        rest = rows[MAX_ROWS_PER_CHECK:]
        out.append(Problem(file, f"and {len(rest)} more row(s) like these, up to row {rest[-1]}",
                           row=rest[0], column=column, severity=severity, kind=kind))
    return out


def one_column(file: str, names: Sequence[str], expected: Sequence[str]) -> Problem | None:
    """The problem of a header read as one column where several are expected: another
    delimiter, or a single name; None otherwise."""
    if not (len(names) == 1 and len(expected) > 1):
        return None
    delim = next((d for d in OTHER_DELIMITERS if d in names[0]), None)
    what = f"the header is separated by {delim!r}" if delim else f"one column '{names[0]}' only"
    return Problem(file, f"{what}: expected a comma-separated header with {', '.join(expected)}")


def check_header(file: str, header: list[str], expected: tuple[str, ...]
                 ) -> tuple[list[Problem], bool]:
    """Problems of a header, and whether reading on is hopeless (one column: wrong delimiter)."""
    one = one_column(file, header, expected)
    if one is not None:
        return [one], True
    problems = []
    missing = [c for c in expected if c not in header]
    extra = [c for c in header if c not in expected]
    hint = f" (found unexpected {', '.join(repr(c) for c in extra)}: renamed?)" if extra else ""
    problems += [Problem(file, f"missing column: expected {c}{hint}", column=c) for c in missing]
    problems += [Problem(file, f"unexpected column: expected only {', '.join(expected)}",
                         column=c) for c in extra]
    problems += [Problem(file, "the column appears more than once: expected it once", column=c)
                 for c in sorted({c for c in header if header.count(c) > 1})]
    return problems, False


def is_blank(fields: list[str]) -> bool:
    return not fields or all(not v.strip() for v in fields)


def row_shape(file: str, header: list[str], rows: Rows) -> tuple[Rows, list[Problem]]:
    """Rows with as many fields as the header; blank and ragged rows become problems, except
    blank lines after the last row (an editor's or exporter's trailing newlines)."""
    good: Rows = []
    blank, ragged = [], []
    end = len(rows)
    while end and is_blank(rows[end - 1][1]):
        end -= 1
    for line, fields in rows[:end]:
        if is_blank(fields):
            blank.append(line)
        elif len(fields) != len(header):
            ragged.append((line, len(fields)))
        else:
            good.append((line, fields))
    problems = capped(file, blank, None, lambda i, r: "blank line: expected a row of numbers")
    problems += capped(file, [r for r, _ in ragged], None,
                        lambda i, r: f"{ragged[i][1]} fields: expected {len(header)} as in the "
                                     "header (a different delimiter, or a cut line?)")
    return good, problems
