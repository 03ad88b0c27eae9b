"""`mlfst monitor`: streaming preparation equal to the offline pipeline, replay, several drones,
bad rows, the alert, and the CLI, on synthetic flights and a tiny model trained here."""

from __future__ import annotations

import csv
import functools
import io
import itertools
import json
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pymap3d
import pytest

from helpers import HS, HZ, WS
from mlfst import STATES
from mlfst import kinematics as kin
from mlfst.data.labels import label_steps
from mlfst.data.prepare import prepare_flight
from mlfst.data.schema import FLIGHT_COLUMNS
from mlfst.data.validate import grid_ranges, read_flight, round6, uniform_grid
from mlfst.data.windows import (
    Scaling,
    fit_scaling,
    future_targets,
    gather_inputs,
    split_arrays,
)
from mlfst.kinematics import unwrap_steps
from mlfst.model.export import ModelMeta
from mlfst.monitor import rows as rows_module
from mlfst.monitor.backends import Predictor
from mlfst.monitor.buffers import FleetBuffers, occurrence, rounds
from mlfst.monitor.fleet import Monitor
from mlfst.monitor.records import RecordFormat, Steps
from mlfst.monitor.rows import Row, RowBatch, RowParser
from mlfst.monitor.stream import Pacer, run_stream
from mlfst.regions import LEVELS, Regions
from synthetic import make_flight

VALID_TARGETS = [(t, f) for t in kin.TARGETS for f in kin.FRAMES
                 if (t, f) != ("absolute", "heading")]


def flight_csv(path: Path, **kwargs: Any) -> Path:
    df, _ = make_flight(**kwargs)
    df.to_csv(path, index=False)
    return path


def replay(monitor: Monitor, csv_text: str, source: str = "test", default_id: str = "1",
           ) -> tuple[list[dict[str, Any]], str]:
    out, err = io.StringIO(), io.StringIO()
    run_stream(io.BytesIO(csv_text.encode()), out, err, monitor, source, default_id)
    return [json.loads(line) for line in out.getvalue().splitlines()], err.getvalue()


def offline(path: Path, cfg: dict[str, Any], channels: list[str]) -> dict[str, np.ndarray]:
    """The pipeline's step arrays for one flight (prepare, label, split_arrays)."""
    steps = prepare_flight(read_flight(path), 1, cfg["data"])
    labelled = label_steps(steps, HZ, cfg["labels"])
    return split_arrays(labelled, [1], channels)


def win_cfg(cfg: dict[str, Any], features: list[str] | None = None, frame: str = "heading",
            target: str = "cv_residual") -> dict[str, Any]:
    """The windows config with WS, HS and, optionally, other features, frame or target (no
    mirroring where the features have no mirror image)."""
    features = list(cfg["windows"]["features"] if features is None else features)
    mirror = 0.5 if frame == "heading" and not kin.mirrorable(features) else 0.0
    return {**cfg["windows"], "ws": WS, "hs": HS, "features": features, "frame": frame,
            "target": target, "augment": {"mirror": mirror}}


def neutral_scaling(features: list[str], frame: str = "heading") -> Scaling:
    n = len(features)
    return Scaling(features, kin.channels_for(features, frame), frame, [0.0] * n, [1.0] * n,
                   [0.0] * 3 * HS, [1.0] * 3 * HS)


def first_fix(path: Path) -> tuple[float, float, float]:
    first = pd.read_csv(path).iloc[0]
    return first["position_y"], first["position_x"], first["position_z"]


def pred_enu(record: dict[str, Any], origin: tuple[float, float, float]) -> np.ndarray:
    """(H, 3): a record's predicted lat/lon/alt back in ENU metres about the first fix."""
    return np.array([pymap3d.geodetic2enu(p["lat"], p["lon"], p["alt"], *origin)
                     for p in record["pred"]])


