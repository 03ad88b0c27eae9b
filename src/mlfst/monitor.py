"""`mlfst monitor`: live flight state and 3-s trajectory from streaming telemetry.

Pure core: `Monitor.push(rows)` takes raw CMU-format telemetry rows of any drones, in arrival
order, and returns one record per 10 Hz grid step whose input window is full. Per drone it
does the offline preparation incrementally, with the same arithmetic as `prepare.prepare_flight`
and `windows.gather_inputs`:

- a rolling resampler: each raw row emits the grid steps since the previous one, interpolated
  between the two rows as np.interp does; a gap over data.max_gap_s starts a new segment and
  empties the drone's window (nothing is interpolated across it);
- ENU with the origin at the drone's first fix, body velocity rotated to ENU with the
  sign-continuous, renormalised quaternion, yaw unwrapped within the segment;
- the windows of every drone that advanced are scaled with the checkpoint's scaler and run in
  one forward pass; predictions go back to latitude, longitude and altitude, and each is scored
  against where the drone is when its time comes (1, 2, 3 s later).

Thin I/O: `run_stream` reads CSV (a flight file or stdin with a drone id column), paces a
replay, reports bad rows on stderr and writes JSON lines.
"""

from __future__ import annotations

import csv
import gc
import itertools
import json
import math
import re
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, NamedTuple

import numpy as np
import pymap3d
from scipy.spatial.transform import Rotation

from mlfst import STATES
from mlfst.export import META_FILE, ModelMeta, in_eval_mode, sidecar_path
from mlfst.prepare import BODY_VEL, LINEAR_CHANNELS, QUAT, rotate_body_to_enu
from mlfst.schema import FLIGHT_COLUMNS, DataError
from mlfst.windows import (
    RELATIVE_FEATURES,
    scale_steps,
    step_features,
    to_displacement,
)

COL = {c: i for i, c in enumerate(FLIGHT_COLUMNS)}
# What is interpolated onto the grid, per raw row (the wind angle as its sine and cosine).
INTERP = ("lat", "lon", "alt", *LINEAR_CHANNELS, *QUAT, "wind_sin", "wind_cos")
_I = {c: i for i, c in enumerate(INTERP)}
_FROM_ROW = np.array([COL[c] for c in ("position_y", "position_x", "position_z",
                                       *LINEAR_CHANNELS, *QUAT)])
_QI = np.array([_I[c] for c in QUAT])
_QUAT_COLS = [COL[c] for c in QUAT]
# Step columns the streaming preparation computes; the airborne flag (a centred filter) and
# per-flight parameters are not known live.
STREAMABLE = frozenset({*INTERP[:-2], "wind_angle", "wind_angle_sin", "wind_angle_cos", "e", "n",
                        "u", "height", "ve", "vn", "vu", "yaw", "yaw_sin", "yaw_cos"})


class Row(NamedTuple):
    """One raw telemetry row: the 21 FLIGHT_COLUMNS as float64, and where it came from."""

    drone: str
    values: np.ndarray
    line: int = 0


class BadRow(ValueError):
    """A row the monitor skips; the message says why."""


# Model backends


@dataclass(frozen=True)
class Predictor:
    """A network mapping scaled windows (B, WS, F) float32 to (B, 5 + 3*HS), with its metadata."""

    run: Callable[[np.ndarray], np.ndarray]
    meta: ModelMeta
    backend: str
    source: str


def torch_predictor(net: Any, meta: ModelMeta, source: str, threads: int | None = None,
                    bf16: bool = False) -> Predictor:
    """The network on torch; `bf16` runs it under bfloat16 autocast (AMX / AVX-512 BF16 CPUs
    run the LSTMs 2-3x faster; probabilities move by up to ~0.01, positions by centimetres)."""
    import torch

    if threads:
        torch.set_num_threads(threads)
    net = in_eval_mode(net)

    def run(x: np.ndarray) -> np.ndarray:
        with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            return net(torch.from_numpy(x)).float().numpy()

    return Predictor(run, meta, "torch-bf16" if bf16 else "torch", source)


def onnx_predictor(path: str | Path, threads: int | None = None,
                   meta: ModelMeta | None = None) -> Predictor:
    """An .onnx file run by onnxruntime; the metadata from its JSON sidecar unless given."""
    import onnxruntime as ort

    path = Path(path)
    if meta is None:
        side = sidecar_path(path)
        if not side.exists():
            raise FileNotFoundError(f"{side} is missing: export with `mlfst export --format onnx`"
                                    ", which writes the model and its metadata side by side")
        meta = ModelMeta.from_dict(json.loads(side.read_text()))
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads or 0
    opts.inter_op_num_threads = 1
    session = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
    name = session.get_inputs()[0].name

    def run(x: np.ndarray) -> np.ndarray:
        return session.run(None, {name: x})[0]

    return Predictor(run, meta, "onnxruntime", str(path))


