"""Reading CMU flight CSVs and parameters.csv: good input passes, bad input says where and what."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mlfst.data.schema import FLIGHT_COLUMNS, PARAMETER_COLUMNS, DataError
from mlfst.data.validate import read_flight, read_parameters
from synthetic import make_flight

# Row 4 of the table is line 6 of the file: the header is line 1.
ROW, LINE = 4, 6


@pytest.fixture
def flight() -> pd.DataFrame:
    df, _ = make_flight(seed=3)
    return df.head(40).reset_index(drop=True)


def write(path: Path, df: pd.DataFrame) -> Path:
    df.to_csv(path, index=False)
    return path


def with_cell(df: pd.DataFrame, column: str, value: str) -> pd.DataFrame:
    """The table as text with one cell (row ROW) replaced by `value`."""
    text = df.astype(object).astype(str)
    text.loc[ROW, column] = value
    return text


def error_of(path: Path) -> DataError:
    with pytest.raises(DataError) as info:
        read_flight(path)
    return info.value


def assert_names(err: DataError, path: Path, row: int | None, column: str | None) -> None:
    msg = str(err)
    assert str(path) in msg
    assert err.row == row
    assert err.column == column
    if row is not None:
        assert f"row {row}" in msg
    if column is not None:
        assert f"'{column}'" in msg


def test_good_flight_reads_as_float_columns_in_order(tmp_path, flight):
    out = read_flight(write(tmp_path / "1.csv", flight))
    assert list(out.columns) == list(FLIGHT_COLUMNS)
    assert (out.dtypes == np.float64).all()
    np.testing.assert_allclose(out.to_numpy(), flight.to_numpy(), rtol=1e-12)


def test_missing_file_names_the_file(tmp_path):
    assert_names(error_of(tmp_path / "7.csv"), tmp_path / "7.csv", None, None)


def test_empty_file(tmp_path):
    path = tmp_path / "1.csv"
    path.write_text("")
    err = error_of(path)
    assert_names(err, path, None, None)
    assert "empty" in str(err)


def test_file_with_only_a_blank_line_is_a_data_error(tmp_path):
    path = tmp_path / "1.csv"
    path.write_text("\n")
    assert_names(error_of(path), path, None, None)


def test_header_only(tmp_path, flight):
    path = write(tmp_path / "1.csv", flight.head(0))
    err = error_of(path)
    assert_names(err, path, None, None)
    assert "header only" in str(err)


def test_missing_column_is_named(tmp_path, flight):
    path = write(tmp_path / "1.csv", flight.drop(columns="battery_current"))
    err = error_of(path)
    assert_names(err, path, None, "battery_current")
    assert "missing" in str(err)


def test_extra_column_is_ignored(tmp_path, flight):
    path = write(tmp_path / "1.csv", flight.assign(altitude_agl=1.0))
    assert list(read_flight(path).columns) == list(flight.columns)


def test_renamed_column_names_the_missing_and_the_unexpected_one(tmp_path, flight):
    path = write(tmp_path / "1.csv", flight.rename(columns={"wind_angle": "wind_direction"}))
    err = error_of(path)
    assert_names(err, path, None, "wind_angle")
    assert "wind_direction" in str(err)


def test_semicolon_delimiter_asks_for_commas(tmp_path, flight):
    path = tmp_path / "1.csv"
    flight.to_csv(path, index=False, sep=";")
    err = error_of(path)
    assert_names(err, path, None, None)
    assert "comma-separated" in str(err)


@pytest.mark.parametrize("column", ["wind_speed", "orientation_w", "linear_acceleration_z"])
def test_non_numeric_cell_names_row_and_column(tmp_path, flight, column):
    path = write(tmp_path / "1.csv", with_cell(flight, column, "n/a?"))
    err = error_of(path)
    assert_names(err, path, LINE, column)
    assert "'n/a?'" in str(err)


@pytest.mark.parametrize("value", ["nan", "NaN", "inf", "-inf", ""])
def test_nan_inf_and_blank_cells_are_rejected(tmp_path, flight, value):
    path = write(tmp_path / "1.csv", with_cell(flight, "velocity_y", value))
    err = error_of(path)
    assert_names(err, path, LINE, "velocity_y")
    assert "finite" in str(err)


def test_blank_line_is_reported_at_its_file_line(tmp_path, flight):
    path = write(tmp_path / "1.csv", with_cell(flight, "wind_speed", "bad"))
    lines = path.read_text().splitlines()
    lines.insert(2, "")                      # a blank line 3, before the bad cell
    path.write_text("\n".join(lines) + "\n")
    err = error_of(path)
    assert err.row == 3 and "blank line" in str(err)


def test_columns_in_another_order_are_accepted_and_reordered(tmp_path, flight):
    path = write(tmp_path / "1.csv", flight[list(FLIGHT_COLUMNS)[::-1]])
    out = read_flight(path)
    assert list(out.columns) == list(FLIGHT_COLUMNS)
    np.testing.assert_allclose(out["time"], flight["time"])


def test_duplicate_timestamp(tmp_path, flight):
    flight.loc[ROW, "time"] = flight.loc[ROW - 1, "time"]
    path = write(tmp_path / "1.csv", flight)
    err = error_of(path)
    assert_names(err, path, LINE, "time")
    assert "repeats" in str(err)


def test_time_going_backwards(tmp_path, flight):
    flight.loc[ROW, "time"] = flight.loc[ROW - 1, "time"] - 0.05
    path = write(tmp_path / "1.csv", flight)
    err = error_of(path)
    assert_names(err, path, LINE, "time")
    assert "back in time" in str(err)


def test_latitude_out_of_range(tmp_path, flight):
    flight.loc[ROW, "position_y"] = 95.0
    path = write(tmp_path / "1.csv", flight)
    err = error_of(path)
    assert_names(err, path, LINE, "position_y")
    assert "latitude" in str(err)


def test_longitude_out_of_range(tmp_path, flight):
    flight.loc[ROW, "position_x"] = -181.0
    path = write(tmp_path / "1.csv", flight)
    assert_names(error_of(path), path, LINE, "position_x")


def test_no_gps_fix(tmp_path, flight):
    flight[["position_x", "position_y"]] = 0.0
    path = write(tmp_path / "1.csv", flight)
    err = error_of(path)
    assert_names(err, path, None, None)
    assert "no GPS fix" in str(err)


def test_a_single_zero_fix_is_a_glitch_row(tmp_path, flight):
    # a receiver's "no fix" row in mid-flight: not a position 6,000 km away
    flight.loc[ROW, ["position_x", "position_y", "position_z"]] = 0.0
    err = error_of(write(tmp_path / "1.csv", flight))
    assert err.row == ROW + 2 and "no GPS fix" in str(err)


def parameters(ids: list[int]) -> pd.DataFrame:
    rows = [(i, 6.0, 0.0, 25, "2019-05-06", "15:56", "R1") for i in ids]
    return pd.DataFrame(rows, columns=list(PARAMETER_COLUMNS))


def test_parameters_are_indexed_by_flight(tmp_path):
    path = write(tmp_path / "parameters.csv", parameters([3, 1, 2]))
    out = read_parameters(path)
    assert sorted(out.index) == [1, 2, 3]
    assert out.loc[2, "speed"] == 6.0
    assert out.loc[2, "route"] == "R1"


def test_parameters_with_duplicated_flight_id(tmp_path):
    path = write(tmp_path / "parameters.csv", parameters([1, 2, 3, 2]))
    with pytest.raises(DataError) as info:
        read_parameters(path)
    # Flight 2 appears again in table row 3, i.e. line 5.
    assert_names(info.value, path, 5, "flight")
    assert "flight 2" in str(info.value)


def test_read_flight_raises_the_first_problem_and_counts_the_others(tmp_path, flight):
    text = with_cell(flight, "wind_speed", "bad")
    text.loc[ROW + 2, "angular_y"] = "inf"
    err = error_of(write(tmp_path / "1.csv", text))
    assert_names(err, tmp_path / "1.csv", LINE, "wind_speed")
    assert "(and 1 more problem(s): mlfst validate" in str(err)
