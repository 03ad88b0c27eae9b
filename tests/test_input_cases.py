"""The cases of a bad file, each at validate and at the monitor: the right result or one clear
line, never a traceback (the issue's corpus: encodings, compression, over-long lines, a stamp a
day ahead, a battery at 0 V, units that look wrong, the operating system's refusals)."""

from __future__ import annotations

import bz2
import gzip
import io
import lzma
import os
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mlfst.cli import main
from mlfst.data.plausibility import Limits
from mlfst.data.prepare import prepare_checked
from mlfst.data.validate import FlightRules, check_flight
from mlfst.monitor.backends import load_predictor
from mlfst.monitor.fleet import Monitor
from mlfst.monitor.stream import run_stream
from synthetic import make_flight

SITE = {"lat": [40.0, 41.0], "lon": [-80.5, -79.0], "alt": [0.0, 1500.0]}



@pytest.fixture(scope="module")
def flight() -> pd.DataFrame:
    return make_flight(seed=6)[0]


@pytest.fixture
def rules(_composed_cfg) -> FlightRules:
    return FlightRules(limits=Limits.from_config(_composed_cfg["data"]))


def text(df: pd.DataFrame) -> bytes:
    return df.to_csv(index=False).encode()


def monitor(ckpt: Path, data: bytes, ground: float | None = None) -> tuple[list[str], str]:
    out, err = io.StringIO(), io.StringIO()
    m = Monitor(load_predictor(str(ckpt), threads=1))
    m.checks.default_ground = ground
    run_stream(io.BytesIO(data), out, err, m, "case", "1")
    return out.getvalue().splitlines(), err.getvalue()


def checked(tmp_path: Path, data: bytes, rules: FlightRules, name: str = "1.csv"):
    path = tmp_path / name
    path.write_bytes(data)
    return check_flight(path, rules)


def test_a_byte_order_mark_is_read_at_every_door(ckpt, tmp_path, flight, rules):
    data = b"\xef\xbb\xbf" + text(flight)
    assert checked(tmp_path, data, rules).ok
    records, err = monitor(ckpt, data)
    assert records and "skipped" not in err


def test_gzip_is_read_and_other_compressions_refused_by_name(ckpt, tmp_path, flight, rules):
    data = gzip.compress(text(flight))
    assert checked(tmp_path, data, rules, "1.csv.gz").ok
    plain, _ = monitor(ckpt, text(flight))
    assert monitor(ckpt, data)[0] == plain
    for pack, name in ((bz2.compress, "bzip2"), (lzma.compress, "xz")):
        p = checked(tmp_path, pack(text(flight)), rules).errors
        assert len(p) == 1 and f"{name}-compressed" in p[0].problem
        with pytest.raises(Exception, match=f"{name}-compressed"):
            monitor(ckpt, pack(text(flight)))
    utf16 = flight.to_csv(index=False).encode("utf-16")
    assert "UTF-16" in checked(tmp_path, utf16, rules).errors[0].problem