@contextmanager
def _mlflow_store(uri: str | None) -> Iterator[None]:
    """The project's MLflow store (or `uri`) for tracking and registry, restored afterwards."""
    import mlflow

    from mlfst import tracking

    before = mlflow.get_tracking_uri(), mlflow.get_registry_uri()
    target = uri or tracking.tracking_uri()
    mlflow.set_tracking_uri(target)
    mlflow.set_registry_uri(target)
    try:
        yield
    finally:
        mlflow.set_tracking_uri(before[0])
        mlflow.set_registry_uri(before[1])


def mlflow_uri(source: str) -> str | None:
    """models:/NAME/VERSION and runs:/ID/model as given; a bare run id as runs:/ID/model."""
    if source.startswith(("models:/", "runs:/")):
        return source
    if re.fullmatch(r"[0-9a-f]{32}", source) and not Path(source).exists():
        return f"runs:/{source}/model"
    return None


def load_mlflow_model(uri: str, tracking_uri: str | None = None) -> tuple[Any, ModelMeta]:
    """The logged exportable network and its metadata (extra_files/mlfst_model.json)."""
    import mlflow

    with _mlflow_store(tracking_uri), tempfile.TemporaryDirectory() as tmp:
        local = Path(mlflow.artifacts.download_artifacts(artifact_uri=uri, dst_path=tmp))
        meta_file = local / "extra_files" / META_FILE
        if not meta_file.exists():
            raise FileNotFoundError(f"{uri} has no {META_FILE}: log it with the evaluate stage "
                                    "of this version (export.log_model)")
        meta = ModelMeta.from_dict(json.loads(meta_file.read_text()))
        net = mlflow.pytorch.load_model(str(local), map_location="cpu")
    return net, meta


def load_predictor(source: str | None = None, backend: str = "auto", threads: int | None = None,
                   tracking_uri: str | None = None, bf16: bool = False) -> Predictor:
    """The model from the pipeline (default), a checkpoint, an .onnx, or MLflow.

    backend "auto" runs .onnx files with onnxruntime and the rest with torch; "onnxruntime"
    with a torch source exports it to a temporary ONNX file first. `bf16`: torch only.
    """
    if bf16 and (backend == "onnxruntime" or (source or "").endswith(".onnx")):
        raise ValueError("bf16 is for the torch backend; onnxruntime runs fp32 or int8 models "
                         "(`mlfst export --quantize`)")
    from mlfst.paths import resolve

    if backend not in ("auto", "torch", "onnxruntime"):
        raise ValueError(f"backend must be auto, torch or onnxruntime, got {backend!r}")
    source = source or str(resolve("models/model.ckpt"))
    if source.endswith(".onnx"):
        if backend == "torch":
            raise ValueError("an .onnx model runs on the onnxruntime backend only")
        return onnx_predictor(source, threads)
    uri = mlflow_uri(source)
    if uri is not None:
        if backend == "onnxruntime":
            # MLflow holds a torch.export program, which only the dynamo exporter (onnxscript)
            # turns into ONNX
            raise ValueError("an MLflow model runs on the torch backend; for onnxruntime, "
                             "`mlfst export --format onnx --model CHECKPOINT` and monitor the "
                             ".onnx")
        net, meta = load_mlflow_model(uri, tracking_uri)
    else:
        from mlfst.evaluate import load_model

        module = load_model(source)
        net, meta = module.exportable(), ModelMeta.from_module(module)
    if backend != "onnxruntime":
        return torch_predictor(net, meta, source, threads, bf16)
    from mlfst.export import export_net_onnx

    with tempfile.TemporaryDirectory() as tmp:
        path, _ = export_net_onnx(net, meta, Path(tmp) / "model.onnx")
        predictor = onnx_predictor(path, threads, meta)
    return Predictor(predictor.run, meta, predictor.backend, source)


# Parsing rows


@dataclass
class RowBatch:
    """Rows of telemetry as one array (the 21 FLIGHT_COLUMNS per row) and the drone of each."""

    drones: list[str]
    values: np.ndarray          # (N, 21) float64
    lines: list[int]

    def __len__(self) -> int:
        return len(self.drones)

    def part(self, a: int, b: int) -> RowBatch:
        return RowBatch(self.drones[a:b], self.values[a:b], self.lines[a:b])

    @classmethod
    def of(cls, rows: Sequence[Row]) -> RowBatch:
        values = np.array([r.values for r in rows], dtype=np.float64)
        return cls([r.drone for r in rows], values.reshape(len(rows), len(FLIGHT_COLUMNS)),
                    [r.line for r in rows])


