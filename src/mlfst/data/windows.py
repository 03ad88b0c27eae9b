"""Stage `windows`: per-split step arrays, window end indices and the scaler.

A window is identified by the index `end` of its last input step t in a split's step arrays:
inputs are steps end-WS+1..end, targets end+1..end+HS. Windows never cross a segment (and so
never a gap or a flight). Arrays are saved as .npy so they can be memory-mapped; a window is
gathered only when a batch needs it, never copied per window on disk.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from sklearn.preprocessing import StandardScaler

from mlfst import STATES, atomic
from mlfst import kinematics as kin
from mlfst.data.labels import LABEL_COLUMNS
from mlfst.data.split import CALIB, SPLITS
from mlfst.data.streams import cut_climb, hover_hold
from mlfst.paths import resolve

log = logging.getLogger(__name__)

ARRAY_NAMES = ("steps", "pos", "vel", "yaw", "labels", "airborne", "flight", "t", "ends")


def window_ends(segment_key: np.ndarray, ws: int, hs: int, stride: int) -> np.ndarray:
    """Indices t of every window's last input step, inside runs of equal `segment_key`.

    `segment_key` is one id per step, equal within a gap-free segment of one flight, with each
    segment's steps contiguous. Every `stride`-th window of each segment is kept.
    """
    if ws < 1 or hs < 1 or stride < 1:
        raise ValueError(f"ws, hs and stride must be >= 1, got {ws}, {hs}, {stride}")
    key = np.asarray(segment_key)
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    stops = np.r_[starts[1:], len(key)]
    ends = [np.arange(a + ws - 1, b - hs, stride) for a, b in zip(starts, stops, strict=True)]
    return np.concatenate(ends).astype(np.int64) if ends else np.zeros(0, dtype=np.int64)


@dataclass(frozen=True)
class Scaling:
    """How windows become model inputs, fitted on training flights only, as plain lists.

    `channels` are the per-step columns stored in a split's `steps` array (unscaled);
    `kinematics.window_features` turns a window of them into `features`, which are then
    standardised with `feature_mean` / `feature_scale`. `frame` is the frame of the features and
    of the trajectory target; the target is standardised per (future step, axis).
    """

    features: list[str]
    channels: list[str]
    frame: str
    feature_mean: list[float]
    feature_scale: list[float]
    target_mean: list[float]        # per (future step, axis), flattened
    target_scale: list[float]

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Scaling:
        missing = [k for k in cls.__dataclass_fields__ if k not in d]
        if missing:
            raise ValueError(f"scaling lacks {missing}: the model or windows were made by an "
                             "older version; rerun `make repro`")
        return cls(**{k: d[k] if k == "frame" else list(d[k]) for k in cls.__dataclass_fields__})


def run_ids(*keys: np.ndarray) -> np.ndarray:
    """A new id wherever any key changes from the step before: one id per contiguous run."""
    changed = np.zeros(len(keys[0]), dtype=bool)
    for k in keys:
        changed[1:] |= k[1:] != k[:-1]
    return np.cumsum(changed)


def split_arrays(labelled: pd.DataFrame, flights: Sequence[int],
                 channels: Sequence[str]) -> dict[str, np.ndarray]:
    """The unscaled step arrays of the given flights, in flight then time order."""
    part = labelled[labelled["flight"].isin(list(flights))].sort_values(["flight", "segment", "t"])
    missing = [c for c in channels if c not in part.columns]
    if missing:
        raise KeyError(f"feature channel(s) {missing} are not columns of the labelled steps; "
                       f"available: {sorted(part.columns)}")
    return {
        "steps": part[list(channels)].to_numpy(np.float32),
        "pos": part[["e", "n", "u"]].to_numpy(np.float64),
        "vel": part[["ve", "vn", "vu"]].to_numpy(np.float32),
        "yaw": part["yaw"].to_numpy(np.float64),
        "labels": part[LABEL_COLUMNS].to_numpy(np.uint8),
        "airborne": part["airborne"].to_numpy(bool),
        "flight": part["flight"].to_numpy(np.int32),
        "t": part["t"].to_numpy(np.float64),
        "segment_key": run_ids(part["flight"].to_numpy(), part["segment"].to_numpy()),
    }


def flight_windows(labelled: pd.DataFrame, flights: Sequence[int], channels: Sequence[str],
                   ws: int, hs: int, stride: int = 1) -> dict[str, np.ndarray]:
    """The unscaled step arrays of the given flights and the ends of their windows."""
    arrays = split_arrays(labelled, flights, channels)
    arrays["ends"] = window_ends(arrays.pop("segment_key"), ws, hs, stride)
    return arrays


def input_index(ends: np.ndarray, ws: int) -> np.ndarray:
    return ends[:, None] + np.arange(-ws + 1, 1)


def future_index(ends: np.ndarray, hs: int) -> np.ndarray:
    return ends[:, None] + np.arange(1, hs + 1)


def future_displacement(arrays: Mapping[str, np.ndarray], ends: np.ndarray,
                        hs: int) -> np.ndarray:
    """(n, HS, 3) ENU metres: the true positions of the HS future steps relative to t."""
    pos = arrays["pos"]
    future = np.asarray(pos[future_index(ends, hs)], dtype=np.float64)
    return future - np.asarray(pos[ends], dtype=np.float64)[:, None, :]


def future_targets(arrays: Mapping[str, np.ndarray], ends: np.ndarray, hs: int, hz: float,
                   target: str, frame: str) -> np.ndarray:
    """(n, HS, 3) metres: what the trajectory head learns for the windows ending at `ends`
    (`kinematics.to_target`)."""
    return kin.to_target(future_displacement(arrays, ends, hs), *kin.last_step(arrays, ends), hz,
                         target, frame)


def to_displacement(pred: np.ndarray, arrays: Mapping[str, np.ndarray], ends: np.ndarray,
                    hz: float, target: str, frame: str) -> np.ndarray:
    """Predictions in the target space back to ENU displacements from the last input position."""
    return kin.from_target(pred, *kin.last_step(arrays, ends), hz, target, frame)


def raw_inputs(arrays: Mapping[str, np.ndarray], ends: np.ndarray, ws: int,
               channels: Sequence[str], features: Sequence[str]) -> np.ndarray:
    """Unscaled model inputs (n, WS, F) of the windows ending at `ends`; `channels` name the
    columns of the split's `steps`."""
    idx = input_index(np.asarray(ends), ws)
    return kin.window_features(np.asarray(arrays["steps"][idx]), arrays["pos"][idx], channels,
                               features)


