"""`mlfst monitor` with a trained (tiny) model: replayed flights against the offline pipeline's
predictions and regions, several drones on one stream, bad rows, the alerts and the command
line (the session's `ckpt`, tests/conftest.py; the model-free monitor tests are in
test_monitor.py)."""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pymap3d
import pytest

from helpers import HS, HZ, WS, recovery_s
from mlfst import STATES
from mlfst.cli import main
from mlfst.data.windows import Scaling
from mlfst.model.export import export_onnx
from mlfst.model.module import MLFSTModule, load_model
from mlfst.model.predict import forecast_windows
from mlfst.monitor import fleet
from mlfst.monitor.backends import Predictor, load_predictor
from mlfst.monitor.fleet import Monitor
from mlfst.monitor.stream import run_stream
from mlfst.regions import replay_online
from test_monitor import (
    RAW,
    first_fix,
    flight_csv,
    full_window_ends,
    offline,
    pred_enu,
    replay,
)

# Replay with a trained (tiny) model


def test_replay_lines_fields_and_lat_lon_back_from_enu(ckpt: Path, tmp_path: Path):
    path = flight_csv(tmp_path / "7.csv", seed=7, gap_at_s=50.0, gap_s=3.0)
    module = load_model(ckpt)
    predictor = load_predictor(str(ckpt), threads=1)
    records, err = replay(Monitor(predictor), path.read_text(), default_id="7")
    assert err == ""
    scaling = predictor.meta.scaling
    arrays = offline(path, module.hparams.config, scaling.channels)
    ends = full_window_ends(arrays["segment_key"], WS)
    assert len(records) == len(ends)  # one line per step once the window is full, per segment
    r = records[0]
    assert set(r) == {"drone", "t", "lat", "lon", "alt", "states", "on", "pred", "error_m"}
    assert r["drone"] == "7" and list(r["states"]) == list(STATES)
    assert [p["in_s"] for p in r["pred"]] == [1, 2, 3]
    assert set(r["error_m"]) == {"1s", "2s", "3s"}
    assert all(v is None for v in r["error_m"].values())  # nothing predicted before the first
    assert all(v is not None for v in records[40]["error_m"].values())
    # the predictions, converted back from lat/lon/alt to ENU about the first fix, are the
    # offline model's (current position plus predicted displacement) within a metre; in fact
    # within the records' rounding (1e-8 degree, 1 mm)
    assert scaling.frame == "heading"
    f = forecast_windows(module, arrays, ends, scaling, progress=False)
    prob, disp = f.probs, f.disp
    origin = first_fix(path)
    got = np.array([pred_enu(rec, origin) for rec in records])
    want = arrays["pos"][ends][:, None, :] + disp[:, [9, 19, 29]]
    assert np.linalg.norm(got - want, axis=-1).max() < 1.0
    np.testing.assert_allclose(got, want, atol=5e-3)
    np.testing.assert_allclose([list(rec["states"].values()) for rec in records], prob,
                               atol=1e-4)
    assert all(set(p) == {"in_s", "t", "lat", "lon", "alt", "radius_m", "states"}
               for p in r["pred"])
    assert r["pred"][2]["t"] == pytest.approx(r["t"] + 3)
    # the errors are the distances to where the drone is when the time comes
    k = 60
    np.testing.assert_allclose(records[k]["error_m"]["1s"],
                               np.linalg.norm(got[k - 10, 0] - arrays["pos"][ends[k]]),
                               atol=5e-3)


def covered_from_lines(records: list[dict[str, Any]]) -> dict[str, list[bool]]:
    """The README's coverage check: error_m[h] at t against the radius_m that the same drone's
    line at t - h gave for horizon h (the pred entry whose t is this line's t)."""
    given = {(r["drone"], p["t"], f"{p['in_s']:g}s"): p["radius_m"]
             for r in records for p in r["pred"]}
    out: dict[str, list[bool]] = {}
    for r in records:
        for h, e in r["error_m"].items():
            if e is not None:   # KeyError: an error with no earlier line to pair it with
                out.setdefault(h, []).append(e <= given[(r["drone"], r["t"], h)])
    return out


