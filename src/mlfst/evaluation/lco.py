"""Stage `lco`: leave-configuration-out, the default model trained and evaluated on a split where
no test flight's plan (planned speed x payload x altitude) is flown in training.

53 of the 61 R1 plans are flown three times, so the default split by flight puts a twin of most
test flights in training; here the test flights' plans are new to the model and to every
baseline, which are fitted on this split's training flights and scored on the same windows.
Stage `lco-train` (`mlfst.evaluation.lco_train`) trains the model into models_lco/; this stage
evaluates it, writes reports/lco/results.json and adds the figures to its MLflow run.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping
from typing import Any

import mlflow
import pandas as pd

from mlfst import atomic, tracking
from mlfst.data.windows import build_windows
from mlfst.evaluation import generalise
from mlfst.evaluation.evaluate import evaluate_test, labelled_parameters
from mlfst.evaluation.lco_train import EXPERIMENT
from mlfst.model.module import load_model
from mlfst.paths import resolve

log = logging.getLogger(__name__)


def run(cfg: Mapping[str, Any]) -> dict[str, Any]:
    model_dir = resolve("models_lco")
    splits = json.loads((model_dir / "splits.json").read_text())
    labelled = pd.read_parquet(resolve("data/labelled/steps.parquet"))
    # the windows lco-train trained on (same split, same settings), in memory
    per_split, _ = build_windows(labelled, splits, cfg["windows"],
                                 float(cfg["data"]["resample_hz"]))
    del labelled
    module = load_model(model_dir / "model.ckpt")
    summary = generalise.summary(evaluate_test(module, per_split, cfg, labelled_parameters(),
                                               progress=False))
    run_id = json.loads((model_dir / "train.json").read_text())["mlflow_run_id"]
    with tracking.mlflow_run("lco", run_id=run_id, experiment=EXPERIMENT):
        mlflow.log_metrics(generalise.headline("lco", summary))
    atomic.write_json(resolve("reports/lco/results.json"),
                      {"splits": {k: len(v) for k, v in splits.items()}, **summary})
    return summary