def scale_inputs(x: np.ndarray, scaling: Scaling) -> np.ndarray:
    return ((x - np.asarray(scaling.feature_mean, np.float32))
            / np.asarray(scaling.feature_scale, np.float32)).astype(np.float32)


def gather_inputs(arrays: Mapping[str, np.ndarray], ends: np.ndarray, ws: int,
                  scaling: Scaling) -> np.ndarray:
    """Model inputs (n, WS, F), scaled, in the order of `scaling.features`."""
    return scale_inputs(raw_inputs(arrays, ends, ws, scaling.channels, scaling.features),
                        scaling)


# the held hovers' downward altitude drift, at most this fast: GPS altitude drifting as on hover
# logs, up to 7 m in two minutes (the hover-hold protocol's)
HOLD_DRIFT_MPS = 7.0 / 120.0
SCALER_WINDOWS = 20000  # training windows (seeded sample) the input scaler is fitted on


def fit_scaling(arrays: Mapping[str, np.ndarray], ends: np.ndarray, win_cfg: Mapping[str, Any],
                hz: float, seed: int = 0) -> Scaling:
    features, frame = list(win_cfg["features"]), str(win_cfg["frame"])
    ws, hs, target = int(win_cfg["ws"]), int(win_cfg["hs"]), str(win_cfg["target"])
    channels = kin.channels_for(features, frame)
    sample = np.sort(np.random.default_rng(seed).permutation(len(ends))[:SCALER_WINDOWS])
    x = raw_inputs(arrays, ends[sample], ws, channels, features).reshape(-1, len(features))
    inputs = StandardScaler().fit(x)
    # a feature that is constant over the window's last step (positions relative to t) or over
    # the data is left unscaled rather than divided by zero
    scale = np.where(inputs.scale_ > 1e-9, inputs.scale_, 1.0)
    tgt = StandardScaler().fit(
        future_targets(arrays, ends, hs, hz, target, frame).reshape(len(ends), -1))
    feature_mean, target_mean = inputs.mean_.copy(), tgt.mean_.reshape(hs, 3).copy()
    if mirror_probability(win_cfg) > 0:
        # training sees every window and its mirror image: what flips sign has mean zero there
        feature_mean[[f in kin.MIRROR_NEGATES for f in features]] = 0.0
        target_mean[:, kin.MIRROR_AXIS] = 0.0
    return Scaling(features=features, channels=channels, frame=frame,
                   feature_mean=feature_mean.tolist(), feature_scale=scale.tolist(),
                   target_mean=target_mean.ravel().tolist(), target_scale=tgt.scale_.tolist())


def mirror_probability(win_cfg: Mapping[str, Any]) -> float:
    """The chance a training window is mirrored; checked against the features and frame."""
    p = float((win_cfg.get("augment") or {}).get("mirror", 0.0))
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"windows.augment.mirror is a probability, got {p}")
    if p > 0:
        if win_cfg["frame"] != "heading":
            raise ValueError("windows.augment.mirror needs windows.frame=heading (a mirror is "
                             "x -> -x in the heading frame)")
        bad = kin.mirrorable(list(win_cfg["features"]))
        if bad:
            raise ValueError(f"windows.augment.mirror: feature(s) {bad} have no mirror image "
                             "(set windows.augment.mirror=0 for this feature set)")
    return p


