"""Stage `leave-out-train`: the model of leave one value out (the protocol and its split rule:
`mlfst.evaluation.protocols.leave_out`; evaluated by stage `leave-out`): the default model
trained on the split that holds out every flight of `evaluate.leave_out.pipeline` (e.g.
`altitude=100`), its MLflow run in the experiment `mlflow.experiments.leave_out`.

A stage of its own, so that changing only evaluate parameters re-evaluates the model without
training it again. Writes models_leave_out/ (model.ckpt, train.json, splits.json, held.json).
`make studies` holds out other values (studies/dvc.yaml, `mlfst study leave-out`).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import pandas as pd
import pyarrow.parquet as pq

from mlfst import atomic
from mlfst.data.split import calibration_share, with_calibration
from mlfst.evaluation.protocols.leave_out import leave_value_out, parse_held
from mlfst.model.train import train_in_scratch
from mlfst.paths import resolve

log = logging.getLogger(__name__)

def flight_plans(labelled: pd.DataFrame, column: str) -> pd.DataFrame:
    """One row per flight with its plan value in `column`: from the labelled steps (speed,
    altitude, payload), or, for the date, from data/raw/parameters.csv."""
    plans = labelled[["flight"]].drop_duplicates().reset_index(drop=True)
    if column in labelled.columns:
        return plans.merge(labelled[["flight", column]].drop_duplicates("flight"), on="flight")
    params = pd.read_csv(resolve("data/raw/parameters.csv"), usecols=["flight", column])
    return plans.merge(params, on="flight", how="left")


def train_held_out(cfg: Mapping[str, Any], held: str, out_dir: Path) -> dict[str, Any]:
    """The default model trained with every flight of `held` (COLUMN=VALUE) held out: writes
    out_dir/model.ckpt, train.json, splits.json and held.json."""
    column, value = parse_held(held)
    labelled = pd.read_parquet(resolve("data/labelled/steps.parquet"))
    seed = int(cfg["split"]["seed"])
    splits = with_calibration(leave_value_out(flight_plans(labelled, column), column, value,
                                              cfg["split"], seed),
                              calibration_share(cfg["split"]), seed)
    log.info("leave %s out: %s flights", held, {s: len(v) for s, v in splits.items()})
    summary = train_in_scratch(cfg, labelled, splits, out_dir, "leave-out",
                               f"leave {held} out", cfg["mlflow"]["experiments"]["leave_out"],
                               tags={"protocol": f"leave {held} out"})
    atomic.write_json(out_dir / "splits.json", splits)
    atomic.write_json(out_dir / "held.json", {"held": held, "column": column, "value": value})
    return summary


def plans_absent(held: str) -> str | None:
    """Why no value can be held out, for flights without plans (a fleet's logs without a
    parameters.csv, conf/data/fleet.yaml); None when they have them."""
    column, _ = parse_held(held)
    labelled = resolve("data/labelled/steps.parquet")
    if column in pq.read_schema(labelled).names or resolve("data/raw/parameters.csv").exists():
        return None
    return (f"the flights have no plans ({column}: no parameters.csv beside them), so no value "
            f"can be held out")


def run(cfg: Mapping[str, Any]) -> dict[str, Any]:
    held, out = str(cfg["evaluate"]["leave_out"]["pipeline"]), resolve("models_leave_out")
    why = plans_absent(held)
    if why is not None:   # the stage's output says so; the leave-out stage passes it on
        log.warning("leave %s out skipped: %s", held, why)
        out.mkdir(parents=True, exist_ok=True)
        atomic.write_json(out / "held.json", {"held": held, "skipped": why})
        return {"skipped": why}
    return train_held_out(cfg, held, out)
