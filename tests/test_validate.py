"""`mlfst validate` and its checks: one test per kind of bad input, each naming what is wrong.

A truncated or corrupted flights.zip (`make data-download`) is covered in tests/test_download.py
(test_truncated_zip, test_corrupted_member).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mlfst.cli import main
from mlfst.data.problems import MAX_ROWS_PER_CHECK
from mlfst.data.schema import PARAMETER_COLUMNS, DataError
from mlfst.data.validate import (
    FlightRules,
    Problem,
    check_flight,
    check_parameters,
    plan_folder,
    validate_paths,
)
from synthetic import make_flight, write_dataset

ROW, LINE = 4, 6  # table row 4 is file line 6 (the header is line 1)
SITE = {"lat": [40.0, 41.0], "lon": [-80.5, -79.0]}


@pytest.fixture
def flight() -> pd.DataFrame:
    df, _ = make_flight(seed=3)
    return df.head(60).reset_index(drop=True)


def write(path: Path, df: pd.DataFrame, **kw: object) -> Path:
    df.to_csv(path, index=False, **kw)
    return path


def errors(path: Path, rules: FlightRules | None = None) -> list[Problem]:
    return check_flight(path, rules or FlightRules()).errors


def only(problems: list[Problem]) -> Problem:
    assert len(problems) == 1, problems
    return problems[0]


def text_with(df: pd.DataFrame, cells: dict[tuple[int, str], str]) -> pd.DataFrame:
    out = df.astype(object).astype(str)
    for (row, col), value in cells.items():
        out.loc[row, col] = value
    return out


def test_good_flight_has_no_problem_and_a_float_table(tmp_path, flight):
    checked = check_flight(write(tmp_path / "1.csv", flight), FlightRules(site=SITE))
    assert checked.ok and checked.problems == []
    np.testing.assert_allclose(checked.table.to_numpy(), flight.to_numpy(), rtol=1e-12)


def test_empty_file(tmp_path):
    (tmp_path / "1.csv").write_text("")
    assert "empty file" in only(errors(tmp_path / "1.csv")).problem


def test_header_only(tmp_path, flight):
    p = only(errors(write(tmp_path / "1.csv", flight.head(0))))
    assert "header only" in p.problem and p.row is None


def test_missing_columns_are_each_named(tmp_path, flight):
    path = write(tmp_path / "1.csv", flight.drop(columns=["battery_current", "angular_z"]))
    problems = errors(path)
    assert [p.column for p in problems] == ["battery_current", "angular_z"]
    assert all("missing column" in p.problem for p in problems)


def test_extra_column_is_one_warning_and_ignored(tmp_path, flight):
    checked = check_flight(write(tmp_path / "1.csv", flight.assign(rssi=1.0, snr=2.0)))
    assert checked.ok and list(checked.table.columns) == list(flight.columns)
    w = only(checked.warnings)
    assert "'rssi'" in w.problem and "'snr'" in w.problem and "ignored" in w.problem


def test_renamed_column_names_both_names(tmp_path, flight):
    path = write(tmp_path / "1.csv", flight.rename(columns={"wind_angle": "wind_direction"}))
    missing, extra = errors(path)
    assert missing.column == "wind_angle" and "'wind_direction'" in missing.problem
    assert "renamed?" in missing.problem
    assert extra.column == "wind_direction"


def test_duplicated_column(tmp_path, flight):
    text = write(tmp_path / "1.csv", flight).read_text().splitlines()
    text[0] = text[0].replace("wind_angle", "wind_speed")
    (tmp_path / "1.csv").write_text("\n".join(text) + "\n")
    columns = {p.column for p in errors(tmp_path / "1.csv")}
    assert columns == {"wind_angle", "wind_speed"}


@pytest.mark.parametrize(("sep", "shown"), [(";", "';'"), ("\t", "'\\t'")])
def test_a_different_delimiter_is_named(tmp_path, flight, sep, shown):
    p = only(errors(write(tmp_path / "1.csv", flight, sep=sep)))
    assert f"separated by {shown}" in p.problem and "comma-separated" in p.problem


def test_a_row_with_the_wrong_number_of_fields(tmp_path, flight):
    lines = write(tmp_path / "1.csv", flight).read_text().splitlines()
    lines[LINE - 1] += ",7.5"
    (tmp_path / "1.csv").write_text("\n".join(lines) + "\n")
    p = only(errors(tmp_path / "1.csv"))
    assert p.row == LINE and "22 fields: expected 21" in p.problem


def test_non_numeric_cells_are_all_reported_with_row_and_column(tmp_path, flight):
    df = text_with(flight, {(ROW, "wind_speed"): "n/a?", (ROW + 3, "orientation_w"): "abc"})
    problems = errors(write(tmp_path / "1.csv", df))
    assert [(p.row, p.column) for p in problems] == [(LINE, "wind_speed"),
                                                     (LINE + 3, "orientation_w")]
    assert problems[0].problem == "'n/a?' is not a number: expected a finite number"


@pytest.mark.parametrize(("value", "what"), [("nan", "is NaN"), ("NaN", "is NaN"),
                                             ("inf", "is infinite"), ("-inf", "is infinite"),
                                             ("", "empty cell")])
def test_nan_and_infinite_values(tmp_path, flight, value, what):
    p = only(errors(write(tmp_path / "1.csv", text_with(flight, {(ROW, "velocity_y"): value}))))
    assert (p.row, p.column) == (LINE, "velocity_y")
    assert what in p.problem and "finite" in p.problem


def test_many_bad_cells_are_capped_with_a_count(tmp_path, flight):
    df = text_with(flight, {(r, "wind_speed"): "x" for r in range(20)})
    problems = errors(write(tmp_path / "1.csv", df))
    assert len(problems) == MAX_ROWS_PER_CHECK + 1
    assert "15 more row(s)" in problems[-1].problem and "up to row 21" in problems[-1].problem


def test_duplicate_timestamp(tmp_path, flight):
    flight.loc[ROW, "time"] = flight.loc[ROW - 1, "time"]
    p = only(errors(write(tmp_path / "1.csv", flight)))
    assert (p.row, p.column) == (LINE, "time") and "duplicate timestamp" in p.problem


def test_time_going_backwards(tmp_path, flight):
    flight.loc[ROW, "time"] = flight.loc[ROW - 1, "time"] - 0.05
    p = only(errors(write(tmp_path / "1.csv", flight)))
    assert (p.row, p.column) == (LINE, "time")
    assert "goes back in time" in p.problem and f"row {LINE - 1}" in p.problem


def test_a_gap_is_a_warning_with_its_row_not_an_error(tmp_path):
    df, _ = make_flight(seed=1, gap_at_s=20.0, gap_s=2.5)
    checked = check_flight(write(tmp_path / "1.csv", df))
    assert checked.ok and checked.table is not None
    w = only(checked.warnings)
    after = int(np.flatnonzero(df["time"].to_numpy() > 20.0)[0])
    assert (w.row, w.column, w.severity) == (after + 2, "time", "warning")
    assert "gap of" in w.problem and "new segment" in w.problem


def test_no_gps_fix(tmp_path, flight):
    flight[["position_x", "position_y"]] = 0.0
    assert "no GPS fix" in only(errors(write(tmp_path / "1.csv", flight))).problem


def test_latitude_out_of_range(tmp_path, flight):
    flight.loc[ROW, "position_y"] = 95.0
    p = only(errors(write(tmp_path / "1.csv", flight)))
    assert (p.row, p.column) == (LINE, "position_y") and "outside [-90, 90]" in p.problem


def test_longitude_out_of_range(tmp_path, flight):
    flight.loc[ROW, "position_x"] = -181.0
    p = only(errors(write(tmp_path / "1.csv", flight)))
    assert (p.row, p.column) == (LINE, "position_x") and "outside [-180, 180]" in p.problem


def test_swapped_coordinates_out_of_range_get_a_hint(tmp_path, flight):
    # a flight near Shanghai (latitude 31, longitude 121) with the two exchanged
    flight["position_x"], flight["position_y"] = 31.2, 121.5
    problems = errors(write(tmp_path / "1.csv", flight))
    assert len(problems) == MAX_ROWS_PER_CHECK + 1
    assert (problems[0].row, problems[0].column) == (2, "position_y")
    assert "latitude 121.5 is outside [-90, 90]" in problems[0].problem
    assert "swapped?" in problems[0].problem


def test_swapped_latitude_and_longitude_against_the_site(tmp_path, flight):
    flight[["position_x", "position_y"]] = flight[["position_y", "position_x"]].to_numpy()
    path = write(tmp_path / "1.csv", flight)
    assert errors(path) == []  # both are plausible coordinates somewhere on Earth...
    p = only(errors(path, FlightRules(site=SITE)))  # ...but not at the site
    assert (p.row, p.column) == (2, "position_y") and "swapped" in p.problem


def test_a_fix_outside_the_site(tmp_path, flight):
    flight.loc[ROW, ["position_x", "position_y"]] = (2.35, 48.85)  # Paris
    p = only(errors(write(tmp_path / "1.csv", flight), FlightRules(site=SITE)))
    assert (p.row, p.column) == (LINE, "position_y") and "outside the expected site" in p.problem


def test_a_flight_shorter_than_one_window_plus_horizon(tmp_path, flight):
    path = write(tmp_path / "1.csv", flight)  # 60 rows at 0.1 to 0.2 s: about 9 s
    assert errors(path, FlightRules(min_steps=60)) == []
    p = only(errors(path, FlightRules(min_steps=200)))
    assert "too short" in p.problem and "windows.ws + windows.hs = 200" in p.problem


def test_every_problem_of_a_file_is_collected(tmp_path, flight):
    flight.loc[ROW + 10, "time"] = flight.loc[ROW + 9, "time"]
    df = text_with(flight, {(ROW, "wind_speed"): "x", (ROW + 1, "battery_voltage"): "inf"})
    problems = errors(write(tmp_path / "1.csv", df))
    assert [(p.row, p.column) for p in problems] == [
        (LINE, "wind_speed"), (LINE + 1, "battery_voltage"), (LINE + 10, "time")]


def test_a_binary_file_is_not_read_as_csv(tmp_path):
    (tmp_path / "1.csv").write_bytes(b"time,wind\n\xff\xfe\x00garbage")
    p = only(errors(tmp_path / "1.csv"))
    assert "not UTF-8" in p.problem and p.row == 2


# parameters.csv and folders


def parameters(ids: list[int], route: str = "R1") -> pd.DataFrame:
    rows = [(i, 6.0, 0.0, 25, "2019-05-06", "15:56", route) for i in ids]
    return pd.DataFrame(rows, columns=list(PARAMETER_COLUMNS))


def test_a_flight_listed_twice_costs_that_flight_only(tmp_path):
    checked = check_parameters(write(tmp_path / "parameters.csv", parameters([1, 2, 3, 2])))
    p = only(checked.errors)
    assert (p.row, p.column, p.flight) == (5, "flight", 2)
    assert "listed twice (first at row 3)" in p.problem
    assert checked.table is not None and sorted(set(checked.table.index)) == [1, 2, 3]


def test_parameters_with_a_bad_number(tmp_path):
    df = parameters([1, 2]).astype(str)
    df.loc[1, "speed"] = "fast"
    p = only(check_parameters(write(tmp_path / "parameters.csv", df)).errors)
    assert (p.row, p.column, p.flight) == (3, "speed", 2) and "'fast' is not a number" in p.problem


def test_a_csv_missing_from_parameters_csv(tmp_path):
    root = write_dataset(tmp_path / "raw", n_flights=2)
    write(root / "parameters.csv", parameters([1]))
    plan = plan_folder(root)
    p = only(plan.problems)
    assert p.flight == 2 and p.file.endswith("2.csv") and "not in parameters.csv" in p.problem
    assert plan.chosen == [1]


def test_a_listed_flight_whose_csv_is_missing(tmp_path):
    root = write_dataset(tmp_path / "raw", n_flights=2)
    (root / "flights" / "2.csv").unlink()
    p = only(plan_folder(root).problems)
    assert p.flight == 2 and "listed in parameters.csv (row 3) but the file is missing" in p.problem


def test_a_route_filter_that_selects_nothing(tmp_path):
    root = write_dataset(tmp_path / "raw", n_flights=2)
    with pytest.raises(DataError) as info:
        plan_folder(root, routes=["R9"])
    assert info.value.column == "route" and "no flight is on route(s) R9" in str(info.value)
    assert "routes present: R1" in str(info.value)


def test_parameters_with_an_unknown_header_stop_the_folder(tmp_path):
    root = write_dataset(tmp_path / "raw", n_flights=1)
    write(root / "parameters.csv", parameters([1]).rename(columns={"route": "path"}))
    with pytest.raises(DataError) as info:
        plan_folder(root, routes=["R1"])
    assert info.value.column == "route" and "missing column" in str(info.value)


# the command


def test_validate_command_says_ok_or_names_row_and_column(tmp_path, flight, capsys):
    good = write(tmp_path / "1.csv", flight)
    bad = write(tmp_path / "2.csv", text_with(flight, {(ROW, "angular_x"): "oops"}))
    assert main(["validate", str(good)]) == 0
    assert f"OK   {good}" in capsys.readouterr().out
    assert main(["validate", str(good), str(bad)]) == 1
    out = capsys.readouterr().out
    assert f"BAD  {bad}" in out and f"row {LINE}, column 'angular_x': 'oops'" in out
    assert "1 of 2 file(s) usable" in out


def test_validate_a_folder_with_routes(tmp_path, capsys):
    root = write_dataset(tmp_path / "raw", n_flights=2, ground_tests=1)  # 3 is an A1 test
    results = validate_paths([root])
    assert "no GPS fix" in only(results[str(root / "flights" / "3.csv")]).problem
    assert main(["validate", str(root), "--routes", "R1"]) == 0
    assert "3 of 3 file(s) usable" in capsys.readouterr().out  # parameters.csv, 1.csv, 2.csv