def hold_seconds(win_cfg: Mapping[str, Any]) -> float:
    """Seconds of held hover added per training flight (`windows.augment.hold_s`; 0: none)."""
    s = float((win_cfg.get("augment") or {}).get("hold_s", 0.0))
    if s < 0:
        raise ValueError(f"windows.augment.hold_s is a duration in seconds, got {s}")
    return s


def low_takeoff_count(win_cfg: Mapping[str, Any]) -> int:
    """Low take-offs added per training flight (`windows.augment.low_takeoffs`; 0: none)."""
    n = (win_cfg.get("augment") or {}).get("low_takeoffs", 0)
    if int(n) != n or n < 0:
        raise ValueError(f"windows.augment.low_takeoffs is a count of take-offs per flight, "
                         f"got {n}")
    return int(n)


def appended(arrays: dict[str, np.ndarray], extra: Mapping[str, np.ndarray],
             ) -> dict[str, np.ndarray]:
    """`arrays` with the windows of `extra` (arrays of the same channels) after them."""
    offset = len(arrays["t"])
    out = {k: np.concatenate([arrays[k], extra[k]]) for k in arrays if k != "ends"}
    out["ends"] = np.concatenate([arrays["ends"], np.asarray(extra["ends"]) + offset])
    return out


def with_held_hovers(arrays: dict[str, np.ndarray], labelled: pd.DataFrame,
                     flights: Sequence[int], channels: Sequence[str], ws: int, hs: int,
                     stride: int, hz: float, hold_s: float, seed: int = 0,
                     ) -> dict[str, np.ndarray]:
    """Training arrays with each training flight's longest airborne hover held for `hold_s`
    seconds (`streams.hover_hold`, the hover-hold protocol's construction) appended as a flight
    of its own (id: minus the flight's), windowed at the training stride.

    R1's airborne hovers end in a departure within seconds, every one, so without these a hover
    window teaches "a departure is coming": a drone that holds a hover would be predicted to
    leave it. A held hover is a real hover stretch whose truth is that it goes on."""
    part = labelled[labelled["flight"].isin(list(flights))]
    try:
        held, _ = hover_hold(part, seed, hz, hold_s=hold_s,
                             drift_m=(0.0, HOLD_DRIFT_MPS * hold_s))
    except ValueError as exc:  # no training flight has an airborne hover to hold
        log.warning("windows: no held-hover training windows (windows.augment.hold_s=%g): %s",
                    hold_s, exc)
        return arrays
    held = held.assign(flight=-held["flight"])
    extra = flight_windows(held, sorted(held["flight"].unique()), channels, ws, hs, stride)
    log.info("windows: %d held-hover training windows from %d flights (%g s each)",
             len(extra["ends"]), held["flight"].nunique(), hold_s)
    return appended(arrays, extra)


def with_low_takeoffs(arrays: dict[str, np.ndarray], labelled: pd.DataFrame,
                      flights: Sequence[int], channels: Sequence[str], ws: int, hs: int,
                      stride: int, hz: float, count: int, cut_m: Sequence[float],
                      seed: int = 0) -> dict[str, np.ndarray]:
    """Training arrays with `count` low take-offs of each training flight appended, each a
    flight of its own (id: minus the flight's, minus the copy's number times `id_step`, the
    first power of ten from 1000 above every flight id, so that no two share one and none is a
    held hover's): its climb levelling off at a seeded height in `cut_m` above the ground
    (`streams.cut_climb`, the low take-off protocol's construction), from `ws + hs` steps
    before its lift-off (the ground windows before are the flight's own, already in training)
    to `hs` steps after it flies off.

    Every R1 take-off climbs on to cruise, 21 m or more, so without these a low climb teaches
    "the climb goes on for tens of metres": another vehicle's take-off to a hover at 2 m would
    be predicted to climb on. Nothing in a window a few metres up says which climb it is."""
    rng = np.random.default_rng(seed)
    by_flight = dict(tuple(labelled[labelled["flight"].isin(list(flights))].groupby("flight")))
    id_step = 10 ** max(3, len(str(int(labelled["flight"].abs().max()))))
    parts = []
    for copy in range(1, count + 1):
        for f, g in sorted(by_flight.items()):
            made = cut_climb(g, float(rng.uniform(*cut_m)), after_s=hs / hz, depart_mps=1.0)
            if made is None:
                continue
            stream = made[0]
            lift = int(np.argmax(stream["airborne"].to_numpy(bool)))
            parts.append(stream.iloc[max(0, lift - ws - hs):].assign(flight=-(f + id_step * copy)))
    if not parts:
        log.warning("windows: no low take-off training windows (windows.augment.low_takeoffs=%d):"
                    " no training flight has a take-off climb to cut short", count)
        return arrays
    cut = pd.concat(parts, ignore_index=True)
    extra = flight_windows(cut, sorted(cut["flight"].unique()), channels, ws, hs, stride)
    log.info("windows: %d low take-off training windows from %d take-offs (levelling off at "
             "%g to %g m)", len(extra["ends"]), len(parts), *cut_m)
    return appended(arrays, extra)


