"""The CMU per-flight CSV format and parameters.csv: reading with validation.

Every problem is reported as a `DataError` that names the file, and the row and column where
there is one, and says what was expected.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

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


def _check_columns(file: Path, found: list[str], expected: tuple[str, ...]) -> None:
    missing = [c for c in expected if c not in found]
    extra = [c for c in found if c not in expected]
    if len(found) == 1 and len(expected) > 1:
        raise DataError(file, f"one column '{found[0]}' only: expected a comma-separated header "
                              f"with {', '.join(expected)}")
    if missing:
        raise DataError(file, f"missing column(s) {', '.join(missing)}"
                              + (f"; unexpected {', '.join(extra)}" if extra else ""),
                        column=missing[0])
    if extra:
        raise DataError(file, f"unexpected column(s) {', '.join(extra)}: expected exactly "
                              f"{', '.join(expected)}", column=extra[0])


def read_flight(path: str | Path) -> pd.DataFrame:
    """One flight as float64 columns, validated: numeric, finite, time strictly increasing.

    Row numbers in messages are file lines (the header is line 1).
    """
    path = Path(path)
    if not path.exists():
        raise DataError(path, "file not found")
    if path.stat().st_size == 0:
        raise DataError(path, "empty file: expected a header and rows")
    try:
        # blank lines are kept (as bad rows) so that row numbers stay file line numbers
        raw = pd.read_csv(path, dtype=str, keep_default_na=False, skip_blank_lines=False)
    except pd.errors.EmptyDataError as exc:
        raise DataError(path, "no header: expected a comma-separated header and rows") from exc
    except pd.errors.ParserError as exc:
        raise DataError(path, f"not a readable CSV ({exc})") from exc
    _check_columns(path, list(raw.columns), FLIGHT_COLUMNS)
    if raw.empty:
        raise DataError(path, "header only: expected at least one data row")
    blank = (raw == "").all(axis=1).to_numpy()
    if blank.any():
        raise DataError(path, "blank line: expected a row of numbers",
                        row=int(np.flatnonzero(blank)[0]) + 2)
    out = pd.DataFrame(index=raw.index)
    for col in FLIGHT_COLUMNS:
        values = pd.to_numeric(raw[col].str.strip(), errors="coerce")
        bad = values.isna() | ~np.isfinite(values.to_numpy(dtype=float, na_value=np.nan))
        if bad.any():
            i = int(np.flatnonzero(bad.to_numpy())[0])
            raise DataError(path, f"'{raw[col].iloc[i]}' is not a finite number", row=i + 2,
                            column=col)
        out[col] = values.astype(float)
    dt = np.diff(out["time"].to_numpy())
    if (dt <= 0).any():
        i = int(np.flatnonzero(dt <= 0)[0]) + 1
        kind = "repeats the previous timestamp" if dt[i - 1] == 0 else "goes back in time"
        raise DataError(path, f"time {out['time'].iloc[i]} {kind}: expected strictly "
                              "increasing time", row=i + 2, column="time")
    lon, lat = out["position_x"].to_numpy(), out["position_y"].to_numpy()
    if (np.abs(lat) > 90).any():
        i = int(np.flatnonzero(np.abs(lat) > 90)[0])
        raise DataError(path, f"latitude {lat[i]} is outside [-90, 90] (position_y is latitude, "
                              "position_x longitude)", row=i + 2, column="position_y")
    if (np.abs(lon) > 180).any():
        i = int(np.flatnonzero(np.abs(lon) > 180)[0])
        raise DataError(path, f"longitude {lon[i]} is outside [-180, 180]", row=i + 2,
                        column="position_x")
    if ((lat == 0) & (lon == 0)).all():
        raise DataError(path, "no GPS fix: latitude and longitude are 0 in every row")
    return out


def read_parameters(path: str | Path) -> pd.DataFrame:
    """parameters.csv indexed by flight id (int), one row per flight."""
    path = Path(path)
    if not path.exists():
        raise DataError(path, "file not found")
    try:
        raw = pd.read_csv(path, dtype=str, keep_default_na=False)
    except (pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
        raise DataError(path, f"not a readable CSV ({exc})") from exc
    _check_columns(path, list(raw.columns), PARAMETER_COLUMNS)
    ids = pd.to_numeric(raw["flight"], errors="coerce")
    if ids.isna().any():
        i = int(np.flatnonzero(ids.isna().to_numpy())[0])
        raise DataError(path, f"flight id '{raw['flight'].iloc[i]}' is not an integer",
                        row=i + 2, column="flight")
    dup = ids.duplicated()
    if dup.any():
        i = int(np.flatnonzero(dup.to_numpy())[0])
        raise DataError(path, f"flight {int(ids.iloc[i])} is listed twice", row=i + 2,
                        column="flight")
    out = raw.assign(flight=ids.astype(int)).set_index("flight")
    for col in ("speed", "payload", "altitude"):
        values = pd.to_numeric(out[col], errors="coerce")
        if values.isna().any():
            i = int(np.flatnonzero(values.isna().to_numpy())[0])
            raise DataError(path, f"'{out[col].iloc[i]}' is not a number", row=i + 2, column=col)
        out[col] = values.astype(float)
    return out


def flight_id(path: Path) -> int:
    """The flight id of `flights/<id>.csv`."""
    try:
        return int(path.stem)
    except ValueError as exc:
        raise DataError(path, "file name is not <flight id>.csv") from exc
