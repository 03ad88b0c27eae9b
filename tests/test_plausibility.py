"""Physically impossible telemetry (data.plausibility): validate names the glitch row and column,
prepare drops it (data.on_glitch) and records it, harmless quirks pass; file modes of outputs.

Every glitch is put at a row that hypothesis or a seeded generator draws, with a size drawn
beyond the limit, so no test depends on one chosen row.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mlfst import atomic
from mlfst.cli import main
from mlfst.data.plausibility import Limits, jump_glitches
from mlfst.data.prepare import prepare_checked, prepare_flight
from mlfst.data.schema import DataError
from mlfst.data.validate import FlightRules, check_flight, read_flight, validate_paths
from synthetic import make_flight, write_dataset

SITE = {"lat": [40.0, 41.0], "lon": [-80.5, -79.0], "alt": [0.0, 1500.0]}
RULES = FlightRules(site=SITE)
FAST = settings(max_examples=15, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture])


@pytest.fixture(scope="module")
def flight() -> pd.DataFrame:
    df, _ = make_flight(seed=11)
    return df


# kind -> (the column it damages, the column validate must name, how it damages it)
GLITCHES = {
    "altitude up": ("position_z", "position_z", lambda v, s: v + 1000.0 * s),
    "altitude down": ("position_z", "position_z", lambda v, s: v - 400.0 * s),
    "latitude jump": ("position_y", "position_y", lambda v, s: v + 0.002 * s),
    "longitude jump": ("position_x", "position_x", lambda v, s: v - 0.003 * s),
    "velocity": ("velocity_x", "velocity_x", lambda v, s: 41.0 * s),
    "acceleration": ("linear_acceleration_y", "linear_acceleration_y", lambda v, s: -51.0 * s),
    "angular rate": ("angular_z", "angular_z", lambda v, s: 10.5 * s),
    "quaternion": ("orientation_w", "orientation_w", lambda v, s: 2.0 * s),
    "battery voltage": ("battery_voltage", "battery_voltage", lambda v, s: v + 20.0 * s),
    "wind speed": ("wind_speed", "wind_speed", lambda v, s: -v - s),
}
KINDS = sorted(GLITCHES)


def damaged(df: pd.DataFrame, row: int, kind: str, size: float) -> pd.DataFrame:
    col, _, how = GLITCHES[kind]
    out = df.copy()
    out.loc[row, col] = how(out.loc[row, col], size)
    return out


def test_every_clean_synthetic_flight_passes(flight: pd.DataFrame, tmp_path: Path) -> None:
    path = tmp_path / "1.csv"
    flight.to_csv(path, index=False)
    assert check_flight(path, RULES).problems == []


@FAST
@given(data=st.data(), kind=st.sampled_from(KINDS), size=st.floats(1.0, 1e4))
def test_validate_names_the_glitch_row_and_column(flight, tmp_path, data, kind, size) -> None:
    row = data.draw(st.integers(0, len(flight) - 1), label="row")
    path = tmp_path / "1.csv"
    damaged(flight, row, kind, size).to_csv(path, index=False)
    checked = check_flight(path, RULES)
    line = row + 2  # the header is line 1
    assert not checked.ok
    assert [(p.row, p.column, p.kind) for p in checked.errors] == [
        (line, GLITCHES[kind][1], "glitch")], checked.errors
    assert list(checked.glitches) == [line]


@FAST
@given(data=st.data(), kind=st.sampled_from(KINDS), size=st.floats(1.0, 1e3))
def test_prepare_drops_the_glitch_row_and_records_it(flight, tmp_path, cfg, data, kind, size
                                                     ) -> None:
    row = data.draw(st.integers(1, len(flight) - 2), label="row")
    raw = tmp_path / "raw"
    (raw / "flights").mkdir(parents=True, exist_ok=True)
    damaged(flight, row, kind, size).to_csv(raw / "flights" / "1.csv", index=False)
    prepared = prepare_checked(raw, cfg["data"], rules=RULES, progress=False)
    q = prepared.quality
    assert q.flights_used == 1 and q.skipped == []
    assert [(d["flight"], d["row"]) for d in q.dropped_rows] == [(1, row + 2)]
    assert GLITCHES[kind][1] in q.dropped_rows[0]["reason"]
    # exactly the flight without that row
    clean = flight.drop(index=row).reset_index(drop=True)
    expected = prepare_flight(clean, 1, cfg["data"])
    pd.testing.assert_frame_equal(prepared.steps, expected)


def _one_glitch(flight: pd.DataFrame, root: Path, seed: int) -> tuple[Path, int]:
    rng = np.random.default_rng(seed)
    row = int(rng.integers(1, len(flight) - 1))
    raw = write_dataset(root, n_flights=2)
    damaged(flight, row, KINDS[seed % len(KINDS)], 2.0).to_csv(raw / "flights" / "1.csv",
                                                             index=False)
    return raw, row + 2


@pytest.mark.parametrize("seed", [0, 1])
def test_on_glitch_skip_flight_and_error(flight, tmp_path, cfg, seed) -> None:
    raw, line = _one_glitch(flight, tmp_path / "raw", seed)
    report = tmp_path / "data_quality.json"
    cfg["data"]["on_glitch"] = "skip_flight"
    q = prepare_checked(raw, cfg["data"], rules=RULES, progress=False, report=report).quality
    assert [d["flight"] for d in q.skipped] == [1] and q.dropped_rows == []
    assert q.skipped[0]["problems"][0]["row"] == line
    assert json.loads(report.read_text())["skipped"][0]["flight"] == 1
    cfg["data"]["on_glitch"] = "error"
    with pytest.raises(DataError, match="on_glitch is error") as err:
        prepare_checked(raw, cfg["data"], rules=RULES, progress=False)
    assert err.value.row == line
    cfg["data"]["on_glitch"] = "sometimes"
    with pytest.raises(ValueError, match="on_glitch"):
        prepare_checked(raw, cfg["data"], rules=RULES, progress=False)


def test_dropped_rows_are_in_data_quality_json(flight, tmp_path, cfg) -> None:
    raw, line = _one_glitch(flight, tmp_path / "raw", 3)
    report = tmp_path / "data_quality.json"
    prepare_checked(raw, cfg["data"], rules=RULES, progress=False, report=report)
    q = json.loads(report.read_text())
    assert q["on_glitch"] == "drop_row" and q["rows_dropped"] == 1
    assert q["dropped_rows"][0]["row"] == line and q["dropped_rows"][0]["file"].endswith("1.csv")


def test_a_wrong_column_is_a_bad_flight_not_many_dropped_rows(flight, tmp_path, cfg) -> None:
    raw = write_dataset(tmp_path / "raw", n_flights=2)
    bad = flight.copy()
    for c in ("velocity_x", "velocity_y", "velocity_z"):
        bad[c] *= 100.0  # cm/s logged as m/s
    bad.to_csv(raw / "flights" / "1.csv", index=False)
    q = prepare_checked(raw, cfg["data"], rules=RULES, progress=False).quality
    assert [d["flight"] for d in q.skipped] == [1] and q.dropped_rows == []
    assert "max_glitch_fraction" in q.skipped[0]["reason"]


def test_most_fixes_outside_the_site_is_a_site_error(flight, tmp_path) -> None:
    elsewhere = flight.copy()
    elsewhere["position_y"] += 3.0
    path = tmp_path / "1.csv"
    elsewhere.to_csv(path, index=False)
    errors = check_flight(path, RULES).errors
    assert errors and {p.kind for p in errors} == {"site"}
    assert check_flight(path, FlightRules()).ok  # without a site: plausible


def test_limits_come_from_the_config(cfg) -> None:
    limits = Limits.from_config(cfg["data"])
    assert limits == Limits()  # the code's defaults are conf/data's
    cfg["data"]["plausibility"]["max_speed_mps"] = 5.0
    assert Limits.from_config(cfg["data"]).max_speed_mps == 5.0
    assert Limits.from_config({}) == Limits()  # an older checkpoint's config
    with pytest.raises(ValueError, match="unknown key"):
        Limits.from_config({"plausibility": {"max_sped_mps": 1.0}})


def test_a_glitch_in_the_first_row_condemns_that_row_only() -> None:
    rng = np.random.default_rng(5)
    t = np.arange(50) * 0.1
    lat = 40.45 + np.cumsum(rng.normal(0, 1e-6, 50))
    lon = np.full(50, -79.78)
    alt = np.full(50, 270.0)
    lat[0] += 0.01
    assert [j.row for j in jump_glitches(t, lat, lon, alt, 60.0)] == [0]
    lat[0] -= 0.01
    k = int(rng.integers(1, 50))
    lat[k] += 0.01
    assert [(j.row, j.ref) for j in jump_glitches(t, lat, lon, alt, 60.0)] == [(k, k - 1)]


# Harmless quirks

def test_trailing_blank_lines_are_accepted(flight, tmp_path) -> None:
    path = tmp_path / "1.csv"
    flight.to_csv(path, index=False)
    plain = read_flight(path)
    for tail in ("\n", "\n\n", "\r\n  \n", ",,,\n\n"):
        path.write_text(flight.to_csv(index=False) + tail)
        checked = check_flight(path, RULES)
        assert checked.problems == [], (tail, checked.problems)
        pd.testing.assert_frame_equal(read_flight(path), plain)


def test_a_blank_line_between_rows_stays_an_error(flight, tmp_path) -> None:
    lines = flight.to_csv(index=False).splitlines()
    k = int(np.random.default_rng(2).integers(2, len(lines) - 1))
    path = tmp_path / "1.csv"
    path.write_text("\n".join([*lines[:k], "", *lines[k:]]) + "\n\n")
    errors = check_flight(path, RULES).errors
    assert [(p.row, "blank line" in p.problem) for p in errors] == [(k + 1, True)]


def test_header_and_blank_lines_only_is_header_only(flight, tmp_path) -> None:
    path = tmp_path / "1.csv"
    path.write_text(",".join(flight.columns) + "\n\n\n")
    (p,) = check_flight(path).errors
    assert "header only" in p.problem


def test_cli_validate_rejects_a_glitch_and_names_it(flight, tmp_path, capsys) -> None:
    rng = np.random.default_rng(7)
    row = int(rng.integers(1, len(flight) - 1))
    path = tmp_path / "1.csv"
    damaged(flight, row, "altitude up", 1000.0).to_csv(path, index=False)
    assert main(["validate", str(path)]) == 1
    out = capsys.readouterr().out
    assert "BAD" in out and f"row {row + 2}, column 'position_z'" in out
    assert validate_paths([path], RULES)[str(path)][0].kind == "glitch"


# File modes

@pytest.mark.parametrize("umask", [0o022, 0o002, 0o077])
def test_atomic_writes_get_the_mode_open_gives(tmp_path, umask) -> None:
    old = os.umask(umask)
    try:
        plain = tmp_path / "plain.txt"
        with open(plain, "w") as f:
            f.write("x")
        atomic.write_json(tmp_path / "a.json", {"a": 1})
        atomic.write_text(tmp_path / "b.txt", "b")
        atomic.save_npy(tmp_path / "c.npy", np.zeros(2))
        atomic.write_text(tmp_path / "b.txt", "again")  # replacing keeps it
    finally:
        os.umask(old)
    want = plain.stat().st_mode & 0o777
    assert want == 0o666 & ~umask
    for name in ("a.json", "b.txt", "c.npy"):
        assert (tmp_path / name).stat().st_mode & 0o777 == want, name
    assert not list(tmp_path.glob(".*.tmp"))  # no temporary file left behind
