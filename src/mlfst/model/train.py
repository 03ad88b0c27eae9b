"""Stage `train`: the MLF-ST model on the training windows, early-stopped on validation."""

from __future__ import annotations

import json
import logging
import os
import tempfile
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import mlflow
import pandas as pd
import pytorch_lightning as pl
import torch
from pytorch_lightning.callbacks import Callback, EarlyStopping, ModelCheckpoint, TQDMProgressBar
from pytorch_lightning.loggers import MLFlowLogger

from mlfst import atomic, tracking
from mlfst.config import as_dict, load_params
from mlfst.data.batches import WindowDataModule
from mlfst.data.windows import (
    build_windows,
    calibration_dir,
    load_split,
    mirror_probability,
    save_windows,
)
from mlfst.kinematics import anticipation_steps, horizon_steps
from mlfst.model import distributed
from mlfst.model.module import MLFSTModule, load_model
from mlfst.model.predict import calibrate_regions, write_calibrated
from mlfst.paths import resolve
from mlfst.regions import Regions

log = logging.getLogger(__name__)


class TrainThroughput(Callback):
    """Training windows per second, over the training part of every epoch."""

    def __init__(self) -> None:
        self.windows = 0
        self.seconds = 0.0
        self._start = 0.0

    def on_train_epoch_start(self, trainer: pl.Trainer, module: pl.LightningModule) -> None:
        self._start = time.perf_counter()

    def on_train_batch_end(self, trainer: pl.Trainer, module: pl.LightningModule, outputs: Any,
                           batch: Any, batch_idx: int) -> None:
        self.windows += len(batch["x"])

    def _stop_clock(self) -> None:
        if self._start:
            self.seconds += time.perf_counter() - self._start
            self._start = 0.0

    # Validation runs inside the training epoch: stop the clock when it starts.
    def on_validation_epoch_start(self, trainer: pl.Trainer, module: pl.LightningModule) -> None:
        self._stop_clock()

    def on_train_epoch_end(self, trainer: pl.Trainer, module: pl.LightningModule) -> None:
        self._stop_clock()

    @property
    def per_second(self) -> float:
        return self.windows / self.seconds if self.seconds else 0.0


class EpochSummary(Callback):
    """One plain line per epoch, readable in `dvc repro` logs where bars are redrawn."""

    KEYS = ("train/loss", "val/loss", "val/fde_1s_m", "val/fde_3s_m", "val/f1_macro")

    # After validation, which runs inside the training epoch: both sets of metrics are in.
    def on_train_epoch_end(self, trainer: pl.Trainer, module: pl.LightningModule) -> None:
        m = trainer.callback_metrics
        parts = [f"{k} {float(m[k]):.4f}" for k in self.KEYS if k in m]
        print(f"epoch {trainer.current_epoch + 1}/{trainer.max_epochs}: " + ", ".join(parts),
              flush=True)


def trainer_options(cfg: Mapping[str, Any]) -> dict[str, Any]:
    """pl.Trainer's device options from the `trainer` config group."""
    tr = cfg["trainer"]
    devices = tr["devices"]
    return {"accelerator": str(tr["accelerator"]),
            "devices": devices if devices == "auto" else int(devices),
            "strategy": str(tr["strategy"]), "num_nodes": int(tr["num_nodes"]),
            "precision": str(tr["precision"]), "sync_batchnorm": bool(tr["sync_batchnorm"])}


