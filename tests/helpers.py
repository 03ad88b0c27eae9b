"""Helpers several test modules share: a command run in a temporary project (`run_in`), and the
tiny MLF-ST checkpoint the monitor, export and serving tests read (`tiny_checkpoint`, built once
per test session by the `ckpt` fixture of tests/conftest.py)."""

from __future__ import annotations

import copy
import os
import subprocess
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pytorch_lightning as pl
import torch

from synthetic import write_dataset

# The tiny checkpoint's window geometry (10 Hz: 3 s in, 3 s ahead) and network.
WS, HS, HZ = 30, 30, 10.0
TINY = {"arch": "window", "hidden": 16, "layers": 1, "head_hidden": 8, "state_hidden": 8,
        "dropout": 0.0}


def run_in(cmd: list[str], cwd: Path, timeout: int = 600, env: Mapping[str, str] | None = None,
        ) -> subprocess.CompletedProcess[str]:
    """`cmd` in the project at cwd, as a user runs it there: this test session's `mlfst`, `dvc`
    and `mlflow` first on PATH, no MLFST_ROOT or DVC_ROOT of the session's, `env` added; fails
    the test, with the tail of its output, unless it exits 0."""
    full = {k: v for k, v in os.environ.items() if k not in ("MLFST_ROOT", "DVC_ROOT")}
    full["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{full.get('PATH', '')}"
    full.update(env or {})
    proc = subprocess.run(cmd, cwd=cwd, env=full, capture_output=True, text=True,
                          timeout=timeout)
    assert proc.returncode == 0, f"{' '.join(cmd)} failed:\n{proc.stdout[-3000:]}\n" \
                                 f"{proc.stderr[-3000:]}"
    return proc


def tiny_checkpoint(cfg: dict[str, Any], root: Path) -> Path:
    """A tiny MLF-ST checkpoint, trained for a few batches on synthetic flights (not accurate),
    its regions calibrated on the validation windows as the train stage does: root/tiny.ckpt
    (root/tiny-fitted.ckpt is the same model before calibration)."""
    from mlfst.data.batches import WindowBatches, batch_loader
    from mlfst.data.labels import label_steps
    from mlfst.data.prepare import prepare_folder
    from mlfst.data.windows import build_windows, mirror_probability
    from mlfst.model.module import MLFSTModule
    from mlfst.model.predict import calibrate_regions, write_calibrated

    raw = write_dataset(root / "raw", n_flights=3)
    steps, _ = prepare_folder(raw, cfg["data"], routes=["R1"], progress=False)
    labelled = label_steps(steps, HZ, cfg["labels"])
    cfg = copy.deepcopy(cfg)
    cfg["windows"].update(ws=WS, hs=HS, stride_train=8, stride_val=8, stride_test=8)
    cfg["model"] = dict(TINY)
    per_split, scaling = build_windows(labelled, {"train": [1, 2], "val": [3], "test": [3]},
                                       cfg["windows"], HZ)
    torch.manual_seed(0)
    module = MLFSTModule.from_config(cfg, scaling)
    args = {"scaling": scaling, "ws": WS, "hs": HS, "hz": HZ, "target": cfg["windows"]["target"],
            "ahead_steps": module.ahead_steps}
    mirror = mirror_probability(cfg["windows"])
    trainer = pl.Trainer(max_epochs=1, logger=False, accelerator="cpu", enable_checkpointing=False,
                         enable_progress_bar=False, enable_model_summary=False,
                         num_sanity_val_steps=0, limit_train_batches=3, limit_val_batches=1)
    trainer.fit(module, batch_loader(WindowBatches(per_split["train"], mirror=mirror, **args), 32,
                                     shuffle=True),
                batch_loader(WindowBatches(per_split["val"], **args), 64, shuffle=False))
    fitted, path = root / "tiny-fitted.ckpt", root / "tiny.ckpt"
    trainer.save_checkpoint(fitted)
    write_calibrated(fitted, calibrate_regions(module.eval(), per_split["val"]), path)
    return path


def recovery_s(covered: np.ndarray, at: int, hz: float = 10.0, window_s: float = 10.0,
               floor: float = 0.85) -> float:
    """Seconds after `at` until the coverage over the next `window_s` reaches `floor`."""
    w = int(window_s * hz)
    roll = np.convolve(covered.astype(float), np.ones(w) / w, mode="valid")
    late = np.flatnonzero(roll[at:] >= floor)
    return late[0] / hz if len(late) else float("inf")
