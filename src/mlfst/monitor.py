"""`mlfst monitor`: live flight state and 3-s trajectory from streaming telemetry.

Pure core: `Monitor.push(rows)` takes raw CMU-format telemetry rows of any drones, in arrival
order, and returns one record per 10 Hz grid step whose input window is full (`push_lines`: the
same records as JSON lines). Per drone it does the offline preparation incrementally, with the
same arithmetic as `prepare.prepare_flight` and `kinematics.window_features`. Every drone's state is
a row of arrays (`FleetBuffers`), so a fleet's batch is handled in rounds of array operations:
every drone's first row of the batch, then every second, ... (the order-dependent steps are
per drone, never across drones):

- a rolling resampler: each raw row emits the grid steps since the previous one, interpolated
  between the two rows as np.interp does; a gap over data.max_gap_s starts a new segment and
  empties the drone's window (nothing is interpolated across it);
- ENU with the origin at the drone's first fix, body velocity rotated to ENU with the
  sign-continuous, renormalised quaternion, yaw unwrapped within the segment;
- the windows of every drone that advanced become the model's features
  (`kinematics.window_features`, the windows stage's own function), are scaled with the
  checkpoint's scaler and run in one forward pass; predictions go back to latitude, longitude
  and altitude, and each is scored against where the drone is when its time comes (1, 2, 3 s
  later).

Thin I/O: `run_stream` (`StreamRun`) reads CSV (a flight file or stdin with a drone id column),
paces a replay, reports bad rows on stderr and writes JSON lines.
"""

from __future__ import annotations

import csv
import gc
import itertools
import json
import math
import operator
import re
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import IO, Any, NamedTuple

import numpy as np
import orjson
import pymap3d
from scipy.spatial.transform import Rotation