def fit(cfg: Mapping[str, Any], windows_dir: Path, ckpt_dir: Path, run_id: str | None,
        extra_callbacks: list[Callback] | None = None, progress: bool = True,
        ) -> tuple[pl.Trainer, ModelCheckpoint, TrainThroughput]:
    """Train into ckpt_dir (best.ckpt, last.ckpt), logging epochs to the MLflow run (none on a
    DDP rank other than zero, `rank_worker`)."""
    t = cfg["train"]
    torch.set_num_threads(int(t["num_threads"]))
    # deterministic=True on a GPU needs cuBLAS told so; on the CPU this does nothing
    os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
    pl.seed_everything(int(cfg["seed"]), workers=True, verbose=False)
    hz, w = float(cfg["data"]["resample_hz"]), cfg["windows"]
    dm = WindowDataModule(windows_dir, int(w["ws"]), int(w["hs"]), hz,
                          int(t["batch_size"]), w["target"], int(cfg["seed"]),
                          mirror_probability(w),
                          anticipation_steps(w["anticipate_s"], hz, int(w["hs"])))
    module = MLFSTModule.from_config(cfg, dm.scaling)
    ckpt = ModelCheckpoint(dirpath=ckpt_dir, filename="best", monitor="val/loss", mode="min",
                           save_last=True, enable_version_counter=False)
    throughput = TrainThroughput()
    callbacks: list[Callback] = [
        ckpt, throughput,
        EarlyStopping(monitor="val/loss", mode="min", patience=int(t["patience"])),
        *(extra_callbacks or []),
    ]
    if progress:
        # tqdm rather than rich: rich draws nothing until the end when output is not a terminal
        callbacks += [TQDMProgressBar(refresh_rate=20), EpochSummary()]
    max_time = {"minutes": float(t["max_time_min"])} if t.get("max_time_min") else None
    logger = (MLFlowLogger(tracking_uri=tracking.tracking_uri(), run_id=run_id)
              if run_id is not None else False)
    trainer = pl.Trainer(
        max_epochs=int(t["max_epochs"]), max_time=max_time, **trainer_options(cfg),
        logger=logger, callbacks=callbacks, enable_progress_bar=progress,
        enable_model_summary=progress, num_sanity_val_steps=0, log_every_n_steps=50,
        deterministic=True,
        # WindowDataModule shards its batches itself: Lightning's sampler would split windows
        use_distributed_sampler=False,
        limit_train_batches=t.get("limit_train_batches", 1.0),
        limit_val_batches=t.get("limit_val_batches", 1.0),
    )
    last = ckpt_dir / "last.ckpt"
    resume = str(last) if t.get("resume") and last.exists() else None
    if resume:
        log.info("resuming from %s", resume)
    if trainer.world_size > 1 and distributed.is_rank_zero():
        with distributed.job_for_ranks(cfg, windows_dir, ckpt_dir):
            trainer.fit(module, datamodule=dm, ckpt_path=resume)
    else:
        trainer.fit(module, datamodule=dm, ckpt_path=resume)
    return trainer, ckpt, throughput



def rank_worker() -> int:
    """A DDP rank other than zero: train with the others, then end; nothing is tracked or
    written (checkpoints are rank zero's). What to train comes from rank zero
    (`distributed.job_from_rank_zero`), else it is what the train stage trains."""
    job = distributed.job_from_rank_zero()
    if job is None:
        job = as_dict(load_params()), resolve("data/windows"), resolve("checkpoints")
    cfg, windows, ckpt = job
    fit(cfg, windows, ckpt, run_id=None, progress=False)
    return 0

