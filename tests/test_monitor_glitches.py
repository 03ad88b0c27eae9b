"""The monitor on damaged telemetry: a glitch row is skipped with its line on stderr and changes
nothing else; a stream that starts in the air is warned about when the inputs depend on it."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mlfst.data.schema import FLIGHT_COLUMNS
from mlfst.monitor.backends import load_predictor
from mlfst.monitor.checks import RowChecks, StartCheck
from mlfst.monitor.fleet import Monitor
from mlfst.monitor.stream import run_stream
from synthetic import make_flight

# kind -> (column changed, column the message names, the change), each well beyond its limit
GLITCHES = {
    "altitude": ("position_z", "position_z", lambda v: v + 5000.0),
    "latitude": ("position_y", "position_y", lambda v: v + 0.01),
    "longitude": ("position_x", "position_x", lambda v: v - 0.02),
    "velocity": ("velocity_x", "velocity_x", lambda v: 400.0),
    "acceleration": ("linear_acceleration_z", "linear_acceleration_z", lambda v: -300.0),
    "angular rate": ("angular_y", "angular_y", lambda v: 40.0),
    "battery": ("battery_current", "battery_current", lambda v: 1e5),
}


@pytest.fixture(scope="module")
def flight() -> pd.DataFrame:
    df, _ = make_flight(seed=4)
    return df


@pytest.fixture(scope="module")
def clean(ckpt, flight) -> tuple[list[str], str]:
    """The undamaged flight's records and stderr."""
    return replay(ckpt, flight.to_csv(index=False))


def replay(ckpt: Path, text: str) -> tuple[list[str], str]:
    out, err = io.StringIO(), io.StringIO()
    monitor = Monitor(load_predictor(str(ckpt), threads=1))
    run_stream(io.BytesIO(text.encode()), out, err, monitor, "test", "1")
    return out.getvalue().splitlines(), err.getvalue()


def with_glitch_rows(df: pd.DataFrame, kinds: list[str], rng: np.random.Generator
                     ) -> tuple[pd.DataFrame, dict[int, str]]:
    """The flight with a glitch row put half way between rows the generator draws (never
    before the first: a first fix has nothing to be compared with); file line -> kind."""
    rows = sorted(rng.choice(np.arange(1, len(df) - 1), size=len(kinds), replace=False))
    extra = []
    for i, kind in zip(rows, kinds, strict=True):
        col, _, how = GLITCHES[kind]
        r = df.iloc[i].copy()
        r["time"] = (df["time"].iloc[i] + df["time"].iloc[i + 1]) / 2
        r[col] = how(r[col])
        extra.append(r)
    out = pd.concat([df, pd.DataFrame(extra)]).sort_values("time", kind="stable")
    out = out.reset_index(drop=True)
    lines = {int(np.flatnonzero(out["time"].to_numpy() == r["time"])[0]) + 2: kind
             for r, kind in zip(extra, kinds, strict=True)}
    return out, lines


def test_glitch_rows_are_skipped_with_their_line_and_change_nothing(ckpt, flight, clean
                                                                   ) -> None:
    clean, clean_err = clean
    assert clean and "skipped" not in clean_err
    rng = np.random.default_rng(13)
    kinds = list(GLITCHES)
    damaged, lines = with_glitch_rows(flight, kinds, rng)
    records, err = replay(ckpt, damaged.to_csv(index=False))
    assert records == clean  # the drones' state is as if the rows had never come
    skipped = [ln for ln in err.splitlines() if ln.endswith("; skipped")]
    assert len(skipped) == len(kinds)
    for line, kind in lines.items():
        (msg,) = [s for s in skipped if s.startswith(f"test: line {line}: ")]
        assert f"column '{GLITCHES[kind][1]}'" in msg and "glitch" in msg


def test_a_glitch_first_row_does_not_become_the_origin(ckpt, flight, clean) -> None:
    first = flight.iloc[[0]].copy()
    first["time"] -= 0.05
    first["velocity_y"] = 500.0
    records, err = replay(ckpt, pd.concat([first, flight]).to_csv(index=False))
    assert records == clean[0] and "test: line 2: column 'velocity_y'" in err


def test_a_stream_that_starts_in_the_air_is_no_concern_of_the_default_model(ckpt, flight,
                                                                          clean) -> None:
    # the default inputs hold nothing relative to the first fix (no height above it): joined
    # in the air, the same rows give the same records as the stream started on the ground
    assert "starts with the motors lifting" not in clean[1]
    airborne = flight[flight["battery_current"] > 15.0].index[0]
    joined, err = replay(ckpt, flight.iloc[airborne + 20:].to_csv(index=False))
    assert "starts with the motors lifting" not in err
    later = json.loads(joined[-1])
    (same,) = [r for r in map(json.loads, clean[0]) if r["t"] == later["t"]]
    for name, p in later["states"].items():
        assert abs(p - same["states"][name]) <= 2e-4, name
    # (the radius is not compared: the online regions adapt to each stream's own history)
    for a, b in zip(later["pred"], same["pred"], strict=True):
        assert abs(a["alt"] - b["alt"]) <= 0.01 and abs(a["lat"] - b["lat"]) <= 1e-7


def test_the_start_warning_only_when_the_inputs_depend_on_the_origin(cfg) -> None:
    data = cfg["data"]
    assert StartCheck(["rel_x", "vel_y", "height"], "cv_residual", data).warning("a", 30.0)
    assert StartCheck(["rel_x", "vel_y"], "cv_residual", data).warning("a", 30.0) is None
    assert StartCheck(["rel_e", "rel_n"], "absolute", data).warning("a", 30.0)
    assert StartCheck(["e", "n"], "displacement", data).warning("a", 0.1) is None


def test_row_checks_never_pass_a_non_finite_or_huge_row(cfg) -> None:
    checks = RowChecks(cfg["data"])
    rows = np.zeros((4, 21))
    rows[:, FLIGHT_COLUMNS.index("orientation_w")] = 1.0  # level, facing east
    rows[:, FLIGHT_COLUMNS.index("battery_voltage")] = 24.0
    rows[1, 12] = np.nan
    rows[2, 15] = np.inf
    rows[3, 19] = 1e300  # its norm overflows
    ok, bad = checks.on_their_own(rows)
    assert ok.tolist() == [True, False, False, False]
    assert [i for i, _ in bad] == [1, 2, 3]



def test_a_position_glitch_in_the_first_fix_is_recovered_from(ckpt, flight, clean) -> None:
    first = flight.iloc[[0]].copy()
    first["time"] -= 0.05
    first["position_y"] += 0.01  # 1.1 km north of where the drone is
    records, err = replay(ckpt, pd.concat([first, flight]).to_csv(index=False))
    assert "first fix was a glitch" in err and "starts again here" in err
    # only the rows before the new first fix are lost, not the 18 s a 1.1 km jump takes at
    # the jump limit
    assert len(clean[0]) - 3 <= len(records) <= len(clean[0])
    assert records[-1] == clean[0][-1] or json.loads(records[-1])["t"] == json.loads(
        clean[0][-1])["t"]