class RowParser:
    """CSV fields to rows, checked: numbers, finite, a GPS fix, a usable quaternion."""

    def __init__(self, header: Sequence[str], source: str, id_column: str = "drone",
                 default_id: str = "0") -> None:
        names = [h.strip() for h in header]
        missing = [c for c in FLIGHT_COLUMNS if c not in names]
        if missing:
            raise DataError(source, f"header lacks column(s) {', '.join(missing)}: expected the "
                                    f"CMU per-flight columns ({', '.join(FLIGHT_COLUMNS)})"
                                    f" and optionally '{id_column}'", row=1, column=missing[0])
        self.names = names
        self._idx = [names.index(c) for c in FLIGHT_COLUMNS]
        self._id = names.index(id_column) if id_column in names else None
        self.default_id = default_id

    def parse(self, fields: Sequence[str], line: int = 0) -> Row:
        """One row, or BadRow saying what is wrong with it."""
        if len(fields) != len(self.names):
            raise BadRow(f"{len(fields)} field(s), expected {len(self.names)}")
        drone = fields[self._id].strip() if self._id is not None else self.default_id
        if not drone:
            raise BadRow("empty drone id")
        try:
            values = np.array([float(fields[i]) for i in self._idx])
        except ValueError:
            values = np.full(len(FLIGHT_COLUMNS), np.nan)
        if not np.isfinite(values).all():
            for j, i in enumerate(self._idx):
                if not _finite(fields[i]):
                    raise BadRow(f"column '{FLIGHT_COLUMNS[j]}': {fields[i].strip()!r} is not "
                                 "a finite number")
        check_values(values)
        return Row(drone, values, line)

    def parse_many(self, rows: Sequence[Sequence[str]], lines: Sequence[int],
                   ) -> tuple[RowBatch, list[tuple[int, str]]]:
        """Many rows at once, and (line, reason) for those skipped.

        The numbers are converted and checked as one array; a row that fails is read again
        alone by `parse`, whose message says what is wrong.
        """
        width = len(self.names)
        drones = [(f[self._id].strip() if self._id is not None else self.default_id)
                  if len(f) == width else "" for f in rows]
        try:
            values = np.array([[f[i] for i in self._idx] if len(f) == width else _NAN_FIELDS
                               for f in rows], dtype=np.float64)
            good = valid_rows(values.reshape(len(rows), len(FLIGHT_COLUMNS)))
        except ValueError:  # a field that is not a number: row by row below
            values, good = np.full((len(rows), len(FLIGHT_COLUMNS)), np.nan), np.zeros(
                len(rows), dtype=bool)
        good &= np.array([bool(d) for d in drones], dtype=bool)
        bad = []
        for i in np.flatnonzero(~good):
            try:
                values[i] = self.parse(rows[i], lines[i]).values
                good[i] = True
            except BadRow as exc:
                bad.append((lines[i], str(exc)))
        keep = np.flatnonzero(good).tolist()
        return RowBatch([drones[i] for i in keep], values[keep], [lines[i] for i in keep]), bad


_NAN_FIELDS = ["nan"] * len(FLIGHT_COLUMNS)


def _finite(text: str) -> bool:
    try:
        return math.isfinite(float(text))
    except ValueError:
        return False


def check_values(values: np.ndarray) -> None:
    """BadRow unless one row's numbers are usable (`valid_rows` for many)."""
    lat, lon = values[COL["position_y"]], values[COL["position_x"]]
    if abs(lat) > 90 or abs(lon) > 180:
        raise BadRow(f"latitude {lat} / longitude {lon} out of range (position_y is latitude)")
    if lat == 0 and lon == 0:
        raise BadRow("no GPS fix (latitude and longitude are 0)")
    if math.hypot(*values[_QUAT_COLS]) < 1e-6:
        raise BadRow("the orientation quaternion is zero")


def valid_rows(values: np.ndarray) -> np.ndarray:
    """(N,) bool: the checks of `check_values` (and finiteness) for every row at once."""
    lat, lon = values[:, COL["position_y"]], values[:, COL["position_x"]]
    with np.errstate(invalid="ignore"):
        return (np.isfinite(values).all(axis=1) & (np.abs(lat) <= 90) & (np.abs(lon) <= 180)
                & ~((lat == 0) & (lon == 0))
                & (np.linalg.norm(values[:, _QUAT_COLS], axis=1) >= 1e-6))


def interp_channels(values: np.ndarray) -> np.ndarray:
    """(N, 21) rows to their (N, len(INTERP)) channels, the wind angle as sine and cosine."""
    wind = np.deg2rad(values[:, COL["wind_angle"]])
    return np.column_stack([values[:, _FROM_ROW], np.sin(wind), np.cos(wind)])


# The streaming core


def grid_range(t0: float, t1: float, hz: float) -> tuple[int, int]:
    """First and last k of `uniform_grid(t0, t1, hz)` (the times k / hz), same rounding."""
    return math.ceil(round(t0 * hz, 6)), math.floor(round(t1 * hz, 6))


def interpolate(g: np.ndarray, t0: np.ndarray, v0: np.ndarray, t1: np.ndarray,
                v1: np.ndarray) -> np.ndarray:
    """(S, C): sample s between rows (t0[s], v0[s]) and (t1[s], v1[s]), as np.interp does it:
    its formula, and the end values exactly at and beyond the ends."""
    slope = (v1 - v0) / (t1 - t0)[:, None]
    out = slope * (g - t0)[:, None] + v0
    out = np.where((g >= t1)[:, None], v1, out)
    return np.where((g <= t0)[:, None], v0, out)


def unwrap_step(prev_raw: float, raw: float, correction: float) -> float:
    """np.unwrap one sample on: the running correction added to `raw`."""
    dd = raw - prev_raw
    ddmod = (dd + math.pi) % (2 * math.pi) - math.pi
    if ddmod == -math.pi and dd > 0:
        ddmod = math.pi
    return correction if abs(dd) < math.pi else correction + ddmod - dd


