"""Every door a bad row comes through judges it the same: `mlfst validate`, prepare (and so
`evaluate --flights`), the monitor on a flight file, the monitor on stdin (a drone column) and
the served model (a table of rows, as MLflow hands it over).

One synthetic flight gets one damaged row per row rule, far apart; each door must name exactly
the damaged rows, no more and no fewer. Text damage (a cell that is not a number, a cut line, an
over-long or non-UTF-8 line) reaches the doors that read text; the served model gets typed
columns, so it sees the numeric damage only.
"""

from __future__ import annotations

import io
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mlfst.data.plausibility import Limits
from mlfst.data.prepare import prepare_checked
from mlfst.data.schema import DataError
from mlfst.data.validate import FlightRules, check_flight
from mlfst.monitor.backends import load_predictor
from mlfst.monitor.fleet import Monitor
from mlfst.monitor.serving import MAX_REPORTED, monitor_frame
from mlfst.monitor.stream import run_stream
from synthetic import make_flight

DAY_S = 86_400.0


def _set(**values: float):
    def change(r: pd.Series, prev: pd.Series) -> None:
        for c, v in values.items():
            r[c] = v
    return change


def _shift(column: str, by: float):
    def change(r: pd.Series, prev: pd.Series) -> None:
        r[column] = r[column] + by
    return change


def _time(how: str):
    def change(r: pd.Series, prev: pd.Series) -> None:
        r["time"] = {"repeat": prev["time"], "back": prev["time"] - 0.05,
                     "ahead": r["time"] + DAY_S}[how]
    return change