def full_window_ends(segment_key: np.ndarray, ws: int) -> np.ndarray:
    """Every step with ws - 1 steps before it in its segment: where the monitor predicts."""
    starts = np.flatnonzero(np.r_[True, segment_key[1:] != segment_key[:-1]])
    stops = np.r_[starts[1:], len(segment_key)]
    return np.concatenate([np.arange(a + ws - 1, b) for a, b in zip(starts, stops, strict=True)])


class Capture:
    """A stand-in network that records the windows it is given and predicts zeros."""

    def __init__(self, hs: int) -> None:
        self.hs, self.inputs = hs, []

    def __call__(self, x: np.ndarray) -> np.ndarray:
        self.inputs.append(x.copy())
        return np.hstack([np.zeros((len(x), len(STATES) + 3 * self.hs)),
                          np.ones((len(x), self.hs))]).astype(np.float32)  # spread 1 m


# The important one: the monitor's model inputs are the offline pipeline's


# The default features (heading frame: positions, velocity and wind turned by the yaw at t,
# the yaw relative to t, roll and pitch), and world-frame channels of the route-aware variant.
EXTRA_FEATURES = ["yaw", "wind_angle", "e", "n", "yaw_sin", "wind_angle_cos"]


@pytest.mark.parametrize("frame", ["heading", "enu"])
def test_streaming_inputs_equal_the_offline_pipeline(cfg, tmp_path: Path, frame):
    features = [*cfg["windows"]["features"], *EXTRA_FEATURES]
    if frame == "enu":
        features = ["rel_e", "rel_n", "rel_u", "ve", "vn", "vu", *features]
    win = win_cfg(cfg, features, frame)
    assert {"rel_x", "vel_x", "wind_x", "yaw_rel_sin", "roll", "pitch"} <= set(features)
    channels = kin.channels_for(features, frame)
    path = flight_csv(tmp_path / "1.csv", seed=3, gap_at_s=40.0, gap_s=2.5)
    arrays = offline(path, cfg, channels)
    assert len(np.unique(arrays["segment_key"])) == 2  # the gap splits the flight
    ends = full_window_ends(arrays["segment_key"], WS)
    scaling = fit_scaling(arrays, ends[ends < len(arrays["t"]) - HS], win, HZ)
    assert scaling.frame == frame and scaling.channels == channels
    expected = gather_inputs(arrays, ends, WS, scaling)
    # the heading-frame features are not ENU ones in disguise: the drone turns in this flight
    assert np.ptp(arrays["yaw"]) > 1.0

    capture = Capture(HS)
    meta = ModelMeta(ws=WS, hs=HS, hz=HZ, target="cv_residual", threshold=0.5,
                     n_features=len(features), scaling=scaling, config=cfg)
    monitor = Monitor(Predictor(capture, meta, "capture", "test"))
    records, err = replay(monitor, path.read_text())
    assert err == ""
    got = np.concatenate(capture.inputs)
    np.testing.assert_allclose([r["t"] for r in records], arrays["t"][ends], atol=1e-9)
    assert got.shape == expected.shape == (len(ends), WS, len(features))
    for i, f in enumerate(features):
        np.testing.assert_allclose(got[..., i], expected[..., i], rtol=1e-5, atol=1e-5,
                                   err_msg=f)
    # with zero residuals the prediction is constant velocity from the offline position
    origin = first_fix(path)
    for r, i in zip(records[::40], ends[::40], strict=True):
        want = arrays["pos"][i] + arrays["vel"][i].astype(float) * 1.0
        np.testing.assert_allclose(pred_enu(r, origin)[0], want, atol=5e-3)


RAW = Path(__file__).resolve().parents[1] / "data" / "raw" / "flights"