def test_radius_m_equals_the_offline_region_for_the_same_window(ckpt: Path, tmp_path: Path):
    path = flight_csv(tmp_path / "7.csv", seed=7, gap_at_s=50.0, gap_s=3.0)
    module = load_model(ckpt)
    assert module.regions is not None
    predictor = load_predictor(str(ckpt), threads=1)
    text = path.read_text()
    records, _ = replay(Monitor(predictor, gamma=0.0), text, default_id="7")
    scaling = predictor.meta.scaling
    arrays = offline(path, module.hparams.config, scaling.channels)
    ends = full_window_ends(arrays["segment_key"], WS)
    f = forecast_windows(module, arrays, ends, scaling, progress=False)
    steps = [9, 19, 29]
    got = np.array([[p["radius_m"] for p in r["pred"]] for r in records])
    # rounded to the millimetre, as every length in a line
    np.testing.assert_allclose(got, f.radius(module.regions, 0.9)[:, steps], atol=6e-4)
    assert module.ahead_steps == [10, 20, 30]   # so each horizon has its anticipated states
    states = np.array([[list(p["states"].values()) for p in r["pred"]] for r in records])
    np.testing.assert_allclose(states, f.ahead, atol=1.1e-4)
    # another level: the same spread times that level's factor
    at_80, _ = replay(Monitor(predictor, level=0.8, gamma=0.0), text, default_id="7")
    np.testing.assert_allclose([[p["radius_m"] for p in r["pred"]] for r in at_80],
                               f.radius(module.regions, 0.8)[:, steps], atol=6e-4)
    assert (np.array([[p["radius_m"] for p in r["pred"]] for r in at_80]) <= got).all()
    # the coverage from the lines is the offline coverage of the same windows: each error at
    # t + h (same segment) against the radius given at t
    key, pos = arrays["segment_key"], arrays["pos"]
    covered = covered_from_lines(records)
    radius = f.radius(module.regions, 0.9)
    for h, s in zip(("1s", "2s", "3s"), steps, strict=True):
        i = ends[(ends + s + 1 < len(key))]
        i = i[key[i + s + 1] == key[i]]
        err = np.linalg.norm(pos[i] + f.disp[np.searchsorted(ends, i), s] - pos[i + s + 1],
                             axis=-1)
        margin = err - radius[np.searchsorted(ends, i), s]
        inside = margin <= 0
        assert len(covered[h]) == len(i)
        # the lines round to the millimetre: a window whose error is within a millimetre of
        # its radius may fall either way, and no other
        ties = int((np.abs(margin) < 1e-3).sum())
        assert abs(sum(covered[h]) - int(inside.sum())) <= ties, (h, ties)
    # the exported model (its sidecar carries the regions and horizons) gives the same
    onnx, _ = export_onnx(module, tmp_path / "m.onnx")
    on_ort, _ = replay(Monitor(load_predictor(str(onnx), threads=1), gamma=0.0), text,
                       default_id="7")
    np.testing.assert_allclose([[p["radius_m"] for p in r["pred"]] for r in on_ort], got,
                               atol=2e-3)
    np.testing.assert_allclose([[list(p["states"].values()) for p in r["pred"]]
                                for r in on_ort], states, atol=2e-4)


