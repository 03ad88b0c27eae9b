"""Stage `lco-train`: the model of leave-configuration-out (stage `lco`, `mlfst.evaluation.lco`),
the default model trained on a split where no test flight's plan (planned speed x payload x
altitude) is flown in training.

A stage of its own, so that changing only evaluate parameters (a DVC experiment that sets
`evaluate.*`) re-evaluates the lco model without training it again. Writes models_lco/
(model.ckpt, train.json, splits.json) and opens the lco MLflow run, which stage `lco` completes.
"""

from __future__ import annotations

import logging
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import mlflow
import pandas as pd

from mlfst import atomic, tracking
from mlfst.data.split import calibration_share, split_configurations, with_calibration
from mlfst.data.windows import build_windows, save_windows
from mlfst.model.train import train_best
from mlfst.paths import resolve

log = logging.getLogger(__name__)

# Its own experiment: the pipeline's run (experiment mlfst) gets the figures as lco/* metrics.
EXPERIMENT = "mlfst-lco"


def lco_splits(labelled: pd.DataFrame, cfg: Mapping[str, Any]) -> dict[str, list[int]]:
    plans = labelled.drop_duplicates("flight")
    seed = int(cfg["split"]["seed"])
    return with_calibration(split_configurations(plans, cfg["split"], seed),
                            calibration_share(cfg["split"]), seed)


def run(cfg: Mapping[str, Any]) -> dict[str, Any]:
    labelled = pd.read_parquet(resolve("data/labelled/steps.parquet"))
    splits = lco_splits(labelled, cfg)
    log.info("leave-configuration-out: %s flights", {s: len(v) for s, v in splits.items()})
    out_dir = resolve("models_lco")
    with tempfile.TemporaryDirectory(prefix="lco-") as tmp:
        windows_dir, ckpt = Path(tmp) / "windows", Path(tmp) / "checkpoints"
        per_split, scaling = build_windows(labelled, splits, cfg["windows"],
                                           float(cfg["data"]["resample_hz"]))
        save_windows(windows_dir, per_split, scaling, splits, cfg)
        del per_split, labelled
        with tracking.mlflow_run("lco", config=cfg, run_name="leave-configuration-out",
                                 experiment=EXPERIMENT) as run_:
            mlflow.set_tag("protocol", "lco")
            summary = train_best(cfg, windows_dir, ckpt, out_dir, run_.info.run_id)
    atomic.write_json(out_dir / "splits.json", splits)
    return summary