def test_a_cut_gzip_is_one_clear_problem(tmp_path, flight, rules):
    data = gzip.compress(text(flight))
    p = checked(tmp_path, data[: len(data) // 2], rules).errors
    assert len(p) == 1 and "gzip data is corrupt or cut" in p[0].problem


def test_a_1_mb_line_on_stdin_is_skipped_and_the_stream_goes_on(ckpt, flight):
    lines = flight.assign(drone="a")[["drone", *flight.columns]].to_csv(index=False).splitlines()
    lines.insert(200, "a," + "7" * (1 << 20))
    records, err = monitor(ckpt, ("\n".join(lines) + "\n").encode())
    assert "line 201: a line of 1,048,578 bytes" in err
    assert err.count("skipped") == 1
    assert json_t(records[-1]) >= flight["time"].iloc[-1] - 0.1 - 1e-9


def json_t(line: str) -> float:
    import json

    return float(json.loads(line)["t"])


def test_a_stamp_a_day_ahead_is_one_glitch_and_the_clock_stays(ckpt, tmp_path, flight, rules,
                                                                _composed_cfg):
    df = flight.copy()
    df.loc[300, "time"] += 86_400.0
    c = checked(tmp_path, text(df), rules)
    assert list(c.glitches) == [302] and "max_time_jump_s" in c.glitches[302]
    records, err = monitor(ckpt, text(df))
    assert err.count("skipped") == 1 and "line 302" in err and "clock stays" in err
    assert json_t(records[-1]) >= flight["time"].iloc[-1] - 0.1 - 1e-9
    # prepare drops it, and the flight goes on
    (tmp_path / "flights").mkdir()
    (tmp_path / "1.csv").rename(tmp_path / "flights" / "1.csv")
    q = prepare_checked(tmp_path, {**_composed_cfg["data"], "routes": None}, progress=False)
    assert [d["row"] for d in q.quality.dropped_rows] == [302]
    assert q.steps["t"].max() < 100


def test_a_log_that_goes_on_after_a_long_pause_is_a_new_segment(ckpt, tmp_path, flight, rules):
    df = flight.copy()
    df.loc[300:, "time"] += 600.0
    c = checked(tmp_path, text(df), rules)
    # the first nine rows after the pause are glitches, the tenth moves the clock
    assert sorted(c.glitches) == list(range(302, 311))
    records, err = monitor(ckpt, text(df))
    assert "clock moves to" in err
    assert json_t(records[-1]) >= df["time"].iloc[-1] - 0.1 - 1e-9


def test_a_0_v_battery_row_is_a_glitch(tmp_path, flight, rules):
    df = flight.copy()
    df.loc[100, "battery_voltage"] = 0.0
    c = checked(tmp_path, text(df), rules)
    assert list(c.glitches) == [102] and "battery_voltage_v [18, 26.4]" in c.glitches[102]


def test_a_no_fix_row_does_not_reach_the_steps(tmp_path, flight, _composed_cfg):
    df = flight.copy()
    df.loc[100, ["position_x", "position_y", "position_z"]] = 0.0
    (tmp_path / "flights").mkdir()
    (tmp_path / "flights" / "1.csv").write_bytes(text(df))
    steps = prepare_checked(tmp_path, {**_composed_cfg["data"], "routes": None},
                            progress=False).steps
    assert np.hypot(steps["e"], steps["n"]).max() < 1_000   # not a 6,000 km excursion


@pytest.mark.parametrize("unit", ["ms", "mm", "rad", "rad-no-site"])
def test_units_that_look_wrong_are_named(tmp_path, flight, unit):
    df = flight.copy()
    if unit == "ms":
        df["time"] *= 1000
    elif unit == "mm":
        df["position_z"] *= 1000
    else:
        df[["position_x", "position_y"]] = np.deg2rad(df[["position_x", "position_y"]])
    site = None if unit == "rad-no-site" else SITE
    problems = checked(tmp_path, text(df), FlightRules(site=site)).errors
    word = {"ms": "milliseconds", "mm": "millimetres"}.get(unit, "radians")
    assert any(word in p.problem for p in problems), problems


def test_an_unknown_column_is_warned_about_once_at_the_monitor(ckpt, flight):
    records, err = monitor(ckpt, text(flight.assign(rssi=-70.0)))
    assert records and err.count("'rssi'") == 1 and "ignored" in err


def test_the_os_refusals_are_one_line(tmp_path, flight, capsys):
    loop = tmp_path / "loop.csv"
    os.symlink(loop, loop)
    assert main(["validate", str(loop)]) == 1
    assert "too many levels of symbolic links" in capsys.readouterr().out
    assert main(["validate", str(tmp_path / "missing.csv")]) == 1
    assert "file not found" in capsys.readouterr().out
    (tmp_path / "dir.csv").mkdir()   # a folder is read as a folder of flights
    assert main(["validate", str(tmp_path / "dir.csv")]) == 1
    assert "no flight CSV found" in capsys.readouterr().out


@pytest.mark.skipif(not Path("/dev/full").exists(), reason="no /dev/full")
def test_a_full_disk_on_stdout_is_one_line(tmp_path, flight):
    import subprocess
    import sys

    path = tmp_path / "1.csv"
    path.write_bytes(text(flight))
    with open("/dev/full", "w") as full:
        run = subprocess.run([sys.executable, "-m", "mlfst.cli", "validate", str(path)],
                             stdout=full, stderr=subprocess.PIPE, text=True, cwd=tmp_path)
    assert run.returncode != 0
    assert run.stderr.strip().splitlines() == ["error: <stdout>: no space left on device"]