def test_levels_must_be_calibrated_and_regions_present(ckpt: Path, tmp_path: Path, capsys):
    path = flight_csv(tmp_path / "2.csv", seed=2)
    with pytest.raises(ValueError, match=r"level 0.995 is not calibrated.*0.5, 0.51, .*0.99"):
        Monitor(load_predictor(str(ckpt), threads=1), level=0.995)
    assert main(["monitor", str(path), "--model", str(ckpt), "--speed", "0",
                 "--level", "0.925"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and "error:" in err and "0.925 is not calibrated" in err
    # a model trained before regions were calibrated: radius_m null, said once on stderr
    bare = ckpt.with_name("tiny-fitted.ckpt")
    assert load_model(bare).regions is None
    assert main(["monitor", str(path), "--model", str(bare), "--speed", "0"]) == 0
    out, err = capsys.readouterr()
    records = [json.loads(line) for line in out.splitlines()]
    assert records and all(p["radius_m"] is None for r in records for p in r["pred"])
    assert all(p["states"] is not None for r in records for p in r["pred"])
    assert err.count("warning") == 1 and "no calibrated prediction regions" in err
    assert main(["monitor", str(path), "--model", str(bare), "--speed", "0", "--alert"]) == 2
    assert "--alert compares" in capsys.readouterr().err


def interleaved(paths: dict[str, Path]) -> str:
    frames = [pd.read_csv(p).assign(drone=d) for d, p in paths.items()]
    merged = pd.concat(frames).sort_values("time", kind="stable")
    return merged[["drone", *frames[0].columns[:-1]]].to_csv(index=False)


def test_several_drones_interleaved_on_stdin(ckpt: Path, tmp_path: Path):
    paths = {d: flight_csv(tmp_path / f"{d}.csv", seed=s, speed=sp)
             for d, s, sp in (("a", 11, 4.0), ("b", 12, 8.0), ("c", 13, 6.0))}
    predictor = load_predictor(str(ckpt), threads=1)
    together, err = replay(Monitor(predictor), interleaved(paths), "<stdin>", "stdin")
    assert err == ""
    assert {r["drone"] for r in together} == set(paths)
    for d, path in paths.items():
        alone, _ = replay(Monitor(predictor), path.read_text(), default_id=d)
        mine = [r for r in together if r["drone"] == d]
        assert [r["t"] for r in mine] == [r["t"] for r in alone]
        for a, b in zip(mine[::25], alone[::25], strict=True):
            np.testing.assert_allclose(list(a["states"].values()), list(b["states"].values()),
                                       atol=2e-4)
            for pa, pb in zip(a["pred"], b["pred"], strict=True):
                np.testing.assert_allclose([pa["lat"], pa["lon"], pa["alt"]],
                                           [pb["lat"], pb["lon"], pb["alt"]], atol=1e-6)


def test_bad_rows_are_reported_and_skipped(ckpt: Path, tmp_path: Path):
    paths = {d: flight_csv(tmp_path / f"{d}.csv", seed=s) for d, s in (("a", 21), ("b", 22))}
    lines = interleaved(paths).splitlines()
    clean, _ = replay(Monitor(load_predictor(str(ckpt), threads=1)), "\n".join(lines))
    fields = lines[300].split(",")
    bad = [",".join([fields[0], fields[1], "abc", *fields[3:]]),    # not a number
           ",".join(fields[:5]),                                     # too few fields
           ",".join([fields[0], "0.05", *fields[2:]]),               # time goes back
           ",".join([fields[0], fields[1], *fields[2:4], "nan", *fields[5:]]),
           ""]                                                       # blank: ignored
    stream = [*lines[:301], *bad, *lines[301:]]
    records, err = replay(Monitor(load_predictor(str(ckpt), threads=1)), "\n".join(stream),
                          "<stdin>")
    messages = err.strip().splitlines()
    assert len(messages) == 4, err
    assert "line 302" in messages[0] and "'abc' is not a finite number" in messages[0]
    assert "line 303" in messages[1] and "field(s)" in messages[1]
    assert "line 304" in messages[2] and "not after" in messages[2]
    assert "line 305" in messages[3] and "battery_voltage" in messages[3]
    assert all(m.endswith("skipped") for m in messages)
    assert [(r["drone"], r["t"]) for r in records] == [(r["drone"], r["t"]) for r in clean]


DRIFT_MPS = 55.0  # under data.plausibility.max_jump_speed_mps: a drift, not a position glitch


def jumped(path: Path, at_s: float, east_m: float) -> Path:
    """The flight pushed east from `at_s` on, at DRIFT_MPS until it is `east_m` off (its
    logged velocity unchanged): the drone is not where planned. (A teleport would be a glitch
    row that the monitor skips.)"""
    df = pd.read_csv(path)
    late = df["time"] >= at_s
    lat, lon, alt = (df.loc[late, c].to_numpy() for c in ("position_y", "position_x",
                                                          "position_z"))
    lat0, lon0, alt0 = df.loc[0, ["position_y", "position_x", "position_z"]]
    e, n, u = pymap3d.geodetic2enu(lat, lon, alt, lat0, lon0, alt0)
    off = np.minimum(east_m, DRIFT_MPS * (df.loc[late, "time"].to_numpy() - at_s))
    lat, lon, alt = pymap3d.enu2geodetic(e + off, n, u, lat0, lon0, alt0)
    df.loc[late, "position_y"], df.loc[late, "position_x"], df.loc[late, "position_z"] = \
        lat, lon, alt
    out = path.with_name(f"jump_{path.name}")
    df.to_csv(out, index=False)
    return out


def test_alert_when_the_drone_is_far_from_its_prediction(ckpt: Path, tmp_path: Path):
    path = jumped(flight_csv(tmp_path / "1.csv", seed=5), at_s=45.0, east_m=200.0)
    records, _ = replay(Monitor(load_predictor(str(ckpt), threads=1), alert_m=50.0),
                        path.read_text())
    alerts = [r for r in records if "alert" in r]
    assert alerts, "no alert after drifting 200 m"
    assert all(r["t"] >= 45.0 for r in alerts)
    first = alerts[0]
    # 1 s after the drift starts the drone is 55 m from where it was predicted
    assert 45.0 + 50.0 / DRIFT_MPS <= first["t"] <= 46.5
    assert first["alert"]["threshold_m"] == 50.0 and first["alert"]["error_m"] > 50.0
    assert first["alert"]["in_s"] == 1
    no_alerts, _ = replay(Monitor(load_predictor(str(ckpt), threads=1)), path.read_text())
    assert not any("alert" in r for r in no_alerts)


def test_alert_fires_exactly_when_the_drone_leaves_an_earlier_region(ckpt: Path,
                                                                     tmp_path: Path):
    path = jumped(flight_csv(tmp_path / "1.csv", seed=5), at_s=45.0, east_m=200.0)
    records, _ = replay(Monitor(load_predictor(str(ckpt), threads=1), alert=True),
                        path.read_text())
    given = {(p["t"], f"{p['in_s']:g}s"): p["radius_m"] for r in records for p in r["pred"]}
    for r in records:
        # from the lines alone: error_m at h over the radius_m given h s earlier, strictly
        left = [(int(h[:-1]), e, given[(r["t"], h)]) for h, e in r["error_m"].items()
                if e is not None and e > given[(r["t"], h)]]
        assert ("alert" in r) == bool(left), r["t"]
        if left:
            assert r["alert"]["outside"] == [{"in_s": h, "error_m": e, "radius_m": g,
                                              "by_m": round(e - g, 3)} for h, e, g in left]
            assert "threshold_m" not in r["alert"]   # --alert-m was not asked for
    # 1 s into the drift the drone is 55 m from where the regions predicted 1, 2 and 3 s
    # before it put it (before the drift): it has left all three, by far
    jump = [r for r in records if 46.0 <= r["t"] < 46.3]
    assert jump and all([o["in_s"] for o in r["alert"]["outside"]] == [1, 2, 3] for r in jump)
    assert max(o["by_m"] for r in jump for o in r["alert"]["outside"]) > 40.0
    assert "outside the 90 % region predicted 3 s earlier by" in jump[0]["alert"]["message"]


# The command line


def test_cli_monitor_writes_json_lines(ckpt: Path, tmp_path: Path, capsys):
    path = jumped(flight_csv(tmp_path / "3.csv", seed=3), at_s=45.0, east_m=200.0)
    assert main(["monitor", str(path), "--model", str(ckpt), "--speed", "0", "--alert-m", "50",
                 "--threads", "1", "--alert", "--level", "0.99"]) == 0
    out, err = capsys.readouterr()
    records = [json.loads(line) for line in out.splitlines()]
    assert records and all(r["drone"] == "jump_3" for r in records)  # the file name
    alerts = [r["alert"] for r in records if "alert" in r]
    assert any("threshold_m" in a for a in alerts) and any("outside" in a for a in alerts)
    assert "the 99 % region" in next(a for a in alerts if "outside" in a)["message"]
    assert "step(s) written" in err and f"{len(alerts)} alert(s)" in err


def test_cli_monitor_missing_columns_is_an_error(ckpt: Path, tmp_path: Path, capsys):
    path = tmp_path / "bad.csv"
    path.write_text("time,wind_speed\n0.0,1.0\n")
    assert main(["monitor", str(path), "--model", str(ckpt), "--speed", "0"]) == 2
    assert "header lacks column(s)" in capsys.readouterr().err


# --------------------------------------------------------------------------------------------
# Online regions through the monitor
# --------------------------------------------------------------------------------------------

def offline_online(module: MLFSTModule, arrays: dict[str, np.ndarray], ends: np.ndarray,
                   steps: list[int], level: float, gamma: float) -> np.ndarray:
    """(n, H) the online radii the monitor should give, from the offline pipeline: a window's
    error at step s is paired by grid step, as the monitor pairs it (only a later full window
    is scored)."""
    f = forecast_windows(module, arrays, ends, Scaling.from_dict(module.hparams.scaling),
                         progress=False)
    grid = np.round(arrays["t"][ends] * HZ).astype(np.int64)
    at = {int(k): i for i, k in enumerate(grid)}
    base = f.radius(module.regions, level)
    out = np.empty((len(ends), len(steps)))
    for j, s in enumerate(steps):
        later = np.array([at.get(int(k) + s + 1, -1) for k in grid])
        err = np.full(len(ends), np.nan)
        ok = later >= 0
        err[ok] = np.linalg.norm(arrays["pos"][ends[ok]] + f.disp[ok, s]
                                 - arrays["pos"][ends[later[ok]]], axis=-1)
        out[:, j] = replay_online(base[:, s], err, np.zeros(len(ends)), grid, s + 1, 1 - level,
                                  gamma, f.cells(module.regions))
    return out


def test_online_radius_m_is_the_offline_replay_of_the_same_rule(ckpt: Path, tmp_path: Path):
    path = flight_csv(tmp_path / "8.csv", seed=8, gap_at_s=40.0, gap_s=1.5)
    module = load_model(ckpt)
    predictor = load_predictor(str(ckpt), threads=1)
    records, _ = replay(Monitor(predictor, gamma=0.05), path.read_text(), default_id="8")
    arrays = offline(path, module.hparams.config, predictor.meta.scaling.channels)
    ends = full_window_ends(arrays["segment_key"], WS)
    want = offline_online(module, arrays, ends, [9, 19, 29], 0.9, 0.05)
    got = np.array([[p["radius_m"] for p in r["pred"]] for r in records])
    fixed, _ = replay(Monitor(predictor, gamma=0.0), path.read_text(), default_id="8")
    assert not np.allclose(got, [[p["radius_m"] for p in r["pred"]] for r in fixed], atol=1e-2)
    np.testing.assert_allclose(got, want, atol=6e-4)


class Worse:
    """The network with its trajectory thrown off from the `start`-th window it sees on: the
    errors grow mid-stream, as on a drone unlike the training flights."""

    def __init__(self, run: Any, hs: int, start: int, sigma: float = 1.5) -> None:
        self.run, self.hs, self.start, self.sigma, self.seen = run, hs, start, sigma, 0
        self.rng = np.random.default_rng(0)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        out = np.array(self.run(x), copy=True)
        late = np.arange(self.seen, self.seen + len(x)) >= self.start
        self.seen += len(x)
        n = len(STATES)
        shift = self.rng.normal(0.0, self.sigma, (int(late.sum()), 3))
        out[late, n:n + 3 * self.hs] += np.tile(shift, (1, self.hs)).astype(np.float32)
        return out


ONLINE_RECOVERY_S = 10.0   # the 1-s regions at the default gamma, 10 Hz


def test_monitor_coverage_recovers_when_the_errors_grow_mid_flight(ckpt: Path, tmp_path: Path):
    path = flight_csv(tmp_path / "9.csv", seed=9, leg_m=240.0)
    text = path.read_text()
    start = 400
    base = load_predictor(str(ckpt), threads=1)

    def run(gamma: float | None) -> dict[str, np.ndarray]:
        worse = Predictor(Worse(base.run, HS, start), base.meta, "worse", "t")
        records, _ = replay(Monitor(worse, gamma=gamma), text, default_id="9")
        return {h: np.array(v) for h, v in covered_from_lines(records).items()}

    online, fixed = run(None), run(0.0)    # the default gamma, and none
    for h in ("1s",):
        # covered_from_lines lists each horizon's pairs in step order; the change reaches the
        # pairs at `start` minus the steps before the first pair
        at = start - 10
        assert fixed[h][at + 50:].mean() < 0.6
        assert recovery_s(online[h], at) <= ONLINE_RECOVERY_S, h
        assert online[h][at + int(ONLINE_RECOVERY_S * 10):].mean() >= 0.85



# The vectorised path against the plain one, on real flights


def fleet_text(flights: list[Path]) -> str:
    """Flights as one stdin stream (a drone column named by each file), rows in time order."""
    rows, header = [], ""
    for path in flights:
        header, *lines = path.read_text().splitlines()
        rows += [(float(line.split(",", 1)[0]), path.stem, line) for line in lines]
    return "\n".join([f"drone,{header}", *(f"{d},{line}" for _, d, line in sorted(rows))]) + "\n"


@pytest.mark.realdata
@pytest.mark.skipif(not (RAW / "10.csv").exists(), reason="data/raw is absent: `dvc pull`")
def test_two_real_flights_give_the_lines_and_inputs_of_every_feature_per_window(
        ckpt: Path, monkeypatch: pytest.MonkeyPatch):
    """The monitor computes the step-local features once per step into their columns of the
    network's input and keeps only the channels the other features need; the plain path (every
    feature per window, from every channel) gives the same network inputs bit for bit and the
    same JSON lines byte for byte, here on two real flights as one fleet's stream."""
    text = fleet_text([RAW / "10.csv", RAW / "100.csv"])
    base = load_predictor(str(ckpt), threads=1)

    def run() -> tuple[str, np.ndarray, Monitor]:
        inputs: list[np.ndarray] = []

        def net(x: np.ndarray) -> np.ndarray:
            inputs.append(x.copy())
            return base.run(x)

        monitor = Monitor(Predictor(net, base.meta, "recorded", "t"), alert=True)
        out, err = io.StringIO(), io.StringIO()
        run_stream(io.BytesIO(text.encode()), out, err, monitor, "fleet")
        assert err.getvalue() == ""
        return out.getvalue(), np.concatenate(inputs), monitor

    lines, inputs, monitor = run()
    assert monitor.local.any() and len(monitor.buffers.steps[0, 0]) < len(monitor.channels)
    with monkeypatch.context() as m:   # nothing is step-local: every feature per window
        m.setattr(fleet, "step_local", lambda channels, features, ws: np.zeros(len(features),
                                                                                bool))
        plain_lines, plain_inputs, plain = run()
    assert not plain.local.any() and len(plain.buffers.steps[0, 0]) == len(plain.channels)
    assert inputs.shape == plain_inputs.shape and inputs.shape[0] > 2000
    np.testing.assert_array_equal(inputs.view(np.uint32), plain_inputs.view(np.uint32))
    assert lines == plain_lines
    assert {json.loads(line)["drone"] for line in lines.splitlines()} == {"10", "100"}