# rule -> the change to one row (given the row before it); every one a bad row at every door
NUMERIC = {
    "not finite (nan)": _set(wind_speed=np.nan),
    "not finite (inf)": _set(velocity_y=np.inf),
    "latitude out of range": _set(position_y=95.0),
    "longitude out of range": _set(position_x=190.0),
    "no GPS fix (0, 0, 0)": _set(position_x=0.0, position_y=0.0, position_z=0.0),
    "no GPS fix (near 0, 0)": _set(position_x=0.0004, position_y=-0.0003),
    "speed": _set(velocity_x=400.0),
    "acceleration": _set(linear_acceleration_z=-300.0),
    "angular rate": _set(angular_y=40.0),
    "quaternion zero": _set(orientation_x=0.0, orientation_y=0.0, orientation_z=0.0,
                            orientation_w=0.0),
    "quaternion length": _set(orientation_w=3.0),
    "battery 0 V": _set(battery_voltage=0.0),
    "battery over the pack": _set(battery_voltage=30.0),
    "battery current": _set(battery_current=1e5),
    "wind speed": _set(wind_speed=-5.0),
    "time repeats": _time("repeat"),
    "time goes back": _time("back"),
    "time a day ahead": _time("ahead"),
    "position jump": _shift("position_y", 0.01),
    "altitude jump": _shift("position_z", 5000.0),
}
# rule -> the damaged line's text, from the good line's
TEXT = {
    "not a number": lambda line: ",".join(["x", *line.split(",")[1:]]),
    "empty cell": lambda line: ",".join([*line.split(",")[:3], "", *line.split(",")[4:]]),
    "cut line": lambda line: line[: len(line) // 2],
    "over-long line": lambda line: line + "," + "9" * 200_000,
    "not UTF-8": lambda line: line[:10] + "\udcff" + line[11:],
}
SPACING = 20   # rows between damaged rows: every rule judged on its own
FIRST = 30     # the first damaged row (a drone's first fix is never one)



def damaged(rules: dict, df: pd.DataFrame) -> tuple[pd.DataFrame, dict[int, str]]:
    """The flight with one row per rule changed; file line (header: line 1) -> rule."""
    df = df.copy()
    lines = {}
    for k, (rule, change) in enumerate(rules.items()):
        i = FIRST + SPACING * k
        assert i < len(df) - 2
        r = df.iloc[i].copy()
        change(r, df.iloc[i - 1])
        df.iloc[i] = r
        lines[i + 2] = rule
    return df, lines


def csv_text(df: pd.DataFrame, text_damage: dict[int, str] | None = None,
             drone: str | None = None) -> bytes:
    text = (df.assign(drone=drone)[["drone", *df.columns]] if drone else df).to_csv(
        index=False, float_format="%.10g")
    out = text.splitlines()
    for line, rule in (text_damage or {}).items():
        out[line - 1] = TEXT[rule](out[line - 1]) if not drone else ",".join(
            [drone, TEXT[rule](out[line - 1].split(",", 1)[1])])
    return ("\n".join(out) + "\n").encode("utf-8", "surrogateescape")


def validate_rows(path: Path, rules: FlightRules) -> set[int]:
    checked = check_flight(path, rules)
    named = {p.row for p in checked.errors if p.row is not None}
    return named | set(checked.glitches)


def monitor_rows(ckpt: Path, data: bytes) -> set[int]:
    out, err = io.StringIO(), io.StringIO()
    monitor = Monitor(load_predictor(str(ckpt), threads=1))
    run_stream(io.BytesIO(data), out, err, monitor, "door", "1")
    assert out.getvalue(), "the monitor wrote no record"
    return {int(m) for m in re.findall(r"^door: line (\d+): (?!warning).*skipped$",
                                       err.getvalue(), re.M)}


def assert_served(ckpt: Path, df: pd.DataFrame, expected: set[int]) -> None:
    """The served model refuses the request, counting the bad rows and naming the first
    MAX_REPORTED (rows numbered from 0: file line - 2)."""
    monitor = Monitor(load_predictor(str(ckpt), threads=1))
    with pytest.raises(DataError) as err:
        monitor_frame(monitor, df.assign(drone="1"))
    text = str(err.value)
    assert f"{len(expected)} bad row(s)" in text
    named = {int(m) + 2 for m in re.findall(r"row (\d+): ", text)}
    assert named == set(sorted(expected)[:MAX_REPORTED])


def test_every_door_names_the_same_bad_rows(ckpt, tmp_path, _composed_cfg):
    flight, _ = make_flight(seed=4)
    numeric, numeric_lines = damaged(NUMERIC, flight)
    first_text = FIRST + SPACING * len(NUMERIC)
    text_lines = {first_text + 2 + SPACING * k: rule for k, rule in enumerate(TEXT)}
    assert max(text_lines) < len(flight)
    expected = set(numeric_lines) | set(text_lines)
    data = csv_text(numeric, text_lines)
    path = tmp_path / "flights" / "1.csv"
    path.parent.mkdir()
    path.write_bytes(data)
    rules = FlightRules(limits=Limits.from_config(_composed_cfg["data"]))

    assert validate_rows(path, rules) == expected
    assert monitor_rows(ckpt, data) == expected
    assert monitor_rows(ckpt, csv_text(numeric, text_lines, drone="1")) == expected
    assert_served(ckpt, numeric, set(numeric_lines))

    # prepare drops the glitch rows (those not errors of the file: a cell that is not a
    # number, a coordinate out of range and damaged text cost the flight)
    glitch_only = {line: r for line, r in numeric_lines.items()
                   if not r.startswith(("not finite", "latitude", "longitude"))}
    only, lines = damaged({r: NUMERIC[r] for r in glitch_only.values()}, flight)
    path.write_bytes(csv_text(only))
    data_cfg = {**_composed_cfg["data"], "routes": None}
    data_cfg["plausibility"] = {**data_cfg["plausibility"], "max_glitch_fraction": 0.1}
    quality = prepare_checked(tmp_path, data_cfg, progress=False).quality
    assert {d["row"] for d in quality.dropped_rows} == set(lines)
    assert validate_rows(path, rules) == set(lines) == monitor_rows(ckpt, csv_text(only))


def test_height_is_judged_against_the_ground_alike(ckpt, tmp_path, _composed_cfg):
    """A ground_alt column so far below that the highest fifth of the rows is over height_m's
    500 m above it: those rows, and only those, at every door."""
    flight, _ = make_flight(seed=4)
    alt = flight["position_z"].to_numpy()
    ground = float(np.quantile(alt, 0.8)) - 500.0
    expected = {int(i) + 2 for i in np.flatnonzero(alt > ground + 500.0)}
    assert 10 < len(expected) < len(flight) / 2
    df = flight.assign(ground_alt=ground)
    path = tmp_path / "1.csv"
    path.write_bytes(csv_text(df))
    rules = FlightRules(limits=Limits.from_config(_composed_cfg["data"]))
    assert validate_rows(path, rules) == expected
    assert monitor_rows(ckpt, csv_text(df)) == expected
    assert monitor_rows(ckpt, csv_text(df, drone="1")) == expected
    assert_served(ckpt, df, expected)
    # without the column the first fix, on the ground, is the reference: no row is too high
    (tmp_path / "2.csv").write_bytes(csv_text(flight))
    assert validate_rows(tmp_path / "2.csv", rules) == set()
