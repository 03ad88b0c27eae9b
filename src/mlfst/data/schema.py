"""The CMU per-flight CSV format and parameters.csv: their columns, and the error that says where
input breaks them.

A `DataError` names the file, and the row and column where there is one, and says what was
expected. The checks, and the readers that apply them, are in `mlfst.data.validate`, which builds on
this module.
"""

from __future__ import annotations

from pathlib import Path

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


def flight_id(path: Path) -> int:
    """The flight id of `flights/<id>.csv`."""
    try:
        return int(path.stem)
    except ValueError as exc:
        raise DataError(path, "file name is not <flight id>.csv") from exc
