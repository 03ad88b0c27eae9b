"""Property-based tests: arbitrary bytes and random row mutations given to the flight reader,
`mlfst validate` and the monitor's row parser may only ever raise the project's DataError (or
be reported as bad rows), and never put a non-finite number in their output."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mlfst.data.schema import FLIGHT_COLUMNS, DataError
from mlfst.data.validate import FlightRules, check_flight, read_flight, validate_paths
from mlfst.monitor import rows as rows_module
from mlfst.monitor.checks import RowChecks
from mlfst.monitor.rows import BadRow, RowParser
from synthetic import make_flight

SITE = {"lat": [40.0, 41.0], "lon": [-80.5, -79.0], "alt": [0.0, 1500.0]}
FUZZ = settings(max_examples=30, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])

CELLS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.sampled_from(["", " ", "nan", "-inf", "Infinity", "1e400", "-1e-400", "0x10", "1_000",
                     "١٢", "null", "\"", "\"\"", "1,2", "\x00", "\r", "\n", "\t", "+", "-",
                     "1e", ".", "∞", "NaN", "1.0.0", "  7  "]),
    st.text(max_size=8),
)


@pytest.fixture(scope="module")
def flight_text() -> str:
    df, _ = make_flight(seed=2)
    return df.head(40).to_csv(index=False)


def assert_clean_table(table: pd.DataFrame | None) -> None:
    if table is not None:
        assert list(table.columns) == list(FLIGHT_COLUMNS)
        assert np.isfinite(table.to_numpy(dtype=float)).all()


def read_all_ways(path: Path) -> None:
    """The reader, the checker and validate on one file: only DataError, only finite tables."""
    checked = check_flight(path, FlightRules(site=SITE, min_steps=20))
    assert_clean_table(checked.table)
    assert checked.ok == (checked.table is not None)
    assert all(isinstance(p.problem, str) and p.problem for p in checked.problems)
    assert_clean_table(check_flight(path, FlightRules(), drop_glitches=True).table)
    try:
        assert_clean_table(read_flight(path))
    except DataError as exc:
        assert exc.file == str(path)
    results = validate_paths([path], FlightRules(site=SITE))
    assert list(results) == [str(path)]


@FUZZ
@given(data=st.binary(max_size=2000))
def test_arbitrary_bytes(tmp_path: Path, data: bytes) -> None:
    path = tmp_path / "1.csv"
    path.write_bytes(data)
    read_all_ways(path)


@FUZZ
@given(header=st.booleans(), data=st.binary(max_size=600))
def test_arbitrary_bytes_after_a_good_header(tmp_path: Path, header: bool, data: bytes) -> None:
    path = tmp_path / "1.csv"
    path.write_bytes((",".join(FLIGHT_COLUMNS) + "\n").encode() * header + data)
    read_all_ways(path)


def _mutate(text: str, draw) -> str:
    lines = text.split("\n")
    for _ in range(draw(st.integers(1, 6))):
        op = draw(st.sampled_from(["cell", "cell", "drop", "dup", "swap", "blank", "cut",
                                   "extra"]))
        i = draw(st.integers(0, len(lines) - 1))
        fields = lines[i].split(",")
        if op == "cell":
            fields[draw(st.integers(0, len(fields) - 1))] = draw(CELLS)
            lines[i] = ",".join(fields)
        elif op == "drop":
            del lines[i]
        elif op == "dup":
            lines.insert(i, lines[i])
        elif op == "swap":
            j = draw(st.integers(0, len(lines) - 1))
            lines[i], lines[j] = lines[j], lines[i]
        elif op == "blank":
            lines.insert(i, draw(st.sampled_from(["", " ", ",,", "\r"])))
        elif op == "cut":
            lines[i] = lines[i][:draw(st.integers(0, len(lines[i])))]
        else:
            lines[i] += "," + draw(CELLS)
        if not lines:
            lines = [""]
    return "\n".join(lines)


@pytest.mark.slow
@FUZZ
@given(data=st.data())
def test_random_row_mutations(tmp_path: Path, flight_text: str, data) -> None:
    path = tmp_path / "1.csv"
    path.write_bytes(_mutate(flight_text, data.draw).encode("utf-8", "surrogatepass"))
    read_all_ways(path)


# The monitor's row parser

@pytest.fixture(scope="module")
def parser() -> RowParser:
    return RowParser(["drone", *FLIGHT_COLUMNS], "fuzz")


def _row_fields(flight_text: str) -> list[list[str]]:
    return [["7", *r] for r in csv.reader(io.StringIO(flight_text))][1:]


@FUZZ
@given(data=st.data())
def test_row_parser_raises_only_bad_row(parser: RowParser, flight_text: str, data) -> None:
    rows = _row_fields(flight_text)[:20]
    for _ in range(data.draw(st.integers(1, 5))):
        r = data.draw(st.integers(0, len(rows) - 1))
        row = list(rows[r])
        if row and data.draw(st.booleans()):
            row[data.draw(st.integers(0, len(row) - 1))] = data.draw(CELLS)
        else:
            row = row[:data.draw(st.integers(0, len(row)))] + data.draw(
                st.lists(CELLS, max_size=2))
        rows[r] = row
    good = 0
    for i, fields in enumerate(rows):
        try:
            row = parser.parse(fields, i + 2)
        except BadRow as exc:
            assert str(exc)
        else:
            good += 1
            assert np.isfinite(row.values).all()
    batch, bad = parser.parse_many(rows, list(range(2, len(rows) + 2)))
    assert np.isfinite(batch.values).all()
    assert len(batch) == good and len(batch) + len(bad) == len(rows)
    for pandas_rows in (10**9, 0):   # each of read_plain's parsers
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(rows_module, "PANDAS_ROWS", pandas_rows)
            plain = parser.parse_plain([",".join(f) for f in rows], 2)
        if plain is not None:   # every row good: the same rows, to the bit, as the careful path
            assert np.isfinite(plain.values).all() and len(plain) == len(rows)
            assert plain.values.tobytes() == batch.values.tobytes()
            assert plain.drones == batch.drones
    checks = RowChecks({})
    ok, reasons = checks.on_their_own(batch.values)
    assert len(ok) == len(batch) and all(isinstance(r, str) for _, r in reasons)


@FUZZ
@given(values=st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=21,
                       max_size=21))
def test_row_checks_take_any_numbers(values: list[float]) -> None:
    ok, reasons = RowChecks({}).on_their_own(np.array([values]))
    vectors = [FLIGHT_COLUMNS.index(c) for c in FLIGHT_COLUMNS
               if c.startswith(("velocity", "angular", "linear_acceleration"))]
    assert ok.tolist() == [not reasons]
    if not np.isfinite(np.array(values)[vectors]).all():
        assert reasons  # a NaN or inf speed is not a plausible one