@dataclass
class DroneState:
    """One drone: its last accepted row, its segment and its slot in the fleet's buffers."""

    drone: str
    slot: int
    t: float                           # time of the last accepted row
    v: np.ndarray | None = None        # its INTERP channels, quaternion sign-continuous
    q_raw: np.ndarray | None = None    # its quaternion as logged: the sign chain compares these
    sign: float = 1.0                  # the sign the chain gave it
    last_k: int = -(1 << 62)           # the last grid step emitted
    segment: int = 0
    buf_segment: int = -1
    seg_steps: int = 0                 # steps into the window ring since the segment began
    yaw_segment: int = -1
    yaw_raw: float = 0.0
    yaw_fix: float = 0.0


class FleetBuffers:
    """Every drone's last WS steps and its predictions awaiting their time, as arrays.

    Steps go into a mirrored ring of 2*WS per drone (written at j and j + WS), so the last WS
    steps are always one contiguous slice and a batch of windows is one fancy index. Pending
    predictions: per drone and horizon, a ring indexed by target step. Arrays rather than Python
    objects, so a fleet's buffers cost the garbage collector nothing.
    """

    def __init__(self, ws: int, n_step: int, horizon_steps: Sequence[int]) -> None:
        self.ws, self.n_step = ws, n_step
        self.h = np.asarray(horizon_steps, dtype=np.int64)
        self.ring = int(self.h.max(initial=0)) + 1
        self.n = 0
        self.steps: np.ndarray     # (drones, 2 WS, F) scaled steps, mirrored ring
        self.pos: np.ndarray       # (drones, 2 WS, 3) ENU, likewise
        self.origin: np.ndarray    # (drones, 3) first fix: lat, lon, alt
        self.pend_k: np.ndarray    # (drones, H, ring) target step of a pending prediction
        self.pend_pos: np.ndarray  # (drones, H, ring, 3) its ENU position
        self._grow(16)

    def _grow(self, cap: int) -> None:
        """Room for `cap` drones, keeping what is there."""
        layout = {"steps": ((2 * self.ws, self.n_step), np.float32, 0.0),
                  "pos": ((2 * self.ws, 3), np.float64, 0.0), "origin": ((3,), np.float64, 0.0),
                  "pend_k": ((len(self.h), self.ring), np.int64, -1),
                  "pend_pos": ((len(self.h), self.ring, 3), np.float64, 0.0)}
        for name, (shape, dtype, fill) in layout.items():
            new = np.full((cap, *shape), fill, dtype=dtype)
            old = getattr(self, name, None)
            if old is not None:
                new[:len(old)] = old
            setattr(self, name, new)

    def add(self, origin: Sequence[float]) -> int:
        if self.n == len(self.steps):
            self._grow(2 * self.n)
        slot, self.n = self.n, self.n + 1
        self.origin[slot] = origin
        return slot

    def write(self, slots: np.ndarray, p: np.ndarray, steps: np.ndarray, pos: np.ndarray) -> None:
        """The p-th step of each drone's current window run (one step per drone)."""
        j = p % self.ws
        self.steps[slots, j] = self.steps[slots, j + self.ws] = steps
        self.pos[slots, j] = self.pos[slots, j + self.ws] = pos

    def windows(self, slots: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B, WS, F) scaled steps and (B, WS, 3) ENU of the windows ending at step p."""
        idx = ((p + 1) % self.ws)[:, None] + np.arange(self.ws)[None, :]
        return self.steps[slots[:, None], idx], self.pos[slots[:, None], idx]

    def score(self, slots: np.ndarray, k: np.ndarray, pos: np.ndarray) -> np.ndarray:
        """(B, H): distance from `pos` to what was predicted for step k (NaN: nothing was)."""
        h, r = np.arange(len(self.h))[None, :], (k % self.ring)[:, None]
        dist = np.linalg.norm(self.pend_pos[slots[:, None], h, r] - pos[:, None, :], axis=-1)
        return np.where(self.pend_k[slots[:, None], h, r] == k[:, None], dist, np.nan)

    def expect(self, slots: np.ndarray, k: np.ndarray, at: np.ndarray) -> None:
        """Predicted ENU positions (B, H, 3) for the steps k + horizon steps."""
        targets = k[:, None] + self.h[None, :]
        where = (slots[:, None], np.arange(len(self.h))[None, :], targets % self.ring)
        self.pend_k[where], self.pend_pos[where] = targets, at


@dataclass
class Samples:
    """The grid steps that one push's rows emit, in arrival order."""

    states: list[DroneState]
    segment: np.ndarray      # (S,) the drone's segment when the step was emitted
    k: np.ndarray            # (S,) grid index: the step's time is k / hz
    values: np.ndarray       # (S, len(INTERP)) interpolated channels

    def __len__(self) -> int:
        return len(self.k)


@dataclass
class Windows:
    """The full windows of one push, in step order, with what their records need."""

    drones: list[str]
    slots: np.ndarray
    occurrence: np.ndarray   # 0 for a drone's first step in the push, 1 for its second, ...
    k: np.ndarray            # grid step index (t * hz)
    t: np.ndarray
    steps: np.ndarray        # (B, WS, F) scaled
    pos: np.ndarray          # (B, WS, 3) ENU
    vel: np.ndarray          # (B, 3) ENU velocity at t, float32 as in the step arrays
    geo: np.ndarray          # (B, 3) lat, lon, alt at t

    def __len__(self) -> int:
        return len(self.k)


