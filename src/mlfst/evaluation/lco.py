"""Stage `lco`: leave-configuration-out, the default model trained and evaluated on a split where
no test flight's plan (planned speed x payload x altitude) is flown in training.

53 of the 61 R1 plans are flown three times, so the default split by flight puts a twin of most
test flights in training; here the test flights' plans are new to the model and to every
baseline, which are fitted on this split's training flights and scored on the same windows.
Writes models_lco/ (model.ckpt, train.json, splits.json) and reports/lco/results.json.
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
from mlfst.data.split import SPLITS, split_configurations
from mlfst.data.windows import build_windows, load_split, save_windows
from mlfst.evaluation import generalise
from mlfst.evaluation.evaluate import evaluate_test, labelled_parameters
from mlfst.model.module import load_model
from mlfst.model.train import train_best
from mlfst.paths import resolve

log = logging.getLogger(__name__)

# Its own experiment: the pipeline's run (experiment mlfst) gets the figures as lco/* metrics.
EXPERIMENT = "mlfst-lco"


def lco_splits(labelled: pd.DataFrame, cfg: Mapping[str, Any]) -> dict[str, list[int]]:
    plans = labelled.drop_duplicates("flight")
    return split_configurations(plans, cfg["split"], int(cfg["split"]["seed"]))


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
            train_best(cfg, windows_dir, ckpt, out_dir, run_.info.run_id)
            module = load_model(out_dir / "model.ckpt")
            arrays = {s: load_split(windows_dir / s) for s in SPLITS}
            summary = generalise.summary(evaluate_test(module, arrays, cfg,
                                                       labelled_parameters(), progress=False))
            mlflow.log_metrics(generalise.headline("lco", summary))
    atomic.write_json(out_dir / "splits.json", splits)
    atomic.write_json(resolve("reports/lco/results.json"),
                      {"splits": {k: len(v) for k, v in splits.items()}, **summary})
    return summary