@pytest.mark.realdata
@pytest.mark.skipif(not (RAW / "109.csv").exists(), reason="data/raw is absent: `dvc pull`")
def test_streaming_inputs_equal_the_offline_pipeline_on_a_real_flight(cfg):
    path = RAW / "109.csv"  # a logging gap over 1 s in the air
    features = [*cfg["windows"]["features"], *EXTRA_FEATURES]
    win = win_cfg(cfg, features)
    arrays = offline(path, cfg, kin.channels_for(features, "heading"))
    ends = full_window_ends(arrays["segment_key"], WS)
    scaling = fit_scaling(arrays, ends[ends < len(arrays["t"]) - HS], win, HZ)
    capture = Capture(HS)
    meta = ModelMeta(WS, HS, HZ, "cv_residual", 0.5, len(features), scaling, cfg)
    records, err = replay(Monitor(Predictor(capture, meta, "capture", "t")), path.read_text())
    assert err == ""
    np.testing.assert_allclose([r["t"] for r in records], arrays["t"][ends], atol=1e-9)
    np.testing.assert_allclose(np.concatenate(capture.inputs),
                               gather_inputs(arrays, ends, WS, scaling), rtol=1e-5, atol=1e-5)


class Oracle:
    """A stand-in network that knows the flight: it predicts the true future, in `target` space
    (past a segment's end, the last position: those predictions are not checked)."""

    def __init__(self, arrays: dict[str, np.ndarray], ends: np.ndarray, target: str,
                 frame: str) -> None:
        padded = {**arrays, "pos": np.vstack([arrays["pos"], np.repeat(arrays["pos"][-1:], HS,
                                                                        axis=0)])}
        self.future = future_targets(padded, ends, HS, HZ, target, frame).reshape(len(ends), -1)
        self.done = 0

    def __call__(self, x: np.ndarray) -> np.ndarray:
        out = self.future[self.done:self.done + len(x)]
        self.done += len(x)
        return np.hstack([np.full((len(x), len(STATES)), 0.25), out,
                          np.ones((len(x), HS))]).astype(np.float32)


@pytest.mark.parametrize(("target", "frame"), VALID_TARGETS)
def test_predictions_go_back_to_the_true_future_and_score_zero(cfg, tmp_path: Path, target,
                                                               frame):
    path = flight_csv(tmp_path / "1.csv", seed=8, gap_at_s=40.0, gap_s=2.5)
    features = cfg["windows"]["features"] if frame == "heading" else ["rel_e", "ve", "height"]
    win = win_cfg(cfg, features, frame, target)
    arrays = offline(path, cfg, kin.channels_for(features, frame))
    ends = full_window_ends(arrays["segment_key"], WS)   # every window the monitor makes
    key = arrays["segment_key"]
    inside = ends[(ends + HS < len(key)) & (key[np.minimum(ends + HS, len(key) - 1)] == key[ends])]
    scaling = fit_scaling(arrays, inside, win, HZ)
    meta = ModelMeta(WS, HS, HZ, target, 0.5, len(features), scaling, cfg)
    records, _ = replay(Monitor(Predictor(Oracle(arrays, ends, target, frame), meta, "oracle",
                                          "t")), path.read_text())
    assert len(records) == len(ends)
    origin = first_fix(path)
    at = {int(i): r for i, r in zip(ends, records, strict=True)}
    for i in inside[::37]:
        want = arrays["pos"][i + np.array([10, 20, 30])]
        np.testing.assert_allclose(pred_enu(at[int(i)], origin), want, atol=5e-3)
    # 1, 2 and 3 s later the drone is exactly where the oracle said: errors of (almost) zero
    scored = [at[int(i)] for i in inside + HS if int(i) in at and key[i] == key[i - HS]]
    assert scored
    assert all(e is not None and e < 1e-3 for r in scored for e in r["error_m"].values())