class Monitor:
    """Per-drone streaming preparation and batched prediction; see the module docstring."""

    def __init__(self, model: Predictor, alert_m: float | None = None) -> None:
        meta = model.meta
        self.model, self.meta, self.alert_m = model, meta, alert_m
        self.ws, self.hs, self.hz = meta.ws, meta.hs, meta.hz
        self.scaling = meta.scaling
        self.step_names = step_features(self.scaling.features)
        unknown = [f for f in self.step_names if f not in STREAMABLE]
        if unknown:
            raise ValueError(f"feature(s) {unknown} cannot be computed from live telemetry; the "
                             f"monitor computes {sorted(STREAMABLE | set(RELATIVE_FEATURES))}")
        data = meta.config["data"]
        self.max_gap_s = float(data["max_gap_s"])
        horizons = meta.config.get("evaluate", {}).get("horizons_s", [1, 2, 3])
        # (seconds ahead, as an int when whole; steps ahead), those the model predicts
        self.horizons = [(int(h) if float(h).is_integer() else float(h), int(round(h * self.hz)))
                         for h in horizons if 1 <= int(round(h * self.hz)) <= self.hs]
        self.h_idx = np.array([s - 1 for _, s in self.horizons], dtype=int)
        features = list(self.scaling.features)
        self._step_at = [features.index(f) for f in self.step_names]
        self._rel_at = [i for i, f in enumerate(features) if f in RELATIVE_FEATURES]
        self._rel_axes = [RELATIVE_FEATURES.index(features[i]) for i in self._rel_at]
        self.drones: dict[str, DroneState] = {}
        self.buffers = FleetBuffers(self.ws, len(self.step_names), [s for _, s in self.horizons])

    # resampling

    def _resample(self, batch: RowBatch) -> tuple[Samples, list[tuple[int, str]]]:
        """The grid steps the rows emit, per drone, as prepare_flight lays them.

        The order-dependent part (times, gaps, grid indices, the quaternion's sign chain) runs
        row by row on scalars; the interpolation of every step at once.
        """
        hz = self.hz
        times = batch.values[:, COL["time"]].tolist()
        chans = interp_channels(batch.values)
        q = chans[:, _QI].copy()
        acc: list[int] = []                    # accepted rows
        prev: list[int] = []                   # the drone's previous accepted row here, or -1
        before: list[DroneState | None] = []   # ... or its state from an earlier push
        prev_t: list[float] = []
        interp: list[bool] = []                # between two rows (not a first fix or a gap)
        lo: list[int] = []
        hi: list[int] = []
        sts: list[DroneState] = []
        segs: list[int] = []
        here: dict[str, int] = {}
        bad: list[tuple[int, str]] = []
        for i, (drone, t) in enumerate(zip(batch.drones, times, strict=True)):
            st = self.drones.get(drone)
            j = here.get(drone, -1)
            if st is None:
                # the ENU origin is the drone's first fix
                st = self.drones[drone] = DroneState(drone, self.buffers.add(chans[i, :3]), t)
                k0, k1 = grid_range(t, t, hz)
                between, earlier, t0 = False, None, t
            elif t <= st.t:
                bad.append((batch.lines[i], f"time {t} is not after drone {drone}'s previous "
                                            f"row ({st.t})"))
                continue
            else:
                earlier, t0 = (st if j < 0 else None), st.t
                between = t - st.t <= self.max_gap_s
                if between:
                    k0, k1 = grid_range(st.t, t, hz)
                    k0 = max(k0, st.last_k + 1)
                else:  # a gap: a new segment starts here, nothing is interpolated across it
                    st.segment += 1
                    k0, k1 = grid_range(t, t, hz)
            acc.append(i)
            prev.append(j)
            before.append(earlier)
            prev_t.append(t0)
            interp.append(between)
            lo.append(k0)
            hi.append(k1)
            sts.append(st)
            segs.append(st.segment)
            st.t = t
            if k1 >= k0:
                st.last_k = k1
            here[drone] = i
        if not acc:
            return Samples([], np.zeros(0, int), np.zeros(0, np.int64),
                           np.zeros((0, len(INTERP)))), bad
        fixed, sign = self._sign_continuous(chans, q, acc, prev, before)
        # each accepted row's previous row: values and time
        v0 = np.array([fixed[j] if j >= 0 else (e.v if e is not None else fixed[i])
                       for i, j, e in zip(acc, prev, before, strict=True)])
        rows = np.array(acc)
        t1 = batch.values[rows, COL["time"]]
        v1 = fixed[rows]
        is_between = np.array(interp, dtype=bool)
        # a first fix or the row after a gap: its own values (slope zero, ends exact)
        t0 = np.where(is_between, np.array(prev_t), t1 - 1.0)
        v0 = np.where(is_between[:, None], v0, v1)
        counts = np.maximum(np.array(hi) - np.array(lo) + 1, 0)
        which = np.repeat(np.arange(len(acc)), counts)
        k = np.repeat(np.array(lo, dtype=np.int64), counts) + (
            np.arange(len(which)) - np.repeat(np.cumsum(counts) - counts, counts))
        values = interpolate(k / hz, t0[which], v0[which], t1[which], v1[which])
        for drone, i in here.items():
            st = self.drones[drone]
            st.v, st.q_raw, st.sign = fixed[i].copy(), q[i].copy(), sign[i]
        return Samples([sts[j] for j in which.tolist()], np.array(segs)[which], k, values), bad

    def _sign_continuous(self, chans: np.ndarray, q: np.ndarray, acc: list[int],
                         prev: list[int], before: list[DroneState | None],
                         ) -> tuple[np.ndarray, list[float]]:
        """The channels with each drone's quaternions flipped into one hemisphere, row after
        row, as `prepare.sign_continuous` does over a flight: a logged quaternion whose dot
        product with the previous logged one is negative flips the sign from there on."""
        prev_q = np.array([q[j] if j >= 0 else (e.q_raw if e is not None else q[i])
                           for i, j, e in zip(acc, prev, before, strict=True)])
        flips = (np.einsum("ij,ij->i", q[acc], prev_q) < 0).tolist()
        sign = [1.0] * len(q)
        for i, j, e, flip in zip(acc, prev, before, flips, strict=True):
            base = sign[j] if j >= 0 else (e.sign if e is not None else 1.0)
            sign[i] = -base if flip else base
        fixed = chans.copy()
        fixed[:, _QI] *= np.array(sign)[:, None]
        return fixed, sign

    # features, as prepare_flight computes them

    def _columns(self, samples: Samples, slots: np.ndarray) -> dict[str, np.ndarray]:
        s = samples.values
        cols = {name: s[:, i] for i, name in enumerate(INTERP)}
        q = s[:, _QI].copy()
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        cols.update(dict(zip(QUAT, q.T, strict=True)))
        wind = np.arctan2(cols["wind_sin"], cols["wind_cos"])
        cols["wind_angle"] = np.rad2deg(wind) % 360.0
        cols["wind_angle_sin"], cols["wind_angle_cos"] = np.sin(wind), np.cos(wind)
        origin = self.buffers.origin[slots]
        e, n, u = pymap3d.geodetic2enu(cols["lat"], cols["lon"], cols["alt"], origin[:, 0],
                                       origin[:, 1], origin[:, 2])
        cols["e"], cols["n"], cols["u"], cols["height"] = e, n, u, u
        vel = rotate_body_to_enu(q, np.column_stack([cols[c] for c in BODY_VEL]))
        cols["ve"], cols["vn"], cols["vu"] = vel.T
        cols["yaw"] = self._unwrapped_yaw(samples, Rotation.from_quat(q).as_euler("ZYX")[:, 0])
        cols["yaw_sin"], cols["yaw_cos"] = np.sin(cols["yaw"]), np.cos(cols["yaw"])
        return cols

    @staticmethod
    def _unwrapped_yaw(samples: Samples, raw: np.ndarray) -> np.ndarray:
        """Yaw unwrapped within each drone's segment, as yaw_enu does over a whole segment."""
        out = raw.copy()
        for i, (st, seg, r) in enumerate(zip(samples.states, samples.segment.tolist(),
                                             raw.tolist(), strict=True)):
            if seg != st.yaw_segment:
                st.yaw_segment, fix = seg, 0.0
            else:
                fix = unwrap_step(st.yaw_raw, r, st.yaw_fix)
            st.yaw_raw, st.yaw_fix = r, fix
            if fix:
                out[i] = r + fix
        return out

    def push(self, rows: RowBatch | Sequence[Row]) -> tuple[list[dict[str, Any]],
                                                            list[tuple[int, str]]]:
        """Records for every step whose window filled, and (line, reason) of rows skipped."""
        batch = rows if isinstance(rows, RowBatch) else RowBatch.of(rows)
        samples, bad = self._resample(batch)
        if not len(samples):
            return [], bad
        windows = self._windows(samples)
        return (self._predict(windows) if len(windows) else []), bad

    def _windows(self, samples: Samples) -> Windows:
        """Write the samples into the buffers and gather the windows that are full."""
        n = len(samples)
        slots = np.fromiter((st.slot for st in samples.states), np.int64, n)
        cols = self._columns(samples, slots)
        scaled = scale_steps(
            np.column_stack([cols[f] for f in self.step_names]).astype(np.float32), self.scaling)
        pos = np.column_stack([cols["e"], cols["n"], cols["u"]])
        # per sample: its step in the drone's window run, and the how-manieth of the drone here
        p, occ, seen = np.empty(n, np.int64), np.empty(n, np.int64), {}
        for i, (st, seg) in enumerate(zip(samples.states, samples.segment.tolist(),
                                          strict=True)):
            if seg != st.buf_segment:  # a gap: the window starts again
                st.buf_segment, st.seg_steps = seg, 0
            p[i], occ[i] = st.seg_steps, seen.get(st.slot, 0)
            st.seg_steps += 1
            seen[st.slot] = occ[i] + 1
        full = p >= self.ws - 1
        which = np.flatnonzero(full)
        w_steps = np.empty((len(which), self.ws, len(self.step_names)), np.float32)
        w_pos = np.empty((len(which), self.ws, 3))
        w_index = np.cumsum(full) - 1
        # a drone's second step in this push must not overwrite its first window before it
        # is gathered: write and gather one step per drone at a time
        for r in range(int(occ.max()) + 1):
            m = occ == r
            self.buffers.write(slots[m], p[m], scaled[m], pos[m])
            got = np.flatnonzero(m & full)
            w_steps[w_index[got]], w_pos[w_index[got]] = self.buffers.windows(slots[got], p[got])
        k = samples.k[which]
        return Windows(
            drones=[samples.states[i].drone for i in which.tolist()], slots=slots[which],
            occurrence=occ[which], k=k, t=k / self.hz, steps=w_steps, pos=w_pos,
            vel=np.column_stack([cols["ve"], cols["vn"], cols["vu"]])[which].astype(np.float32),
            geo=np.column_stack([cols["lat"], cols["lon"], cols["alt"]])[which])

    # prediction

    def _inputs(self, w: Windows) -> np.ndarray:
        """(B, WS, F) model inputs: `windows.gather_inputs`'s arithmetic, written into place
        rather than stacked column by column (a third of the time for a fleet)."""
        x = np.empty((len(w), self.ws, len(self.scaling.features)), np.float32)
        x[..., self._step_at] = w.steps
        rel = (w.pos - w.pos[:, -1:, :]) / np.asarray(self.scaling.rel_scale)
        x[..., self._rel_at] = rel[..., self._rel_axes]
        return x

    def _predict(self, w: Windows) -> list[dict[str, Any]]:
        b = len(w)
        x = self._inputs(w)
        out = np.asarray(self.model.run(x))
        probs = out[:, :len(STATES)]
        traj = out[:, len(STATES):].reshape(b, self.hs, 3).astype(np.float64)
        last = {"pos": w.pos[:, -1], "vel": w.vel}
        disp = to_displacement(traj, last, np.arange(b), self.hz, self.meta.target)
        at = last["pos"][:, None, :] + disp[:, self.h_idx, :]           # (B, H, 3) ENU
        origin = self.buffers.origin[w.slots][:, None, :]
        lat, lon, alt = pymap3d.enu2geodetic(at[..., 0], at[..., 1], at[..., 2], origin[..., 0],
                                             origin[..., 1], origin[..., 2])
        # a drone's later steps in this push are scored against predictions made in it: one
        # step per drone at a time, in order
        errors = np.empty((b, len(self.horizons)))
        for r in range(int(w.occurrence.max()) + 1):
            m = w.occurrence == r
            errors[m] = self.buffers.score(w.slots[m], w.k[m], last["pos"][m])
            self.buffers.expect(w.slots[m], w.k[m], at[m])
        return self._records(w, probs, lat, lon, alt, errors)

    def _records(self, w: Windows, probs: np.ndarray, lat: np.ndarray, lon: np.ndarray,
                 alt: np.ndarray, errors: np.ndarray) -> list[dict[str, Any]]:
        """The JSON-ready records; rounded as arrays (k / 10^d prints as the short decimal)."""
        t, geo = w.t, w.geo
        in_s = [h for h, _ in self.horizons]
        names = [f"{h:g}s" for h in in_s]
        cols = {"t": np.round(t, 6), "lat": np.round(geo[:, 0], 8),
                "lon": np.round(geo[:, 1], 8), "alt": np.round(geo[:, 2], 3),
                "p": np.round(probs.astype(np.float64), 4), "on": probs >= self.meta.threshold,
                "pt": np.round(t[:, None] + np.array(in_s)[None, :], 6),
                "plat": np.round(lat, 8), "plon": np.round(lon, 8), "palt": np.round(alt, 3),
                "err": np.round(errors, 3)}
        c = {k: v.tolist() for k, v in cols.items()}
        out = []
        for i, drone in enumerate(w.drones):
            rec: dict[str, Any] = {
                "drone": drone, "t": c["t"][i], "lat": c["lat"][i], "lon": c["lon"][i],
                "alt": c["alt"][i], "states": dict(zip(STATES, c["p"][i], strict=True)),
                "on": [s for s, on in zip(STATES, c["on"][i], strict=True) if on],
                "pred": [{"in_s": h, "t": c["pt"][i][j], "lat": c["plat"][i][j],
                          "lon": c["plon"][i][j], "alt": c["palt"][i][j]}
                         for j, h in enumerate(in_s)],
                "error_m": {n: None if e != e else e  # NaN: nothing was predicted for now
                            for n, e in zip(names, c["err"][i], strict=True)},
            }
            first = float(errors[i, 0]) if errors.shape[1] else math.nan
            if self.alert_m is not None and first > self.alert_m:  # False for NaN
                rec["alert"] = {"error_m": c["err"][i][0], "threshold_m": self.alert_m,
                                "in_s": in_s[0],
                                "message": f"{first:.1f} m from where it was predicted "
                                           f"{in_s[0]:g} s earlier"}
            out.append(rec)
        return out


