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
from mlfst.baselines import constant_velocity
from mlfst.labels import LABEL_COLUMNS
from mlfst.paths import resolve
from mlfst.split import SPLITS

log = logging.getLogger(__name__)

RELATIVE_FEATURES = ("rel_e", "rel_n", "rel_u")
ARRAY_NAMES = ("steps", "pos", "vel", "labels", "airborne", "flight", "t", "ends")


def step_features(features: Sequence[str]) -> list[str]:
    """The per-step columns (everything but positions relative to the window's last step)."""
    return [f for f in features if f not in RELATIVE_FEATURES]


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
    """Standardisation fitted on training flights only, stored as plain lists."""

    features: list[str]
    step_mean: list[float]
    step_scale: list[float]
    rel_scale: list[float]          # per ENU axis, for positions relative to the last step
    target_mean: list[float]        # per (future step, axis), flattened
    target_scale: list[float]

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Scaling:
        return cls(**{k: list(d[k]) for k in cls.__dataclass_fields__})


def run_ids(*keys: np.ndarray) -> np.ndarray:
    """A new id wherever any key changes from the step before: one id per contiguous run."""
    changed = np.zeros(len(keys[0]), dtype=bool)
    for k in keys:
        changed[1:] |= k[1:] != k[:-1]
    return np.cumsum(changed)


def split_arrays(labelled: pd.DataFrame, flights: Sequence[int],
                 features: Sequence[str]) -> dict[str, np.ndarray]:
    """The unscaled step arrays of the given flights, in flight then time order."""
    part = labelled[labelled["flight"].isin(list(flights))].sort_values(["flight", "segment", "t"])
    missing = [c for c in step_features(features) if c not in part.columns]
    if missing:
        raise KeyError(f"feature(s) {missing} are not columns of the labelled steps; "
                       f"available: {sorted(part.columns)}")
    return {
        "steps": part[step_features(features)].to_numpy(np.float32),
        "pos": part[["e", "n", "u"]].to_numpy(np.float64),
        "vel": part[["ve", "vn", "vu"]].to_numpy(np.float32),
        "labels": part[LABEL_COLUMNS].to_numpy(np.uint8),
        "airborne": part["airborne"].to_numpy(bool),
        "flight": part["flight"].to_numpy(np.int32),
        "t": part["t"].to_numpy(np.float64),
        "segment_key": run_ids(part["flight"].to_numpy(), part["segment"].to_numpy()),
    }


def input_index(ends: np.ndarray, ws: int) -> np.ndarray:
    return ends[:, None] + np.arange(-ws + 1, 1)


def future_index(ends: np.ndarray, hs: int) -> np.ndarray:
    return ends[:, None] + np.arange(1, hs + 1)


TARGETS = ("displacement", "cv_residual", "absolute")


def future_targets(arrays: Mapping[str, np.ndarray], ends: np.ndarray, hs: int, hz: float,
                   target: str) -> np.ndarray:
    """(n, HS, 3) metres: what the trajectory head learns for the windows ending at `ends`.

    displacement: future position minus the last input position (the default);
    cv_residual: that displacement minus the constant-velocity extrapolation from t;
    absolute: ENU position relative to the flight's take-off point (the paper's variant).
    The error of a prediction is the same in all three spaces.
    """
    pos = arrays["pos"]
    future = np.asarray(pos[future_index(ends, hs)], dtype=np.float64)
    if target == "absolute":
        return future
    disp = future - np.asarray(pos[ends], dtype=np.float64)[:, None, :]
    if target == "displacement":
        return disp
    if target == "cv_residual":
        return disp - constant_velocity(np.asarray(arrays["vel"][ends], np.float64), hs, hz)
    raise ValueError(f"windows.target must be one of {', '.join(TARGETS)}, got '{target}'")


def to_displacement(pred: np.ndarray, arrays: Mapping[str, np.ndarray], ends: np.ndarray,
                    hz: float, target: str) -> np.ndarray:
    """Predictions in the target space back to displacements from the last input position."""
    if target == "displacement":
        return pred
    if target == "absolute":
        return pred - np.asarray(arrays["pos"][ends], dtype=np.float64)[:, None, :]
    if target == "cv_residual":
        return pred + constant_velocity(np.asarray(arrays["vel"][ends], np.float64),
                                       pred.shape[1], hz)
    raise ValueError(f"windows.target must be one of {', '.join(TARGETS)}, got '{target}'")


def fit_scaling(arrays: Mapping[str, np.ndarray], ends: np.ndarray, features: Sequence[str],
                ws: int, hs: int, hz: float, target: str) -> Scaling:
    steps = StandardScaler().fit(arrays["steps"])
    rel = arrays["pos"][input_index(ends, ws)] - arrays["pos"][ends][:, None, :]
    rel_scale = StandardScaler(with_mean=False).fit(rel.reshape(-1, 3))
    tgt = StandardScaler().fit(future_targets(arrays, ends, hs, hz, target).reshape(len(ends), -1))
    return Scaling(
        features=list(features),
        step_mean=steps.mean_.tolist(), step_scale=steps.scale_.tolist(),
        rel_scale=rel_scale.scale_.tolist(),
        target_mean=tgt.mean_.tolist(), target_scale=tgt.scale_.tolist(),
    )


def scale_steps(steps: np.ndarray, scaling: Scaling) -> np.ndarray:
    return ((steps - np.asarray(scaling.step_mean)) / np.asarray(scaling.step_scale)).astype(
        np.float32)


def gather_inputs(steps_scaled: np.ndarray, pos: np.ndarray, ends: np.ndarray, ws: int,
                  scaling: Scaling) -> np.ndarray:
    """Model inputs (n, WS, F) in the order of `scaling.features`."""
    idx = input_index(ends, ws)
    per_step = np.asarray(steps_scaled[idx], dtype=np.float32)
    rel = (pos[idx] - pos[ends][:, None, :]) / np.asarray(scaling.rel_scale)
    columns = {name: per_step[..., i] for i, name in enumerate(step_features(scaling.features))}
    columns.update({name: rel[..., i] for i, name in enumerate(RELATIVE_FEATURES)})
    return np.stack([columns[f] for f in scaling.features], axis=-1).astype(np.float32)


def build_windows(labelled: pd.DataFrame, splits: Mapping[str, Sequence[int]],
                  win_cfg: Mapping[str, Any], hz: float,
                  ) -> tuple[dict[str, dict[str, np.ndarray]], Scaling]:
    """Arrays and window ends for each split, steps scaled with the training flights' scaler."""
    ws, hs, features = int(win_cfg["ws"]), int(win_cfg["hs"]), list(win_cfg["features"])
    strides = {"train": win_cfg["stride_train"], "val": win_cfg["stride_val"],
               "test": win_cfg["stride_test"]}
    out = {}
    for name in SPLITS:
        arrays = split_arrays(labelled, splits[name], features)
        arrays["ends"] = window_ends(arrays.pop("segment_key"), ws, hs, int(strides[name]))
        if len(arrays["ends"]) == 0:
            raise ValueError(f"the {name} flights give no window of {ws} + {hs} steps")
        out[name] = arrays
    scaling = fit_scaling(out["train"], out["train"]["ends"], features, ws, hs, hz,
                          win_cfg["target"])
    for arrays in out.values():
        arrays["steps"] = scale_steps(arrays["steps"], scaling)
    return out, scaling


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
        "features": list(cfg["windows"]["features"]), "states": list(STATES),
        "windows": {n: len(a["ends"]) for n, a in per_split.items()},
        "flights": {n: len(splits[n]) for n in SPLITS},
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