def test_rows_one_at_a_time_give_the_same_inputs_as_one_batch(cfg, tmp_path: Path):
    path = flight_csv(tmp_path / "1.csv", seed=4)
    features = cfg["windows"]["features"]
    win = win_cfg(cfg, target="displacement")
    arrays = offline(path, cfg, kin.channels_for(features, win["frame"]))
    ends = full_window_ends(arrays["segment_key"], WS)
    scaling = fit_scaling(arrays, ends[:-HS], win, HZ)
    meta = ModelMeta(ws=WS, hs=HS, hz=HZ, target="displacement", threshold=0.5,
                     n_features=len(features), scaling=scaling, config=cfg)
    df = pd.read_csv(path)
    batched, single = Capture(HS), Capture(HS)
    Monitor(Predictor(batched, meta, "capture", "t")).push(
        [Row("a", r) for r in df.to_numpy()])
    one = Monitor(Predictor(single, meta, "capture", "t"))
    for r in df.to_numpy():
        one.push([Row("a", r)])
    np.testing.assert_array_equal(np.concatenate(batched.inputs), np.concatenate(single.inputs))


def test_grid_range_is_uniform_grid():
    rng = np.random.default_rng(0)
    for t0 in np.round(rng.uniform(0, 500, 300), 2):
        t1 = t0 + float(rng.choice([0.0, 0.1, 0.2, 0.37, 1.0]))
        k0, k1 = (int(k[0]) for k in grid_ranges(np.array([t0]), np.array([t1]), HZ))
        np.testing.assert_array_equal(np.arange(k0, k1 + 1) / HZ, uniform_grid(t0, t1, HZ))


def test_fleet_buffers_hold_the_last_window_and_grow():
    buf = FleetBuffers(ws=4, n_step=2, horizon_steps=[1, 3], n_cells=3)
    slots = np.array([buf.add((40.0, -79.0, 250.0)) for _ in range(40)])  # past the first 16
    for p in range(7):
        steps = np.stack([np.full(2, 100 * d + p, np.float32) for d in slots])
        buf.write(slots, np.full(40, p), steps, np.tile([p, 0.0, 0.0], (40, 1)))
    got, pos = buf.windows(slots[[0, 39]], np.array([6, 6]))
    np.testing.assert_array_equal(got[:, :, 0], [[3, 4, 5, 6], [3903, 3904, 3905, 3906]])
    np.testing.assert_array_equal(pos[0, :, 0], [3, 4, 5, 6])
    k, at = np.array([10, 10]), np.array([[[1.0, 0, 0], [3.0, 0, 0]]] * 2)
    buf.expect(slots[:2], k, at, np.array([[0.5, 1.5], [0.6, 1.6]]), np.array([2, 1]))
    here = np.zeros((2, 3))
    err, given, cell = buf.score(slots[:2], k + 1, here)
    np.testing.assert_array_equal(err[:, 0], [1.0, 1.0])
    np.testing.assert_array_equal(given[:, 0], [0.5, 0.6])   # the radius given with it
    np.testing.assert_array_equal(cell[:, 0], [2, 1])        # and its window's cell
    assert np.isnan(err[:, 1]).all() and np.isnan(given[:, 1]).all()  # the 3-step one is later
    err, given, cell = buf.score(slots[:2], k + 3, here)
    np.testing.assert_array_equal(err[:, 1], [3.0, 3.0])
    np.testing.assert_array_equal(given[:, 1], [1.5, 1.6])
    assert buf.log_scale.shape[1:] == (3, 2)   # a scale per cell and horizon


def test_unwrap_step_matches_numpy():
    raw = np.angle(np.exp(1j * np.cumsum(np.full(200, 0.3))))  # wraps many times
    fix, out = 0.0, [raw[0]]
    for a, b in itertools.pairwise(raw):
        fix = float(unwrap_steps(np.array([a]), np.array([b]), np.array([fix]))[0])
        out.append(b + fix)
    np.testing.assert_allclose(out, np.unwrap(raw), atol=1e-12)


def test_round6_is_round_also_next_to_half_way():
    rng = np.random.default_rng(1)
    near = (rng.integers(-10**6, 10**9, 2000) + 0.5) / 1e6  # where np.round(x, 6) can differ
    x = np.concatenate([near, np.nextafter(near, np.inf), np.nextafter(near, -np.inf),
                        rng.uniform(0, 5000, 2000), [0.0, -0.0, 1e17, -3.25e15]])
    assert round6(x).tolist() == [round(v, 6) for v in x.tolist()]