def train_best(cfg: Mapping[str, Any], windows_dir: Path, ckpt_dir: Path, models_dir: Path,
               run_id: str) -> dict[str, Any]:
    """Train (early stopping and the checkpoint on the `val` windows), calibrate the best
    checkpoint's regions on the calibration windows (`calib`, flights that did not choose it),
    write it to models_dir/model.ckpt and write models_dir/train.json."""
    started = time.perf_counter()
    models_dir.mkdir(parents=True, exist_ok=True)
    trainer, ckpt, throughput = fit(cfg, windows_dir, ckpt_dir, run_id)
    if not ckpt.best_model_path:
        raise RuntimeError("training ended without a validated checkpoint")
    calib = calibration_dir(windows_dir)
    regions = calibrate_regions(load_model(ckpt.best_model_path), load_split(calib))
    write_calibrated(Path(ckpt.best_model_path), regions, models_dir / "model.ckpt")
    hz, hs = float(cfg["data"]["resample_hz"]), int(cfg["windows"]["hs"])
    level = float(cfg["evaluate"]["region_level"])
    summary = {
        "mlflow_run_id": run_id,
        "epochs": int(trainer.current_epoch),
        "world_size": int(trainer.world_size),  # DDP processes that trained it
        "best_val_loss": float(ckpt.best_model_score),
        # rank zero's share times the ranks: the whole job's rate under DDP
        "train_windows_per_s": round(throughput.per_second * trainer.world_size, 1),
        "wall_s": round(time.perf_counter() - started, 1),
        "val": {k: float(v) for k, v in trainer.callback_metrics.items()
                if k.startswith("val/")},
        "calibrated_on": calib.name,
        "calibration_windows_per_cell": list(regions.counts),
        # the conformal quantile of error / spread at evaluate.region_level, per whole second
        # ahead (region_factor_90 at the level 0.9)
        f"region_factor_{round(level * 100)}": {
            h: float(regions.factor(level)[k])
            for h, k in horizon_steps(range(1, int(hs / hz) + 1), hz, hs).items()},
    }
    mlflow.log_metrics({"val/loss_best": summary["best_val_loss"],
                        "train/windows_per_s": summary["train_windows_per_s"]})
    atomic.write_json(models_dir / "train.json", summary)
    log.info("trained %d epochs, best val/loss %.4f, %.0f windows/s", summary["epochs"],
             summary["best_val_loss"], summary["train_windows_per_s"])
    return summary


def recalibrate(windows_dir: Path, models_dir: Path) -> Regions:
    """The trained model's regions again, on the calibration windows, without training: for a
    change to the calibration alone (`mlfst calibrate`). Updates model.ckpt and train.json."""
    path = models_dir / "model.ckpt"
    calib = calibration_dir(windows_dir)
    regions = calibrate_regions(load_model(path), load_split(calib))
    write_calibrated(path, regions, path)
    info_path = models_dir / "train.json"
    if info_path.exists():
        info = json.loads(info_path.read_text())
        info.update(calibrated_on=calib.name, calibration_windows_per_cell=list(regions.counts))
        atomic.write_json(info_path, info)
    log.info("regions recalibrated on %s: %s windows per cell", calib, list(regions.counts))
    return regions


def run(cfg: Mapping[str, Any]) -> dict[str, Any]:
    with tracking.mlflow_run("train", experiment=cfg["mlflow"]["experiments"]["pipeline"],
                             config=cfg) as active:
        tracking.log_data_quality()  # what prepare skipped, and why
        # checkpoints/ is not a DVC output: `dvc repro` leaves it, so `train.resume` can pick
        # up last.ckpt after a killed run (models/ itself is removed before a rerun); and a DVC
        # experiment's fresh copy, which lacks it, does not see train as changed.
        return train_best(cfg, resolve("data/windows"), resolve("checkpoints"),
                          resolve("models"), active.info.run_id)


def train_in_scratch(cfg: Mapping[str, Any], labelled: pd.DataFrame,
                     splits: Mapping[str, Any], out_dir: Path, stage: str, run_name: str,
                     experiment: str, tags: Mapping[str, str] | None = None) -> dict[str, Any]:
    """A model of another split or feature set than the pipeline's (leave one value out, the
    portable model): its windows built in a temporary folder, trained by `train_best` in an
    MLflow run of `experiment`, written to out_dir/model.ckpt and train.json."""
    with tempfile.TemporaryDirectory(prefix=f"{stage}-") as tmp:
        windows_dir, ckpt = Path(tmp) / "windows", Path(tmp) / "checkpoints"
        per_split, scaling = build_windows(labelled, splits, cfg["windows"],
                                           float(cfg["data"]["resample_hz"]))
        save_windows(windows_dir, per_split, scaling, splits, cfg)
        del per_split
        with tracking.mlflow_run(stage, config=cfg, run_name=run_name,
                                 experiment=experiment) as run_:
            for key, value in (tags or {}).items():
                mlflow.set_tag(key, value)
            return train_best(cfg, windows_dir, ckpt, out_dir, run_.info.run_id)
