"""The monitor joins a drone already in the air (issue: joined mid-air) and follows it down to
its landing: height is judged against the ground, not against a first fix in the air."""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from mlfst.data.validate import FlightRules, check_flight
from mlfst.monitor.backends import load_predictor
from mlfst.monitor.fleet import Monitor
from mlfst.monitor.stream import run_stream
from synthetic import make_flight

RAW = Path(__file__).resolve().parents[1] / "data" / "raw"
FLIGHT = 232   # R1: climbs 108 m above take-off and descends 101 m to its landing



def joined_at_the_top(df: pd.DataFrame) -> tuple[pd.DataFrame, float]:
    """The flight from its highest row on, and how far it then descends."""
    top = int(np.argmax(df["position_z"].to_numpy()))
    tail = df.iloc[top:].reset_index(drop=True)
    return tail, float(tail["position_z"].iloc[0] - tail["position_z"].min())


def replay(ckpt: Path, df: pd.DataFrame, ground: float | None = None) -> tuple[list[dict], str]:
    out, err = io.StringIO(), io.StringIO()
    monitor = Monitor(load_predictor(str(ckpt), threads=1))
    monitor.checks.default_ground = ground
    run_stream(io.BytesIO(df.to_csv(index=False).encode()), out, err, monitor, "join", "1")
    return [json.loads(line) for line in out.getvalue().splitlines()], err.getvalue()


def assert_to_the_end(records: list[dict], err: str, df: pd.DataFrame) -> None:
    assert records, err
    assert "skipped" not in err, err   # not one row taken for a glitch
    # the last record is at the last 10 Hz step of the flight
    assert max(r["t"] for r in records) >= float(df["time"].iloc[-1]) - 0.1 - 1e-9
    # the default inputs hold nothing relative to the first fix, so a join in the air is no
    # concern of the model's and needs no warning (StartCheck warns for a model that reads
    # height or e/n: tests/test_monitor_glitches.py)
    assert "lifting" not in err


@pytest.mark.realdata
@pytest.mark.skipif(not (RAW / "flights" / f"{FLIGHT}.csv").exists(),
                    reason="data/raw is absent: run `dvc pull` (CI does)")
def test_joined_mid_air_on_a_real_flight_writes_to_its_landing(ckpt, tmp_path):
    tail, descent = joined_at_the_top(pd.read_csv(RAW / "flights" / f"{FLIGHT}.csv"))
    assert descent > 100 and tail["battery_current"].iloc[0] >= 10   # joined in the air
    records, err = replay(ckpt, tail)
    assert_to_the_end(records, err, tail)
    # validate judges the joined file by the same rule
    path = tmp_path / "1.csv"
    tail.to_csv(path, index=False)
    assert check_flight(path, FlightRules()).ok


def test_joined_mid_air_on_a_synthetic_flight_and_a_known_ground(ckpt):
    df, _ = make_flight(seed=2, altitude=80.0)
    tail, descent = joined_at_the_top(df)
    assert descent > 60
    assert_to_the_end(*replay(ckpt, tail), tail)
    # a ground altitude given (--ground-alt): judged against it
    ground = float(df["position_z"].iloc[0])
    assert_to_the_end(*replay(ckpt, tail, ground), tail)