def build_windows(labelled: pd.DataFrame, splits: Mapping[str, Sequence[int]],
                  win_cfg: Mapping[str, Any], hz: float,
                  ) -> tuple[dict[str, dict[str, np.ndarray]], Scaling]:
    """Arrays and window ends for each split, and the input scaling fitted on the training split
    (held hovers included when `windows.augment.hold_s` asks for them)."""
    ws, hs = int(win_cfg["ws"]), int(win_cfg["hs"])
    channels = kin.channels_for(list(win_cfg["features"]), str(win_cfg["frame"]))
    # the calibration flights (when the split has them) give every window: the regions' and the
    # onset thresholds' series are read at the stride the test and the monitor see
    strides = {"train": win_cfg["stride_train"], "val": win_cfg["stride_val"],
               "test": win_cfg["stride_test"], CALIB: 1}
    out = {}
    for name in (*SPLITS, CALIB) if splits.get(CALIB) else SPLITS:
        arrays = flight_windows(labelled, splits[name], channels, ws, hs, int(strides[name]))
        if len(arrays["ends"]) == 0:
            raise ValueError(f"the {name} flights give no window of {ws} + {hs} steps")
        out[name] = arrays
    hold_s = hold_seconds(win_cfg)
    if hold_s > 0:
        out["train"] = with_held_hovers(out["train"], labelled, splits["train"], channels, ws,
                                        hs, int(strides["train"]), hz, hold_s)
    takeoffs = low_takeoff_count(win_cfg)
    if takeoffs > 0:
        out["train"] = with_low_takeoffs(out["train"], labelled, splits["train"], channels, ws,
                                         hs, int(strides["train"]), hz, takeoffs,
                                         win_cfg["augment"]["low_takeoff_m"])
    scaling = fit_scaling(out["train"], out["train"]["ends"], win_cfg, hz)
    return out, scaling


def calibration_dir(windows_dir: Path) -> Path:
    """Where a windows folder's calibration windows are: its `calib` split, or `val` for one made
    without a calibration part (split.calibrate 0, or an older version)."""
    calib = windows_dir / CALIB
    return calib if (calib / "ends.npy").exists() else windows_dir / "val"


def load_split(split_dir: Path, mmap: bool = True) -> dict[str, np.ndarray]:
    return {n: np.load(split_dir / f"{n}.npy", mmap_mode="r" if mmap else None)
            for n in ARRAY_NAMES}


def load_scaling(windows_dir: Path) -> Scaling:
    return Scaling.from_dict(json.loads((windows_dir / "scaling.json").read_text()))


def save_windows(root: Path, per_split: Mapping[str, Mapping[str, np.ndarray]],
                 scaling: Scaling, splits: Mapping[str, Sequence[int]],
                 cfg: Mapping[str, Any]) -> dict[str, Any]:
    """Write the arrays, scaling.json and meta.json of `build_windows` under root."""
    for name, arrays in per_split.items():
        for key, arr in arrays.items():
            atomic.save_npy(root / name / f"{key}.npy", arr)
    meta = {
        "ws": int(cfg["windows"]["ws"]), "hs": int(cfg["windows"]["hs"]),
        "hz": float(cfg["data"]["resample_hz"]), "target": cfg["windows"]["target"],
        "frame": scaling.frame, "channels": scaling.channels,
        "features": list(cfg["windows"]["features"]), "states": list(STATES),
        "windows": {n: len(a["ends"]) for n, a in per_split.items()},
        "flights": {n: len(v) for n, v in splits.items()},
    }
    atomic.write_json(root / "scaling.json", scaling.to_dict())
    atomic.write_json(root / "meta.json", meta)
    return meta


def run(cfg: Mapping[str, Any]) -> dict[str, Any]:
    labelled = pd.read_parquet(resolve("data/labelled/steps.parquet"))
    splits = json.loads(resolve("data/splits/splits.json").read_text())
    per_split, scaling = build_windows(labelled, splits, cfg["windows"],
                                       float(cfg["data"]["resample_hz"]))
    meta = save_windows(resolve("data/windows"), per_split, scaling, splits, cfg)
    log.info("windows: %s", meta["windows"])
    return meta
