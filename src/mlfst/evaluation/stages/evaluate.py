"""Stage `evaluate`: the model and every baseline on the default split's test flights and on
every generalisation protocol (`mlfst.evaluation.protocols`), the files (`report.files`), and
the MLflow record: the figures on the training run, and the served model (`monitor.serving`)
registered as `champion` or `challenger` (`registry`).

Gathers the protocols side by side in one place (`gather_protocols`): the default split, the
streams built from its test flights (`protocols.streams.run_streams`), and leave one value out
from its own stage's reports/leave_out/results.json. Owns: `run`, `gather_protocols`,
`log_to_mlflow`, `model_score`. The only evaluation module that imports the monitor.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import mlflow
import numpy as np
from mlflow.tracking import MlflowClient

from mlfst import tracking
from mlfst.data.windows import Scaling, gather_inputs
from mlfst.evaluation.baselines.reference import reference_of
from mlfst.evaluation.baselines.suite import fit_suite
from mlfst.evaluation.protocols.base import evaluate_test, summary
from mlfst.evaluation.protocols.streams import run_streams
from mlfst.evaluation.report import markdown
from mlfst.evaluation.report.files import headline, write_outputs
from mlfst.evaluation.result import Evaluation
from mlfst.evaluation.stages import registry
from mlfst.evaluation.stages.inputs import default_splits, labelled_parameters, test_steps
from mlfst.model import export
from mlfst.model.module import MLFSTModule, load_model
from mlfst.monitor import serving
from mlfst.paths import resolve

log = logging.getLogger(__name__)


def run(cfg: Mapping[str, Any]) -> Evaluation:
    module = load_model(resolve("models/model.ckpt"))
    splits = default_splits()
    params = labelled_parameters()
    suite = fit_suite(module, splits, cfg)
    # the baselines' regions and the onset thresholds: on the calibration flights, at stride 1
    reference = reference_of(module, splits["calib"], cfg)
    results = evaluate_test(module, splits, cfg, params, suite=suite, reference=reference)
    log.info("the generalisation protocols on streams built from the test flights")
    protocols = gather_protocols(results, run_streams(module, suite, test_steps(), cfg, params,
                                                      reference))
    files = write_outputs(results, resolve("reports"), "test flights of the default split",
                          protocols)
    train_info = json.loads(resolve("models/train.json").read_text())
    test = splits["test"]
    sample = gather_inputs(test, np.asarray(test["ends"][:8]), module.hparams.ws,
                           Scaling.from_dict(module.hparams.scaling))
    with tracking.mlflow_run("evaluate", run_id=train_info["mlflow_run_id"],
                             experiment=cfg["mlflow"]["experiments"]["pipeline"]):
        log_to_mlflow(results, protocols, files, module, sample)
    print(markdown.console_table(results))
    return results


def gather_protocols(default: Evaluation, streams: Mapping[str, Any]) -> dict[str, Any]:
    """Every protocol's summary side by side, in PROTOCOLS' order: the default split, the
    streams built from its test flights, and leave one value out from its own stage."""
    out = {"default": summary(default), **streams}
    held = resolve("reports/leave_out/results.json")
    if held.exists():
        result = json.loads(held.read_text())
        if "skipped" in result:
            log.warning("leave %s out was skipped: %s", result["held"], result["skipped"])
        else:
            out["leave_out"] = result
    else:
        log.warning("no reports/leave_out/results.json: run the leave-out stage")
    return out


def log_to_mlflow(results: Evaluation, protocols: Mapping[str, Any], files: list[Path],
                  module: MLFSTModule, sample_x: np.ndarray) -> None:
    mlflow.log_metrics({k: v for k, v in headline(results, protocols).items()
                        if np.isfinite(v)})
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
