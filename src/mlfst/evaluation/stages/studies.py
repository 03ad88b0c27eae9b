"""Studies beside the default pipeline (studies/dvc.yaml, `make studies`).

- single-task: the default model's trunk, windows and training budget trained on one task only
  (the other task's loss weight set to 0), to test the paper's claim that one shared model does
  both tasks at least as well as two;
- seeds: the default pipeline from the split on (split, windows, train) with other seeds, for
  the spread of the headline figures over different test flights.

`mlfst study report` evaluates all of them with the evaluate stage's code and writes
reports/studies/ (report.md, results.json, metrics.json, figures). Every training is an MLflow
run of the experiment `mlflow.experiments.studies`, tagged with its study.
"""

from __future__ import annotations

import copy
import logging
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import mlflow
import pandas as pd

from mlfst import atomic, tracking
from mlfst.data.split import calibration_share, split_flights, with_calibration
from mlfst.data.windows import build_windows, save_windows
from mlfst.model.train import train_best
from mlfst.paths import resolve

log = logging.getLogger(__name__)

# The loss weights of a single-task model: the other task's heads are never trained. The
# trajectory task includes its spread head (the regions), the state task its anticipation head.
TASK_WEIGHTS = {"trajectory": {"w_traj": 1.0, "w_cls": 0.0, "w_ahead": 0.0, "w_spread": 1.0},
                "state": {"w_traj": 0.0, "w_cls": 1.0, "w_ahead": 1.0, "w_spread": 0.0}}


def single_task_config(cfg: Mapping[str, Any], task: str) -> dict[str, Any]:
    """The default configuration with one task's loss weight set to 0."""
    if task not in TASK_WEIGHTS:
        raise ValueError(f"task must be one of {sorted(TASK_WEIGHTS)}, got '{task}'")
    out = copy.deepcopy(dict(cfg))
    out["train"].update(TASK_WEIGHTS[task])
    return out


def seed_config(cfg: Mapping[str, Any], seed: int) -> dict[str, Any]:
    """The default configuration with another seed, for the split and for training."""
    out = copy.deepcopy(dict(cfg))
    out["seed"] = int(seed)
    out["split"]["seed"] = int(seed)
    return out


def single_task_dir(task: str) -> Path:
    return resolve(f"studies/single_task/{task}")


def seed_dir(seed: int) -> Path:
    return resolve(f"studies/seeds/{seed}")


def seed_splits(labelled: pd.DataFrame, cfg: Mapping[str, Any]) -> dict[str, list[int]]:
    seed = int(cfg["split"]["seed"])
    return with_calibration(split_flights(labelled["flight"].unique(), cfg["split"], seed),
                            calibration_share(cfg["split"]), seed)


def _train(cfg: Mapping[str, Any], windows_dir: Path, out_dir: Path, study: str,
           run_name: str) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="ckpt-") as ckpt, tracking.mlflow_run(
        f"study-{study}", run_name=run_name, experiment=cfg["mlflow"]["experiments"]["studies"],
        config=cfg,
    ) as active:
        mlflow.set_tag("study", study)
        return train_best(cfg, windows_dir, Path(ckpt), out_dir, active.info.run_id)


def train_single_task(cfg: Mapping[str, Any], task: str) -> dict[str, Any]:
    """A model for one task on the pipeline's windows: studies/single_task/TASK/model.ckpt."""
    task_cfg = single_task_config(cfg, task)
    return _train(task_cfg, resolve("data/windows"), single_task_dir(task), "single-task",
                  f"{task} only")


def train_seed(cfg: Mapping[str, Any], seed: int) -> dict[str, Any]:
    """Split, windows and a model with `seed`: studies/seeds/SEED/model.ckpt and splits.json.

    The windows are rebuilt (deterministically) by the report, so only the model and the
    split are kept.
    """
    seed_cfg = seed_config(cfg, seed)
    labelled = pd.read_parquet(resolve("data/labelled/steps.parquet"))
    splits = seed_splits(labelled, seed_cfg)
    out = seed_dir(seed)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="windows-") as tmp:
        per_split, scaling = build_windows(labelled, splits, seed_cfg["windows"],
                                           float(seed_cfg["data"]["resample_hz"]))
        save_windows(Path(tmp), per_split, scaling, splits, seed_cfg)
        del per_split
        summary = _train(seed_cfg, Path(tmp), out, "seeds", f"seed {seed}")
    atomic.write_json(out / "splits.json", splits)
    return summary