def test_grid_ranges_are_uniform_grid_for_arrays():
    rng = np.random.default_rng(2)
    t0 = np.concatenate([np.round(rng.uniform(0, 500, 300), 2), rng.uniform(0, 500, 300)])
    t1 = t0 + rng.choice([0.0, 0.1, 0.2, 0.37, 1.0], len(t0))
    k0, k1 = grid_ranges(t0, t1, HZ)
    for a, b, lo, hi in zip(t0, t1, k0, k1, strict=True):
        np.testing.assert_array_equal(np.arange(lo, hi + 1) / HZ, uniform_grid(a, b, HZ))


def test_unwrap_steps_unwraps_many_chains_at_once():
    rng = np.random.default_rng(3)
    # three chains: steady wrapping, random jumps, and steps of exactly +-pi (np.unwrap's edge)
    raw = np.stack([np.angle(np.exp(1j * np.cumsum(np.full(300, 0.3)))),
                    rng.uniform(-np.pi, np.pi, 300),
                    np.resize([0.0, np.pi, 0.0, -np.pi], 300)], axis=1)
    fix, out = np.zeros(3), [raw[0]]
    for a, b in itertools.pairwise(raw):
        fix = unwrap_steps(a, b, fix)
        out.append(b + fix)
    np.testing.assert_allclose(np.array(out), np.unwrap(raw, axis=0), atol=1e-12)


def test_occurrence_and_rounds():
    keys = np.array([5, 3, 5, 5, 3, 9])
    occ = occurrence(keys)
    np.testing.assert_array_equal(occ, [0, 0, 1, 2, 1, 0])
    assert [r.tolist() for r in rounds(occ)] == [[0, 1, 5], [2, 4], [3]]
    assert [r.tolist() for r in rounds(occurrence(np.array([7, 1, 4])))] == [[0, 1, 2]]
    assert occurrence(np.zeros(0, int)).tolist() == [] and rounds(np.zeros(0, int)) == []


