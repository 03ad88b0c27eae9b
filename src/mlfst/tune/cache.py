"""Trial windows: built by the windows stage's own code, cached per (WS, HS, strides).

A key is built once, by whichever worker needs it first (a file lock makes the others wait),
written aside and renamed into place, so a killed build never leaves a half-written cache.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from mlfst import atomic
from mlfst.data.windows import build_windows, future_displacement, load_split, save_windows
from mlfst.kinematics import constant_velocity
from mlfst.paths import resolve
from mlfst.tune.context import INPUTS

CACHED_SPLITS = ("train", "val")   # trials never touch the test flights
FINGERPRINT = "fingerprint.json"


def cache_key(win: Mapping[str, Any]) -> str:
    return f"ws{win['ws']}_hs{win['hs']}_s{win['stride_train']}_v{win['stride_val']}"


def fingerprint(cfg: Mapping[str, Any]) -> str:
    """What the cached windows depend on besides the key: the rest of `windows`, the inputs."""
    inputs = {rel: [resolve(rel).stat().st_size, resolve(rel).stat().st_mtime_ns]
              for rel in INPUTS}
    blob = json.dumps({"windows": cfg["windows"], "hz": cfg["data"]["resample_hz"],
                       "inputs": inputs}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def cache_valid(path: Path, fp: str) -> bool:
    marker = path / FINGERPRINT
    return marker.exists() and json.loads(marker.read_text()).get("fingerprint") == fp


@contextlib.contextmanager
def file_lock(path: Path) -> Iterator[None]:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def build_cache(cfg: Mapping[str, Any], out: Path, fp: str) -> None:
    """The windows stage's train and val output (`save_windows`), then the fingerprint."""
    labelled = pd.read_parquet(resolve(INPUTS[0]))
    splits = json.loads(resolve(INPUTS[1]).read_text())
    per_split, scaling = build_windows(labelled, splits, cfg["windows"],
                                       float(cfg["data"]["resample_hz"]))
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        save_windows(tmp, {n: per_split[n] for n in CACHED_SPLITS}, scaling, splits, cfg)
        atomic.write_json(tmp / FINGERPRINT, {"fingerprint": fp})  # last: marks it complete
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def cached_windows(cfg: Mapping[str, Any], cache_root: Path) -> tuple[Path, bool]:
    """(windows dir, built now): each key is built once, by whichever worker needs it first."""
    out, fp = cache_root / cache_key(cfg["windows"]), fingerprint(cfg)
    if cache_valid(out, fp):
        return out, False
    with file_lock(cache_root / f"{out.name}.lock"):
        if cache_valid(out, fp):  # another worker built it while this one waited
            return out, False
        build_cache(cfg, out, fp)
    return out, True


def cv_fde(val_dir: Path, hs: int, hz: float, step: int) -> float:
    """Constant velocity's mean 3-D error at future step `step` on exactly these windows."""
    a = load_split(val_dir)
    ends = np.asarray(a["ends"])
    cv = constant_velocity(np.asarray(a["vel"][ends], dtype=np.float64), hs, hz)[:, step]
    true = future_displacement(a, ends, hs)[:, step]
    return float(np.linalg.norm(cv - true, axis=-1).mean())
