"""The CMU per-flight CSV format and parameters.csv: reading with validation.

Every problem is reported as a `DataError` that names the file, and the row and column where
there is one, and says what was expected.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import pandas as pd

if TYPE_CHECKING:
    from mlfst.validate import Checked

FLIGHT_COLUMNS: tuple[str, ...] = (
    "time", "wind_speed", "wind_angle", "battery_voltage", "battery_current",
    "position_x", "position_y", "position_z",
    "orientation_x", "orientation_y", "orientation_z", "orientation_w",
    "velocity_x", "velocity_y", "velocity_z",
    "angular_x", "angular_y", "angular_z",
    "linear_acceleration_x", "linear_acceleration_y", "linear_acceleration_z",
)
PARAMETER_COLUMNS: tuple[str, ...] = (
    "flight", "speed", "payload", "altitude", "date", "local_time", "route",
)


class DataError(ValueError):
    """Input that does not match the expected format; the message says where and what."""

    def __init__(self, file: str | Path, problem: str, row: int | None = None,
                 column: str | None = None) -> None:
        self.file, self.problem, self.row, self.column = str(file), problem, row, column
        where = [self.file]
        if row is not None:
            where.append(f"row {row}")
        if column is not None:
            where.append(f"column '{column}'")
        super().__init__(f"{', '.join(where)}: {problem}")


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

    Raises a DataError for the first problem that `mlfst.validate.check_flight` finds (it
    collects all of them). Row numbers in messages are file lines (the header is line 1).
    """
    from mlfst.validate import check_flight  # validate builds on this module's format

    return _first_error_or(check_flight(path))


def read_parameters(path: str | Path) -> pd.DataFrame:
    """parameters.csv indexed by flight id (int), one row per flight; any problem is an error.

    The prepare stage uses `mlfst.validate.check_parameters`, where one bad row costs one flight.
    """
    from mlfst.validate import check_parameters

    return _first_error_or(check_parameters(path)).drop(columns="_row")


def flight_id(path: Path) -> int:
    """The flight id of `flights/<id>.csv`."""
    try:
        return int(path.stem)
    except ValueError as exc:
        raise DataError(path, "file name is not <flight id>.csv") from exc