def test_json_lines_are_the_records():
    fmt = RecordFormat([1, 2, 3], threshold=0.5, alert_m=2.0, anticipated=[True, True, False],
                       region_alert=True)
    nan = np.nan
    ahead = np.full((3, 3, 5), nan, np.float32)
    ahead[:, :2] = np.linspace(0.0, 1.0, 30).reshape(3, 2, 5)
    steps = Steps(slots=np.array([0, 1, 0]), t=np.array([12.3, 0.1 + 0.2, 12.4]),
                  geo=np.array([[40.123456789, -79.987654321, 250.12345], [1e-5, -2e-9, 0.0],
                                [40.0, -79.0, 250.0]]),
                  probs=np.array([[0.5, 0.49999, 0.123456, 1.0, 0.0], [0.9, 0.1, 0.2, 0.3, 0.4],
                                  [0.0] * 5], np.float32),
                  pred=np.arange(27, dtype=float).reshape(3, 3, 3) + 0.123456789,
                  errors=np.array([[2.00049, nan, 1.23456], [0.5, 3.0, nan], [1.0, 1.0, 1.0]]),
                  radius=np.array([[0.12345, 1.0, 2.0], [nan] * 3, [1.0, 2.0, 3.0]]),
                  ahead=ahead,
                  given=np.array([[2.0, 1.0, 1.2344], [0.4, nan, 1.0], [1.0, 2.0, 0.9996]]))
    drones = ['d "1" \u00e9', "2", "3"]
    records = fmt.dicts(steps, drones)
    text = fmt.lines(steps, [json.dumps(d).encode() for d in drones])
    assert text.endswith(b"\n") and text.isascii()
    assert [json.loads(line) for line in text.decode().splitlines()] == records
    # the lines are filled in one `%` over all of them: a drone id's % and newline are its own
    odd = ["%s %d 100%", "a\nb", "%%"]
    odd_text = fmt.lines(steps, [json.dumps(d).encode() for d in odd])
    assert [json.loads(line) for line in odd_text.decode().splitlines()] == fmt.dicts(steps, odd)
    first, second, third = records
    assert first["on"] == ["IDLE-HOVER", "HMSL"] and first["states"]["TURN"] == 0.1235
    assert first["error_m"] == {"1s": 2.0, "2s": None, "3s": 1.235}
    assert "alert" not in third and second["lat"] == 1e-05 and second["lon"] == -0.0
    assert first["pred"][1] == {"in_s": 2, "t": 14.3, "lat": 3.12345679, "lon": 4.12345679,
                                "alt": 5.123, "radius_m": 1.0,
                                "states": dict(zip(STATES, [0.1724, 0.2069, 0.2414, 0.2759,
                                                            0.3103], strict=True))}
    assert first["pred"][0]["radius_m"] == 0.123 and second["pred"][0]["radius_m"] is None
    assert first["pred"][2]["states"] is None   # 3 s is not an anticipation horizon here
    # the alerts, checked by hand on the numbers as printed: --alert-m on the 1-s error
    # (2.00049 > 2); --alert where error_m > the radius given with the prediction, strictly
    # (1 s: 2.0 is not over 2.0; 3 s: 1.235 is over 1.234)
    assert first["alert"]["error_m"] == 2.0 and first["alert"]["threshold_m"] == 2.0
    assert first["alert"]["outside"] == [{"in_s": 3, "error_m": 1.235, "radius_m": 1.234,
                                          "by_m": 0.001}]
    assert first["alert"]["message"] == ("2.0 m from where it was predicted 1 s earlier; outside "
                                         "the 90 % region predicted 3 s earlier by 0.00 m "
                                         "(error 1.24 m, radius 1.23 m)")
    assert second["alert"] == {"outside": [{"in_s": 1, "error_m": 0.5, "radius_m": 0.4,
                                            "by_m": 0.1}],
                               "message": "outside the 90 % region predicted 1 s earlier by "
                                          "0.10 m (error 0.50 m, radius 0.40 m)"}
    # third: 1.0 and 1.0 inside 1.0 and 2.0; 1.0 against 0.9996, which prints as 1.0
    assert fmt.alerting(steps).tolist() == [True, True, False]
    assert second["t"] == 0.3 and fmt.lines(steps.empty(3), []) == b""
    plain = RecordFormat([1, 2, 3], threshold=0.5, alert_m=None)   # neither alert asked for
    assert not plain.alerting(steps).any()
    assert all("alert" not in r for r in plain.dicts(steps, drones))


def csv_line(header: list[str], values: list[str], drone: str = "d1") -> str:
    """A CSV line of `header`'s columns: the FLIGHT_COLUMNS `values` and the drone id."""
    fields = dict(zip(FLIGHT_COLUMNS, values, strict=True), drone=drone)
    return ",".join(fields[c] for c in header)


