"""Stage `evaluate`: the model and every baseline on the test split (`evaluate`) and on the
generalisation protocols' streams built from its flights (`protocols`), the report, and the
MLflow record: the figures on the training run, and the served model (`monitor.serving`)
registered as `champion` or `challenger` (`registry`).

Kept apart from `evaluate`, whose core the leave-out stage and the studies also run, so that they
do not depend on the monitor's code.
"""

from __future__ import annotations

import dataclasses
import json
import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import mlflow
import numpy as np
from mlflow.tracking import MlflowClient

from mlfst import tracking
from mlfst.data.windows import Scaling, calibration_dir, gather_inputs, load_split
from mlfst.evaluation import registry, report
from mlfst.evaluation.evaluate import (
    evaluate_test,
    fit_suite,
    headline,
    labelled_parameters,
    reference_of,
    write_outputs,
)
from mlfst.evaluation.protocols import evaluate_protocols, protocols
from mlfst.evaluation.result import Evaluation
from mlfst.model import export
from mlfst.model.module import MLFSTModule, load_model
from mlfst.monitor import serving
from mlfst.paths import resolve

log = logging.getLogger(__name__)


def run(cfg: Mapping[str, Any]) -> Evaluation:
    module = load_model(resolve("models/model.ckpt"))
    windows = resolve("data/windows")
    splits = {name: load_split(windows / name) for name in ("train", "val", "test")}
    splits["calib"] = load_split(calibration_dir(windows))
    params = labelled_parameters()
    suite = fit_suite(module, splits, cfg)
    # the baselines' regions and the onset thresholds: on the calibration flights, at stride 1
    reference = reference_of(module, splits["calib"], cfg)
    results = evaluate_test(module, splits, cfg, params, suite=suite, reference=reference)
    test_flights = json.loads(resolve("data/splits/splits.json").read_text())["test"]
    log.info("the generalisation protocols on streams built from the test flights")
    results = dataclasses.replace(results, protocols=protocols(
        results, evaluate_protocols(module, suite, test_flights, cfg, params, reference)))
    files = write_outputs(results, resolve("reports"), "test flights of the default split")
    train_info = json.loads(resolve("models/train.json").read_text())
    test = splits["test"]
    sample = gather_inputs(test, np.asarray(test["ends"][:8]), module.hparams.ws,
                           Scaling.from_dict(module.hparams.scaling))
    with tracking.mlflow_run("evaluate", run_id=train_info["mlflow_run_id"]):
        log_to_mlflow(results, files, module, sample)
    print(report.console_table(results))
    return results


def log_to_mlflow(results: Evaluation, files: list[Path], module: MLFSTModule,
                  sample_x: np.ndarray) -> None:
    mlflow.log_metrics({k: v for k, v in headline(results).items() if np.isfinite(v)})
    for f in files:
        mlflow.log_artifact(str(f), artifact_path="reports" if f.suffix != ".png" else "figures")
    # the served model (the monitor over the network and its metadata), registered
    # (evaluate.registered_model, default "mlfst") as @champion or @challenger, so that `mlflow
    # models serve` and `mlfst monitor --model models:/mlfst@champion` find it
    name = export.registered_model_name(module)
    info = serving.log_model(module, sample_x, name)
    if name:
        registry.assign_alias(MlflowClient(), name, str(info.registered_model_version),
                              model_score(results))


def model_score(results: Evaluation) -> registry.Score:
    """The model's mean 3-D error at the last horizon on all windows, and those windows."""
    h, k = list(results.horizon_steps.items())[-1]
    w = results.per_window
    return registry.Score(f"test/fde_{h}_m", float(results.trajectory["model"]["all"]["3d"][h]
                                                   ["mean"]),
                          registry.windows_fingerprint(w.flights, w.true[:, k]))