from mlfst import STATES
from mlfst.export import META_FILE, ModelMeta, in_eval_mode, sidecar_path
from mlfst.kinematics import window_features
from mlfst.prepare import BODY_VEL, LINEAR_CHANNELS, QUAT, rotate_body_to_enu
from mlfst.schema import FLIGHT_COLUMNS, DataError
from mlfst.windows import scale_inputs, to_displacement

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
        from mlfst.model import load_model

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
        self._take = operator.itemgetter(*self._idx)  # a row's numbers, picked in C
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
            values = np.array([self._take(f) if len(f) == width else _NAN_FIELDS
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


    def parse_plain(self, lines: Sequence[str], first_line: int) -> RowBatch | None:
        """Lines that are all good rows of plain fields (no quotes), read by numpy's C parser
        in one call; None when any line needs the care of `parse_many` (a quote, a blank
        line, a field count, a field that is not a number, a value that fails the checks),
        which then reads the whole batch. Numbers are parsed as float() parses them."""
        text = "\n".join(lines)
        if not lines or '"' in text or "\r" in text or "\x00" in text:
            return None
        if {line.count(",") for line in lines} != {len(self.names) - 1}:
            return None
        try:
            values = np.loadtxt(lines, delimiter=",", usecols=self._idx, dtype=np.float64,
                                comments=None, ndmin=2)
        except ValueError:
            return None
        if self._id is None:
            drones = [self.default_id] * len(lines)
        else:
            drones = [line.split(",", self._id + 1)[self._id].strip() for line in lines]
        if not all(drones) or not valid_rows(values).all():
            return None
        return RowBatch(drones, values, list(range(first_line, first_line + len(lines))))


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


def round6(x: np.ndarray) -> np.ndarray:
    """`round(x, 6)` elementwise: np.round where the two agree, round() where x * 1e6 lies
    within rounding error of a half-way point (the only place where they can differ)."""
    y = x * 1e6
    out = np.rint(y) / 1e6
    near = np.abs(y - np.floor(y) - 0.5) <= 4 * np.spacing(np.abs(y))
    for i in np.flatnonzero(near).tolist():
        out[i] = round(float(x[i]), 6)
    return out


def grid_ranges(t0: np.ndarray, t1: np.ndarray, hz: float) -> tuple[np.ndarray, np.ndarray]:
    """First and last k of `uniform_grid(t0, t1, hz)` (the times k / hz), same rounding, for
    arrays of intervals."""
    return (np.ceil(round6(t0 * hz)).astype(np.int64),
            np.floor(round6(t1 * hz)).astype(np.int64))


def interpolate(g: np.ndarray, t0: np.ndarray, v0: np.ndarray, t1: np.ndarray,
                v1: np.ndarray) -> np.ndarray:
    """(S, C): sample s between rows (t0[s], v0[s]) and (t1[s], v1[s]), as np.interp does it:
    its formula, and the end values exactly at and beyond the ends."""
    slope = (v1 - v0) / (t1 - t0)[:, None]
    out = slope * (g - t0)[:, None] + v0
    out = np.where((g >= t1)[:, None], v1, out)
    return np.where((g <= t0)[:, None], v0, out)


def unwrap_steps(prev_raw: np.ndarray, raw: np.ndarray, correction: np.ndarray) -> np.ndarray:
    """np.unwrap one sample on, for many chains at once: the running corrections to add."""
    dd = raw - prev_raw
    ddmod = np.mod(dd + math.pi, 2 * math.pi) - math.pi
    ddmod = np.where((ddmod == -math.pi) & (dd > 0), math.pi, ddmod)
    return np.where(np.abs(dd) < math.pi, correction, correction + ddmod - dd)


def occurrence(keys: np.ndarray) -> np.ndarray:
    """(N,): for each entry, how many earlier entries have the same key (0 for the first)."""
    n = len(keys)
    if n < 2:
        return np.zeros(n, np.int64)
    order = np.argsort(keys, kind="stable")
    sorted_keys = keys[order]
    starts = np.r_[True, sorted_keys[1:] != sorted_keys[:-1]]
    first = np.maximum.accumulate(np.where(starts, np.arange(n), 0))
    out = np.empty(n, np.int64)
    out[order] = np.arange(n) - first
    return out


def rounds(occ: np.ndarray) -> list[np.ndarray]:
    """Indices by `occurrence`: the first entry of every key, then the second, ...; each round
    ascending and without a repeated key, so a round can be handled as one array operation."""
    if not occ.any():  # the usual case: every key once
        return [np.arange(len(occ))] if len(occ) else []
    order = np.argsort(occ, kind="stable")
    return np.split(order, np.cumsum(np.bincount(occ))[:-1])


def as_index(positions: Sequence[int]) -> slice | list[int]:
    """A slice where the positions are a contiguous run (indexing with it is a view, not a
    gather), else the positions."""
    p = list(positions)
    if p and p == list(range(p[0], p[-1] + 1)):
        return slice(p[0], p[-1] + 1)
    return p


class FleetBuffers:
    """Every drone's last WS steps, its predictions awaiting their time and its resampler
    state, as arrays (a slot per drone).

    Steps go into a mirrored ring of 2*WS per drone (written at j and j + WS), so the last WS
    steps are always one contiguous slice and a batch of windows is one fancy index. Pending
    predictions: per drone and horizon, a ring indexed by target step. Arrays rather than Python
    objects, so a whole fleet advances in a few array operations and costs the garbage
    collector nothing.
    """

    def __init__(self, ws: int, n_step: int, horizon_steps: Sequence[int],
                 n_chan: int = len(INTERP)) -> None:
        self.ws, self.n_step, self.n_chan = ws, n_step, n_chan
        self.h = np.asarray(horizon_steps, dtype=np.int64)
        self.ring = int(self.h.max(initial=0)) + 1
        self.n = 0
        self.steps: np.ndarray     # (drones, 2 WS, F) scaled steps, mirrored ring
        self.pos: np.ndarray       # (drones, 2 WS, 3) ENU, likewise
        self.origin: np.ndarray    # (drones, 3) first fix: lat, lon, alt
        self.pend_k: np.ndarray    # (drones, H, ring) target step of a pending prediction
        self.pend_pos: np.ndarray  # (drones, H, ring, 3) its ENU position
        # the resampler, per drone: its last accepted row (time, channels with the quaternion
        # sign-continuous, the quaternion as logged and the sign the chain gave it), the last
        # grid step emitted, its segment; where its window run and yaw unwrapping stand
        self.t: np.ndarray
        self.v: np.ndarray
        self.q_raw: np.ndarray
        self.sign: np.ndarray
        self.last_k: np.ndarray
        self.segment: np.ndarray
        self.buf_segment: np.ndarray
        self.seg_steps: np.ndarray
        self.yaw_segment: np.ndarray
        self.yaw_raw: np.ndarray
        self.yaw_fix: np.ndarray
        self._grow(16)

    def _grow(self, cap: int) -> None:
        """Room for `cap` drones, keeping what is there."""
        f64, i64 = np.float64, np.int64
        # a new drone: no row yet (time -inf, so its first row starts segment 0)
        layout = {"steps": ((2 * self.ws, self.n_step), np.float32, 0.0),
                  "pos": ((2 * self.ws, 3), f64, 0.0), "origin": ((3,), f64, 0.0),
                  "pend_k": ((len(self.h), self.ring), i64, -1),
                  "pend_pos": ((len(self.h), self.ring, 3), f64, 0.0),
                  "t": ((), f64, -np.inf), "v": ((self.n_chan,), f64, 0.0),
                  "q_raw": ((4,), f64, 0.0), "sign": ((), f64, 1.0),
                  "last_k": ((), i64, -(1 << 62)), "segment": ((), i64, -1),
                  "buf_segment": ((), i64, -1), "seg_steps": ((), i64, 0),
                  "yaw_segment": ((), i64, -1), "yaw_raw": ((), f64, 0.0),
                  "yaw_fix": ((), f64, 0.0)}
        for name, (shape, dtype, fill) in layout.items():
            new = np.full((cap, *shape), fill, dtype=dtype)
            old = getattr(self, name, None)
            if old is not None:
                new[:len(old)] = old
            setattr(self, name, new)

    def add(self, origin: Sequence[float], q_raw: Sequence[float] | None = None) -> int:
        """A new drone's slot; its first fix is its ENU origin, its first quaternion (as
        logged) where its sign chain starts."""
        if self.n == len(self.steps):
            self._grow(2 * self.n)
        slot, self.n = self.n, self.n + 1
        self.origin[slot] = origin
        if q_raw is not None:
            self.q_raw[slot] = q_raw
        return slot

    def write(self, slots: np.ndarray, p: np.ndarray, steps: np.ndarray, pos: np.ndarray) -> None:
        """The p-th step of each drone's current window run (one step per drone)."""
        j = p % self.ws
        self.steps[slots, j] = self.steps[slots, j + self.ws] = steps
        self.pos[slots, j] = self.pos[slots, j + self.ws] = pos

    def windows(self, slots: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B, WS, F) scaled steps and (B, WS, 3) ENU of the windows ending at step p."""
        # rows of the buffers flattened to (drones * 2 WS, ...): np.take gathers them faster
        # than a two-array fancy index
        idx = (slots * 2 * self.ws + (p + 1) % self.ws)[:, None] + np.arange(self.ws)[None, :]
        return (np.take(self.steps.reshape(-1, self.n_step), idx, axis=0),
                np.take(self.pos.reshape(-1, 3), idx, axis=0))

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
class Accepted:
    """The rows one push accepts, in arrival order, with the interval each interpolates over."""

    rows: np.ndarray         # (A,) index in the batch
    slots: np.ndarray
    segment: np.ndarray      # the drone's segment after the row
    k0: np.ndarray           # the grid steps the row emits: k0..k1 (none when k1 < k0)
    k1: np.ndarray
    t0: np.ndarray           # the previous row (time, channels); for a first fix or the row
    v0: np.ndarray           # after a gap, the row itself one second earlier (slope zero)
    t1: np.ndarray
    v1: np.ndarray

    @classmethod
    def joined(cls, parts: Sequence[Accepted]) -> Accepted:
        """The rounds' rows back in arrival order."""
        if len(parts) == 1:
            return parts[0]
        names = [f.name for f in fields(cls)]
        cat = {f: np.concatenate([getattr(p, f) for p in parts]) for f in names}
        order = np.argsort(cat["rows"], kind="stable")
        return cls(**{f: v[order] for f, v in cat.items()})


@dataclass
class Samples:
    """The grid steps that one push's rows emit, in arrival order."""

    slots: np.ndarray        # (S,) the drone's slot
    segment: np.ndarray      # (S,) the drone's segment when the step was emitted
    k: np.ndarray            # (S,) grid index: the step's time is k / hz
    values: np.ndarray       # (S, len(INTERP)) interpolated channels

    def __len__(self) -> int:
        return len(self.k)


@dataclass
class Windows:
    """The full windows of one push, in step order, with what their records need."""

    slots: np.ndarray
    occurrence: np.ndarray   # 0 for a drone's first step in the push, 1 for its second, ...
    k: np.ndarray            # grid step index (t * hz)
    t: np.ndarray
    x: np.ndarray            # (B, WS, C) the windows' channels, unscaled
    pos: np.ndarray          # (B, WS, 3) ENU
    vel: np.ndarray          # (B, 3) ENU velocity at t, float32 as in the step arrays
    yaw: np.ndarray          # (B,) yaw at t, the heading frame's angle
    geo: np.ndarray          # (B, 3) lat, lon, alt at t

    def __len__(self) -> int:
        return len(self.k)


@dataclass
class Steps:
    """One push's records as arrays, before they become dicts or JSON lines."""

    slots: np.ndarray        # (B,) the drone of each
    t: np.ndarray            # (B,)
    geo: np.ndarray          # (B, 3) latitude, longitude, altitude at t
    probs: np.ndarray        # (B, 5) state probabilities
    pred: np.ndarray         # (B, H, 3) latitude, longitude, altitude predicted ahead
    errors: np.ndarray       # (B, H) metres from what was predicted for t (NaN: nothing was)

    def __len__(self) -> int:
        return len(self.t)

    @classmethod
    def empty(cls, n_horizons: int) -> Steps:
        return cls(np.zeros(0, np.int64), np.zeros(0), np.zeros((0, 3)),
                   np.zeros((0, len(STATES))), np.zeros((0, n_horizons, 3)),
                   np.zeros((0, n_horizons)))


_JSON = json.JSONEncoder(separators=(",", ":"), check_circular=False)
_HOLE = re.compile(r'"@(\w+)@"')


class RecordFormat:
    """What a step's record holds, as a dict (`Monitor.push`) and as a JSON line (the stream).

    The line is the dict's JSON without building the dict: a template made once by encoding a
    record of placeholders, filled with the numbers that orjson formats for the whole batch in
    one call: the shortest decimal that reads back as the same float, as json's (though spelled
    0.00001 where json writes 1e-05), and NaN as null.
    """

    def __init__(self, horizons_s: Sequence[float], threshold: float,
                 alert_m: float | None) -> None:
        self.in_s, self.threshold, self.alert_m = list(horizons_s), threshold, alert_m
        self.names = [f"{h:g}s" for h in self.in_s]
        h = range(len(self.in_s))
        # the numbers of a line, in the order of `_numbers`
        self.numeric = ["t", "lat", "lon", "alt", *(f"p{i}" for i in range(len(STATES))),
                        *(f"{c}{j}" for c in ("pt", "plat", "plon", "palt") for j in h),
                        *(f"err{j}" for j in h)]
        holes = self.record(
            "@drone@", "@t@", "@lat@", "@lon@", "@alt@", [f"@p{i}@" for i in range(len(STATES))],
            "@on@", [[f"@{c}{j}@" for c in ("pt", "plat", "plon", "palt")] for j in h],
            [f"@err{j}@" for j in h])
        text = _JSON.encode(holes).replace("%", "%%")
        self._order = _HOLE.findall(text)
        self._template = _HOLE.sub("%s", text).encode()
        self._on = [_JSON.encode([s for b, s in enumerate(STATES) if mask >> b & 1]).encode()
                    for mask in range(1 << len(STATES))]
        self._bits = 1 << np.arange(len(STATES))

    def record(self, drone: str, t: float, lat: float, lon: float, alt: float,
               probs: Sequence[Any], on: Any, pred: Sequence[Sequence[Any]],
               errors: Sequence[Any]) -> dict[str, Any]:
        """The layout of a record (pred: time, latitude, longitude, altitude per horizon)."""
        return {
            "drone": drone, "t": t, "lat": lat, "lon": lon, "alt": alt,
            "states": dict(zip(STATES, probs, strict=True)), "on": on,
            "pred": [{"in_s": h, "t": p[0], "lat": p[1], "lon": p[2], "alt": p[3]}
                     for h, p in zip(self.in_s, pred, strict=True)],
            "error_m": dict(zip(self.names, errors, strict=True)),
        }

    def alert(self, error_m: float, first: float) -> dict[str, Any]:
        """The `alert` of a record whose 1-s error (rounded; unrounded) is over the threshold."""
        return {"error_m": error_m, "threshold_m": self.alert_m, "in_s": self.in_s[0],
                "message": f"{first:.1f} m from where it was predicted {self.in_s[0]:g} s "
                           "earlier"}

    def alerting(self, s: Steps) -> np.ndarray:
        """(B,) bool: the steps that carry an alert."""
        if self.alert_m is None or not self.in_s:
            return np.zeros(len(s), bool)
        with np.errstate(invalid="ignore"):
            return s.errors[:, 0] > self.alert_m  # False for NaN

    def _numbers(self, s: Steps) -> np.ndarray:
        """(B, len(numeric)) float64: the rounded numbers (k / 10^d prints as the decimal)."""
        pt = s.t[:, None] + np.array(self.in_s, dtype=np.float64)[None, :]
        return np.column_stack([
            np.round(s.t, 6), np.round(s.geo[:, :2], 8), np.round(s.geo[:, 2], 3),
            np.round(s.probs.astype(np.float64), 4), np.round(pt, 6),
            np.round(s.pred[..., 0], 8), np.round(s.pred[..., 1], 8),
            np.round(s.pred[..., 2], 3), np.round(s.errors, 3)])

    def dicts(self, s: Steps, drones: Sequence[str]) -> list[dict[str, Any]]:
        """The records as dicts, NaN errors as None."""
        nums = self._numbers(s).tolist()
        on = (s.probs >= self.threshold).tolist()
        n_p, h = len(STATES), len(self.in_s)
        alerts = self.alerting(s)
        out = []
        for i, (drone, row, bits) in enumerate(zip(drones, nums, on, strict=True)):
            err = [None if e != e else e for e in row[4 + n_p + 4 * h:]]
            rec = self.record(drone, *row[:4], row[4:4 + n_p],
                              [name for name, b in zip(STATES, bits, strict=True) if b],
                              [row[4 + n_p + j::h][:4] for j in range(h)], err)
            if alerts[i]:
                rec["alert"] = self.alert(err[0], float(s.errors[i, 0]))
            out.append(rec)
        return out

    def lines(self, s: Steps, drones_json: Sequence[bytes]) -> bytes:
        """The records as JSON lines (each the dict's JSON), one per step."""
        if not len(s):
            return b""
        b = len(s)
        nums = self._numbers(s)
        # one orjson call formats every number; no number holds a comma
        tokens = orjson.dumps(np.ascontiguousarray(nums.T.ravel()),
                              option=orjson.OPT_SERIALIZE_NUMPY)[1:-1].split(b",")
        cols = {name: tokens[c * b:(c + 1) * b] for c, name in enumerate(self.numeric)}
        cols["drone"] = list(drones_json)
        mask = ((s.probs >= self.threshold) * self._bits).sum(axis=1).tolist()
        cols["on"] = [self._on[m] for m in mask]
        rows = zip(*(cols[n] for n in self._order), strict=True)
        lines = list(map(self._template.__mod__, rows))
        for i in np.flatnonzero(self.alerting(s)).tolist():
            alert = self.alert(float(nums[i, -len(self.in_s)]), float(s.errors[i, 0]))
            lines[i] = lines[i][:-1] + b',"alert":' + orjson.dumps(alert) + b"}"
        lines.append(b"")
        return b"\n".join(lines)


class Monitor:
    """Per-drone streaming preparation and batched prediction; see the module docstring."""

    def __init__(self, model: Predictor, alert_m: float | None = None) -> None:
        meta = model.meta
        self.model, self.meta, self.alert_m = model, meta, alert_m
        self.ws, self.hs, self.hz = meta.ws, meta.hs, meta.hz
        self.scaling = meta.scaling
        self.channels = list(self.scaling.channels)
        unknown = [c for c in self.channels if c not in STREAMABLE]
        if unknown:
            raise ValueError(f"feature channel(s) {unknown} cannot be computed from live "
                             f"telemetry; the monitor computes {sorted(STREAMABLE)}")
        data = meta.config["data"]
        self.max_gap_s = float(data["max_gap_s"])
        horizons = meta.config.get("evaluate", {}).get("horizons_s", [1, 2, 3])
        # (seconds ahead, as an int when whole; steps ahead), those the model predicts
        self.horizons = [(int(h) if float(h).is_integer() else float(h), int(round(h * self.hz)))
                         for h in horizons if 1 <= int(round(h * self.hz)) <= self.hs]
        self.h_idx = np.array([s - 1 for _, s in self.horizons], dtype=int)
        self.format = RecordFormat([h for h, _ in self.horizons], meta.threshold, alert_m)
        self.drones: dict[str, int] = {}    # drone id -> slot
        self.names: list[str] = []          # slot -> drone id
        self._ids: list[bytes] = []         # slot -> drone id as JSON (ASCII)
        # the buffers hold each step's channels, unscaled, as the windows stage stores them; the
        # features, which depend on the window's last step, are computed per window
        self.buffers = FleetBuffers(self.ws, len(self.channels), [s for _, s in self.horizons])

    # the public steps

    def push(self, rows: RowBatch | Sequence[Row]) -> tuple[list[dict[str, Any]],
                                                            list[tuple[int, str]]]:
        """Records for every step whose window filled, and (line, reason) of rows skipped."""
        steps, bad = self.advance(rows)
        return self.format.dicts(steps, [self.names[i] for i in steps.slots.tolist()]), bad

    def push_lines(self, rows: RowBatch | Sequence[Row]) -> tuple[bytes, Steps,
                                                                  list[tuple[int, str]]]:
        """As `push`, the records as JSON lines (and as arrays, for counting)."""
        steps, bad = self.advance(rows)
        ids = self._ids
        return self.format.lines(steps, [ids[i] for i in steps.slots.tolist()]), steps, bad

    def advance(self, rows: RowBatch | Sequence[Row]) -> tuple[Steps, list[tuple[int, str]]]:
        """The rows through resampling, the buffers and the model: the steps as arrays."""
        batch = rows if isinstance(rows, RowBatch) else RowBatch.of(rows)
        samples, bad = self._resample(batch)
        windows = self._windows(samples) if len(samples) else None
        if windows is None or not len(windows):
            return Steps.empty(len(self.horizons)), bad
        return self._predict(windows), bad

    # resampling

    def _slots(self, drones: Sequence[str], chans: np.ndarray) -> np.ndarray:
        """Each row's drone slot; a drone seen for the first time gets one at its first row."""
        get = self.drones.get
        slots = [get(d, -1) for d in drones]
        if -1 in slots:
            for i, d in enumerate(drones):
                if slots[i] < 0:
                    slots[i] = self.drones[d] if d in self.drones else self._add(d, chans[i])
        return np.array(slots, dtype=np.int64)

    def _add(self, drone: str, chans: np.ndarray) -> int:
        # the ENU origin is the drone's first fix; its sign chain starts at its first row
        slot = self.buffers.add(chans[:3], chans[_QI])
        self.drones[drone] = slot
        self.names.append(drone)
        self._ids.append(_JSON.encode(drone).encode())
        return slot

    def _resample(self, batch: RowBatch) -> tuple[Samples, list[tuple[int, str]]]:
        """The grid steps the rows emit, per drone, as prepare_flight lays them.

        The order-dependent part (times, gaps, grid indices, the quaternion's sign chain) runs
        in rounds: every drone's first row in the batch at once, then every second, ...; the
        interpolation of every step at once.
        """
        chans = interp_channels(batch.values)
        slots = self._slots(batch.drones, chans)
        times = batch.values[:, COL["time"]]
        parts, late = [], []
        for rows in rounds(occurrence(slots)):
            part, skipped = self._accept(rows, slots[rows], times[rows], chans[rows])
            parts.append(part)
            late += skipped
        bad = [(batch.lines[i], f"time {t} is not after drone {batch.drones[i]}'s previous row "
                                f"({prev})") for i, t, prev in sorted(late)]
        if not parts:
            return Samples(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64),
                           np.zeros((0, len(INTERP)))), bad
        a = Accepted.joined(parts)
        counts = np.maximum(a.k1 - a.k0 + 1, 0)
        which = np.repeat(np.arange(len(a.rows)), counts)
        k = np.repeat(a.k0, counts) + (np.arange(len(which))
                                       - np.repeat(np.cumsum(counts) - counts, counts))
        values = interpolate(k / self.hz, a.t0[which], a.v0[which], a.t1[which], a.v1[which])
        return Samples(a.slots[which], a.segment[which], k, values), bad

    def _accept(self, rows: np.ndarray, slots: np.ndarray, t: np.ndarray, chans: np.ndarray,
                ) -> tuple[Accepted, list[tuple[int, float, float]]]:
        """One round (no drone twice): the rows whose time is after their drone's last, the
        interval each interpolates over, and the drones' state moved on to them; (row, time,
        previous time) of those that are not."""
        b = self.buffers
        prev_t = b.t[slots]
        late = t <= prev_t
        skipped = list(zip(rows[late].tolist(), t[late].tolist(), prev_t[late].tolist(),
                           strict=True))
        if late.any():
            ok = ~late
            rows, slots, t, chans, prev_t = rows[ok], slots[ok], t[ok], chans[ok], prev_t[ok]
        # a first row (previous time -inf) or a gap: a new segment starts, nothing is
        # interpolated across it
        between = t - prev_t <= self.max_gap_s
        k0, k1 = grid_ranges(np.where(between, prev_t, t), t, self.hz)
        k0 = np.where(between, np.maximum(k0, b.last_k[slots] + 1), k0)
        b.segment[slots] += ~between
        # a logged quaternion whose dot product with the drone's previous logged one is
        # negative flips the sign from there on (`prepare.sign_continuous`)
        q = chans[:, _QI]
        flip = np.einsum("ij,ij->i", q, b.q_raw[slots]) < 0
        sign = np.where(flip, -b.sign[slots], b.sign[slots])
        fixed = chans.copy()
        fixed[:, _QI] *= sign[:, None]
        out = Accepted(rows, slots, b.segment[slots], k0, k1,
                       np.where(between, prev_t, t - 1.0),
                       np.where(between[:, None], b.v[slots], fixed), t, fixed)
        b.t[slots], b.v[slots], b.q_raw[slots], b.sign[slots] = t, fixed, q, sign
        b.last_k[slots] = np.where(k1 >= k0, k1, b.last_k[slots])
        return out, skipped

    # features, as prepare_flight computes them

    def _columns(self, samples: Samples, by_round: list[np.ndarray]) -> dict[str, np.ndarray]:
        s = samples.values
        cols = {name: s[:, i] for i, name in enumerate(INTERP)}
        q = s[:, _QI].copy()
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        cols.update(dict(zip(QUAT, q.T, strict=True)))
        wind = np.arctan2(cols["wind_sin"], cols["wind_cos"])
        cols["wind_angle"] = np.rad2deg(wind) % 360.0
        cols["wind_angle_sin"], cols["wind_angle_cos"] = np.sin(wind), np.cos(wind)
        origin = self.buffers.origin[samples.slots]
        e, n, u = pymap3d.geodetic2enu(cols["lat"], cols["lon"], cols["alt"], origin[:, 0],
                                       origin[:, 1], origin[:, 2])
        cols["e"], cols["n"], cols["u"], cols["height"] = e, n, u, u
        vel = rotate_body_to_enu(q, np.column_stack([cols[c] for c in BODY_VEL]))
        cols["ve"], cols["vn"], cols["vu"] = vel.T
        raw = Rotation.from_quat(q).as_euler("ZYX")[:, 0]
        cols["yaw"] = self._unwrapped_yaw(samples, by_round, raw)
        cols["yaw_sin"], cols["yaw_cos"] = np.sin(cols["yaw"]), np.cos(cols["yaw"])
        return cols

    def _unwrapped_yaw(self, samples: Samples, by_round: list[np.ndarray],
                       raw: np.ndarray) -> np.ndarray:
        """Yaw unwrapped within each drone's segment, as yaw_enu does over a whole segment."""
        b, out = self.buffers, raw.copy()
        for m in by_round:
            slots, seg, r = samples.slots[m], samples.segment[m], raw[m]
            fix = np.where(seg == b.yaw_segment[slots],
                           unwrap_steps(b.yaw_raw[slots], r, b.yaw_fix[slots]), 0.0)
            b.yaw_segment[slots], b.yaw_raw[slots], b.yaw_fix[slots] = seg, r, fix
            out[m] = np.where(fix != 0, r + fix, r)
        return out

    def _windows(self, samples: Samples) -> Windows:
        """Write the samples into the buffers and gather the windows that are full."""
        occ = occurrence(samples.slots)
        by_round = rounds(occ)
        cols = self._columns(samples, by_round)
        steps = np.column_stack([cols[c] for c in self.channels]).astype(np.float32)
        pos = np.column_stack([cols["e"], cols["n"], cols["u"]])
        b = self.buffers
        got, xs, ps = [], [], []
        # a drone's second step in this push must not overwrite its first window before it
        # is gathered: write and gather one step per drone at a time
        for m in by_round:
            slots, seg = samples.slots[m], samples.segment[m]
            fresh = seg != b.buf_segment[slots]   # a gap: the window starts again
            b.seg_steps[slots] = np.where(fresh, 0, b.seg_steps[slots])
            b.buf_segment[slots] = seg
            p = b.seg_steps[slots]
            b.seg_steps[slots] = p + 1
            b.write(slots, p, steps[m], pos[m])
            full = p >= self.ws - 1
            x, w_pos = b.windows(slots[full], p[full])
            got.append(m[full])
            xs.append(x)
            ps.append(w_pos)
        which = np.concatenate(got)
        x, w_pos = (xs[0], ps[0]) if len(xs) == 1 else (np.concatenate(xs), np.concatenate(ps))
        if len(xs) > 1:   # back in step order
            order = np.argsort(which, kind="stable")
            which, x, w_pos = which[order], x[order], w_pos[order]
        k = samples.k[which]
        return Windows(
            slots=samples.slots[which], occurrence=occ[which], k=k, t=k / self.hz, x=x,
            pos=w_pos,
            vel=np.column_stack([cols["ve"], cols["vn"], cols["vu"]])[which].astype(np.float32),
            yaw=cols["yaw"][which],
            geo=np.column_stack([cols["lat"], cols["lon"], cols["alt"]])[which])

    # prediction

    def _inputs(self, w: Windows) -> np.ndarray:
        """(B, WS, F) scaled model inputs: the windows stage's own arithmetic."""
        return scale_inputs(window_features(w.x, w.pos, self.channels, self.scaling.features),
                            self.scaling)

    def _predict(self, w: Windows) -> Steps:
        b = len(w)
        out = np.asarray(self.model.run(self._inputs(w)))
        probs = out[:, :len(STATES)]
        traj = out[:, len(STATES):].reshape(b, self.hs, 3).astype(np.float64)
        last = {"pos": w.pos[:, -1], "vel": w.vel, "yaw": w.yaw}
        disp = to_displacement(traj, last, np.arange(b), self.hz, self.meta.target,
                               self.scaling.frame)
        at = last["pos"][:, None, :] + disp[:, self.h_idx, :]           # (B, H, 3) ENU
        origin = self.buffers.origin[w.slots][:, None, :]
        lat, lon, alt = pymap3d.enu2geodetic(at[..., 0], at[..., 1], at[..., 2], origin[..., 0],
                                             origin[..., 1], origin[..., 2])
        # a drone's later steps in this push are scored against predictions made in it: one
        # step per drone at a time, in order
        errors = np.empty((b, len(self.horizons)))
        for m in rounds(w.occurrence):
            errors[m] = self.buffers.score(w.slots[m], w.k[m], last["pos"][m])
            self.buffers.expect(w.slots[m], w.k[m], at[m])
        return Steps(w.slots, w.t, w.geo, probs, np.stack([lat, lon, alt], axis=-1), errors)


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


class StreamRun:
    """One CSV stream through the monitor, fed the lines as they arrive (`feed`): the first
    non-blank line is the header; JSON lines go to `out`, bad rows to `err`."""

    def __init__(self, monitor: Monitor, out: IO[str], err: IO[str], source: str,
                 default_id: str = "0", id_column: str = "drone",
                 pacer: Pacer | None = None) -> None:
        self.monitor, self.out, self.err, self.source = monitor, out, err, source
        self.default_id, self.id_column = default_id, id_column
        self.pacer = pacer or Pacer(0.0)
        self.parser: RowParser | None = None
        self.line_no = 0
        self.summary = StreamSummary()

    def feed(self, lines: Sequence[str]) -> None:
        parsed = self._parse(lines)
        if parsed is None:
            return
        batch, bad = parsed
        self.summary.rows += len(batch)
        for group in self.pacer.groups(batch):
            text, steps, skipped = self.monitor.push_lines(group)
            bad += skipped
            self._write(text, steps)
        # in line order, whichever check found them
        for line, why in sorted(bad):
            print(f"{self.source}: line {line}: {why}; skipped", file=self.err, flush=True)
        self.summary.bad += len(bad)

    def _parse(self, lines: Sequence[str]) -> tuple[RowBatch, list[tuple[int, str]]] | None:
        """The rows among the lines and (line, reason) of those skipped; None before the
        header or when there are none."""
        if self.parser is not None:
            plain = self.parser.parse_plain(lines, self.line_no + 1)
            if plain is not None:   # the usual batch: every line a good row
                self.line_no += len(lines)
                return plain, []
        fields, numbers = [], []
        for f in csv.reader(lines):
            self.line_no += 1
            if not f or not "".join(f).strip():
                continue
            if self.parser is None:
                self.parser = RowParser(f, self.source, self.id_column, self.default_id)
                continue
            fields.append(f)
            numbers.append(self.line_no)
        if self.parser is None or not fields:
            return None
        return self.parser.parse_many(fields, numbers)

    def _write(self, text: bytes, steps: Steps) -> None:
        if not len(steps):
            return
        self.out.write(text.decode("ascii"))  # drone ids are JSON-escaped to ASCII
        self.out.flush()
        self.summary.steps += len(steps)
        self.summary.alerts += int(self.monitor.format.alerting(steps).sum())

    def finish(self) -> StreamSummary:
        if self.parser is None:
            raise DataError(self.source, "no header: expected a CSV header with the CMU "
                                         "per-flight columns")
        self.summary.drones = set(self.monitor.drones)
        return self.summary


def run_stream(stream: IO[bytes], out: IO[str], err: IO[str], monitor: Monitor, source: str,
               default_id: str = "0", id_column: str = "drone", speed: float = 0.0,
               pacer: Pacer | None = None) -> StreamSummary:
    """Rows of a CSV stream through the monitor, one JSON line per record on `out`."""
    run = StreamRun(monitor, out, err, source, default_id, id_column, pacer or Pacer(speed))
    for lines in line_batches(stream):
        run.feed(lines)
    return run.finish()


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