@pytest.mark.parametrize("pandas_rows", [10**9, 0], ids=["loadtxt", "pandas"])
def test_plain_lines_parse_as_the_csv_path_does_or_not_at_all(pandas_rows, monkeypatch):
    monkeypatch.setattr(rows_module, "PANDAS_ROWS", pandas_rows)   # each of read_plain's parsers
    df, _ = make_flight(seed=9)
    numbers = [[repr(float(v)) for v in row] for row in df.to_numpy()[:40]]
    for header in (["drone", *FLIGHT_COLUMNS], [*FLIGHT_COLUMNS, "drone"], list(FLIGHT_COLUMNS)):
        parser = RowParser(header, "t")
        line = functools.partial(csv_line, header)
        good = [line(v, f"d{i % 3}") for i, v in enumerate(numbers)]
        odd = numbers[5][:]
        odd[1:5] = [" 2.5", "+.5 ", "1E-3", "-0"]   # spellings float() takes
        subtle = numbers[6][:]   # values whose bits a fast parser can get wrong
        subtle[1:5] = ["-1e-400", "2.2250738585072011e-308", "0.1000000000000000055511151231257827",
                       "  7  "]
        lat = FLIGHT_COLUMNS.index("position_y")
        bad = {"quoted": line([*numbers[3][:3], '"1.0"', *numbers[3][4:]]),
               "extra field": good[3] + ",1",
               "missing field": good[3].rsplit(",", 1)[0], "blank": "", "text": line(
                   [*numbers[3][:2], "abc", *numbers[3][3:]]),
               "nan": line([*numbers[3][:2], "nan", *numbers[3][3:]]),
               "no fix": line([*numbers[3][:lat - 1], "0.0", "0.0", *numbers[3][lat + 1:]])}
        if "drone" in header:
            bad["empty id"] = line(numbers[3], " ")
        for name, lines in {"good": good, "odd": [*good[:3], line(odd), line(subtle)],
                            **{k: [*good[:3], v, *good[3:6]] for k, v in bad.items()}}.items():
            plain = parser.parse_plain(lines, 2)
            slow, skipped = parser.parse_many(list(csv.reader(lines)), range(2, 2 + len(lines)))
            if name in ("good", "odd"):
                assert plain is not None and not skipped, name
                assert plain.drones == slow.drones and plain.lines == list(slow.lines), name
                np.testing.assert_array_equal(plain.values, slow.values)
                assert plain.values.tobytes() == slow.values.tobytes(), name
            else:
                assert plain is None, name


class Echo:
    """A stand-in network whose outputs depend on each window alone (none on the batch); with
    `anticipate` horizons of anticipated states."""

    def __init__(self, hs: int, anticipate: int = 0) -> None:
        self.hs, self.anticipate = hs, anticipate

    def __call__(self, x: np.ndarray) -> np.ndarray:
        probs = 1 / (1 + np.exp(-x[:, -1, :len(STATES)]))
        traj = np.tile(x[:, :, :3].mean(axis=1), (1, self.hs))
        ahead = 1 / (1 + np.exp(-x[:, -1, 3:3 + len(STATES) * self.anticipate]))
        spread = 0.2 + np.abs(np.tile(x[:, -1, 5:6], (1, self.hs)))
        return np.hstack([probs, traj, ahead, spread]).astype(np.float32)


def fleet_rows(n_drones: int) -> list[Row]:
    """Rows of several drones interleaved in time, one with a gap and flipped quaternions, and
    one late row (time going back)."""
    rows = []
    for d in range(n_drones):
        df, _ = make_flight(seed=40 + d, **({"gap_at_s": 30.0, "gap_s": 2.5} if d == 0 else {}))
        values = df.to_numpy(dtype=float, copy=True)
        if d == 1:
            flip = np.random.default_rng(d).random(len(values)) < 0.3
            values[np.ix_(flip, [df.columns.get_loc(c) for c in df.columns
                                 if c.startswith("orientation")])] *= -1
        rows += [Row(f"drone{d}", v) for v in values]
    rows.sort(key=lambda r: r.values[0])
    late = rows[500]
    rows.insert(600, Row(late.drone, late.values.copy()))
    return [Row(r.drone, r.values, line) for line, r in enumerate(rows, start=2)]


def unit_regions(factor: float = 1.0) -> Regions:
    """Regions whose radius is `factor` times the spread at every level and step."""
    return Regions(LEVELS, np.full((len(LEVELS), HS), factor))


