"""Stage `leave-out`: a leave-one-value-out model (stage `leave-out-train`,
`mlfst.evaluation.stages.leave_out_train`; the protocol: `protocols.leave_out`) and every
baseline on its held-out test flights, on the protocols' one code path
(`protocols.base.evaluate_test`, `summary`).

The baselines are fitted on the same split's training flights (k, ridge's alpha, regions and
onset thresholds on its validation flights) and scored on the same windows, with paired
flight-bootstrap intervals. Writes reports/leave_out/results.json, which the evaluate stage
gathers into the report, and adds the figures to the model's MLflow run.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import mlflow
import pandas as pd

from mlfst import atomic, tracking
from mlfst.data.windows import build_windows
from mlfst.evaluation.protocols.base import evaluate_test, headline, summary
from mlfst.evaluation.protocols.leave_out import held_name
from mlfst.evaluation.stages.inputs import labelled_parameters
from mlfst.model.module import load_model
from mlfst.paths import resolve

log = logging.getLogger(__name__)


def evaluate_held_out(cfg: Mapping[str, Any], model_dir: Path, out: Path) -> dict[str, Any]:
    """The model of model_dir and every baseline on its split's test flights: `out` (JSON)."""
    splits = json.loads((model_dir / "splits.json").read_text())
    held = json.loads((model_dir / "held.json").read_text())["held"]
    labelled = pd.read_parquet(resolve("data/labelled/steps.parquet"))
    # the windows leave-out-train trained on (same split, same settings), in memory
    per_split, _ = build_windows(labelled, splits, cfg["windows"],
                                 float(cfg["data"]["resample_hz"]))
    del labelled
    module = load_model(model_dir / "model.ckpt")
    figures = summary(evaluate_test(module, per_split, cfg, labelled_parameters(),
                                    progress=False))
    run_id = json.loads((model_dir / "train.json").read_text())["mlflow_run_id"]
    with tracking.mlflow_run("leave-out", run_id=run_id,
                             experiment=cfg["mlflow"]["experiments"]["leave_out"]):
        mlflow.log_metrics(headline(f"leave_out_{held_name(held)}", figures))
    result = {"held": held, "splits": {k: len(v) for k, v in splits.items()}, **figures}
    atomic.write_json(out, result)
    return result


def run(cfg: Mapping[str, Any]) -> dict[str, Any]:
    model_dir, out = resolve("models_leave_out"), resolve("reports/leave_out/results.json")
    held = json.loads((model_dir / "held.json").read_text())
    if "skipped" in held:   # no flight plans to hold a value out of (leave-out-train said why)
        atomic.write_json(out, held)
        return held
    return evaluate_held_out(cfg, model_dir, out)