# I/O


def line_batches(stream: IO[bytes], size: int = 1 << 16) -> Iterator[list[str]]:
    """Complete lines as they arrive: one read1 returns what is there, so a burst is one batch."""
    rest = b""
    while chunk := stream.read1(size):
        *lines, rest = (rest + chunk).split(b"\n")
        if lines:
            yield [ln.decode("utf-8", "replace").rstrip("\r") for ln in lines]
    if rest.strip():
        yield [rest.decode("utf-8", "replace").rstrip("\r")]


class Pacer:
    """Rows handed on at their own pace: row time / speed after the first row (0: at once)."""

    def __init__(self, speed: float, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        self.speed, self.clock, self.sleep = speed, clock, sleep
        self._start: tuple[float, float] | None = None

    def groups(self, batch: RowBatch) -> Iterator[RowBatch]:
        """The batch at once (speed 0), or its rows of equal time each when they are due."""
        if self.speed <= 0:
            if len(batch):
                yield batch
            return
        t = batch.values[:, COL["time"]]
        cuts = [0, *(np.flatnonzero(t[1:] != t[:-1]) + 1).tolist(), len(t)]
        for a, b in itertools.pairwise(cuts):
            if self._start is None:
                self._start = (self.clock(), float(t[a]))
            due = self._start[0] + (float(t[a]) - self._start[1]) / self.speed
            if due > self.clock():
                self.sleep(due - self.clock())
            yield batch.part(a, b)


@dataclass
class StreamSummary:
    rows: int = 0
    bad: int = 0
    steps: int = 0
    alerts: int = 0
    drones: set[str] = field(default_factory=set)

    def line(self) -> str:
        return (f"monitor: {self.rows} row(s) from {len(self.drones)} drone(s), {self.steps} "
                f"step(s) written, {self.bad} bad row(s) skipped, {self.alerts} alert(s)")


def run_stream(stream: IO[bytes], out: IO[str], err: IO[str], monitor: Monitor, source: str,
               default_id: str = "0", id_column: str = "drone", speed: float = 0.0,
               pacer: Pacer | None = None) -> StreamSummary:
    """Rows of a CSV stream through the monitor, one JSON line per record on `out`."""
    summary, parser, line_no = StreamSummary(), None, 0
    pacer = pacer or Pacer(speed)
    for lines in line_batches(stream):
        fields, numbers = [], []
        for f in csv.reader(lines):
            line_no += 1
            if not f or not "".join(f).strip():
                continue
            if parser is None:
                parser = RowParser(f, source, id_column, default_id)
                continue
            fields.append(f)
            numbers.append(line_no)
        if parser is None or not fields:
            continue
        batch, bad = parser.parse_many(fields, numbers)
        summary.rows += len(batch)
        for group in pacer.groups(batch):
            records, skipped = monitor.push(group)
            bad += skipped
            _write(records, out, summary)
        # in line order, whichever check found them
        for line, why in sorted(bad):
            print(f"{source}: line {line}: {why}; skipped", file=err, flush=True)
        summary.bad += len(bad)
    if parser is None:
        raise DataError(source, "no header: expected a CSV header with the CMU per-flight "
                                "columns")
    summary.drones = set(monitor.drones)
    return summary


_JSON = json.JSONEncoder(separators=(",", ":"), check_circular=False)


def _write(records: Sequence[dict[str, Any]], out: IO[str], summary: StreamSummary) -> None:
    if not records:
        return
    out.write("".join(_JSON.encode(r) + "\n" for r in records))
    out.flush()
    summary.steps += len(records)
    summary.alerts += sum("alert" in r for r in records)


def monitor_main(source: str, model: str | None = None, backend: str = "auto",
                 speed: float | None = None, alert_m: float | None = None,
                 id_column: str = "drone", threads: int | None = 1, bf16: bool = False) -> int:
    """`mlfst monitor FLIGHT.csv | -`: JSON lines on stdout, bad rows and a summary on stderr."""
    predictor = load_predictor(model, backend, threads, bf16=bf16)
    monitor = Monitor(predictor, alert_m)
    # what is loaded by now (torch, mlflow, the model: ~500k objects) lives as long as the
    # process; frozen, the collector stops rescanning it while a fleet's records come and go
    gc.freeze()
    print(f"monitor: model {predictor.source} ({predictor.backend}), window "
          f"{predictor.meta.ws} steps at {predictor.meta.hz:g} Hz", file=sys.stderr, flush=True)
    try:
        if source == "-":
            summary = run_stream(sys.stdin.buffer, sys.stdout, sys.stderr, monitor, "<stdin>",
                                 "stdin", id_column, speed or 0.0)
        else:
            path = Path(source)
            if not path.exists():
                raise DataError(path, "file not found")
            with open(path, "rb") as f:
                summary = run_stream(f, sys.stdout, sys.stderr, monitor, str(path), path.stem,
                                     id_column, 1.0 if speed is None else speed)
    except BrokenPipeError:
        # the reader went away (e.g. `| head`): stop quietly
        sys.stderr.close()
        return 0
    print(summary.line(), file=sys.stderr)
    return 0