@pytest.mark.slow
def test_a_fleet_in_one_push_gives_what_row_by_row_gives(cfg):
    features = cfg["windows"]["features"]
    scaling = neutral_scaling(features)
    meta = ModelMeta(WS, HS, HZ, "cv_residual", 0.5, len(features), scaling, cfg,
                     anticipate_s=(1.0, 3.0), regions=unit_regions(2.0))
    rows = fleet_rows(4)
    kw = {"alert_m": 1.0, "alert": True}
    together, bad = Monitor(Predictor(Echo(HS, 2), meta, "echo", "t"), **kw).push(rows)
    one = Monitor(Predictor(Echo(HS, 2), meta, "echo", "t"), **kw)
    single, single_bad = [], []
    for r in rows:
        records, skipped = one.push([r])
        single += records
        single_bad += skipped
    assert bad == single_bad and len(bad) == 1 and "not after" in bad[0][1]
    assert {r["drone"] for r in together} == {f"drone{d}" for d in range(4)}
    assert any(r["error_m"]["1s"] is None for r in together[500:])  # the gap restarts one
    assert any("alert" in r for r in together)
    assert any("outside" in r.get("alert", {}) for r in together)
    # anticipation horizons 1 and 3 s: the 2-s prediction has no states
    assert [p["states"] is None for p in together[0]["pred"]] == [False, True, False]
    key = lambda r: (r["drone"], r["t"])  # noqa: E731
    assert sorted(together, key=key) == sorted(single, key=key)


def test_bench_step_runs_the_stream_path(cfg):
    from mlfst.bench_monitor import step, stream, telemetry

    features = cfg["windows"]["features"]
    scaling = neutral_scaling(features)
    meta = ModelMeta(WS, HS, HZ, "cv_residual", 0.5, len(features), scaling, cfg)
    run = stream(Predictor(Echo(HS), meta, "echo", "t"))
    made = [step(run, lines) for lines in telemetry(3, WS + 2)]
    assert made == [0] * (WS - 1) + [3, 3, 3]
    assert run.summary.steps == 9 and run.summary.rows == 3 * (WS + 2)


def test_bench_says_the_start_warning_once_for_all_its_airborne_drones(cfg):
    from mlfst.bench_monitor import StartWarningOnce, step, stream, telemetry

    # a model that reads the height above the first fix, so the monitor warns about airborne
    # first rows (the default reads nothing relative to the first fix and is not warned about)
    features = [*cfg["windows"]["features"], "height"]
    meta = ModelMeta(WS, HS, HZ, "cv_residual", 0.5, len(features),
                     neutral_scaling(features), cfg)
    plain, once = io.StringIO(), io.StringIO()
    err = StartWarningOnce(once)
    for out in (plain, err, err):  # two streams through one bench stderr, as main runs them
        run = stream(Predictor(Echo(HS), meta, "echo", "t"), out)
        for lines in telemetry(3, 2):
            step(run, lines)
        print("bench: another line", file=out)
    warned = [ln for ln in plain.getvalue().splitlines() if StartWarningOnce.PHRASE in ln]
    assert len(warned) == 3  # the monitor itself warns once per drone
    lines = once.getvalue().splitlines()
    (said,) = [ln for ln in lines if StartWarningOnce.PHRASE in ln]
    assert said.startswith(warned[0]) and "said once" in said
    assert lines.count("bench: another line") == 2 and err.repeats == 5


def test_features_the_monitor_cannot_compute_live_are_refused(cfg):
    features = [*cfg["windows"]["features"], "airborne"]
    sc = neutral_scaling(features)
    meta = ModelMeta(WS, HS, HZ, "displacement", 0.5, len(features), sc, cfg)
    with pytest.raises(ValueError, match="airborne"):
        Monitor(Predictor(Capture(HS), meta, "capture", "t"))


def test_pacer_replays_at_the_given_speed():
    now = [100.0]
    slept: list[float] = []

    def sleep(s: float) -> None:
        slept.append(s)
        now[0] += s

    pacer = Pacer(2.0, clock=lambda: now[0], sleep=sleep)
    rows = RowBatch.of([Row("a", np.r_[t, np.zeros(20)]) for t in (10.0, 10.0, 10.4, 11.0)])
    groups = list(pacer.groups(rows))
    assert [len(g) for g in groups] == [2, 1, 1]
    np.testing.assert_allclose(slept, [0.2, 0.3])
    assert [len(g) for g in Pacer(0.0).groups(rows)] == [4]
