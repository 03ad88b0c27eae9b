"""Stage `leave-out-train`: the model of a leave-one-value-out protocol (stage `leave-out`,
`mlfst.evaluation.leave_out`): the default model trained on a split whose test flights are
every flight with one planned value (`evaluate.leave_out.pipeline`, e.g. `altitude=100`: every
flight planned at 100 m, the top edge of R1's altitude grid) and whose training and validation
flights have none.

Leave-configuration-out (whole speed x payload x altitude plans held out) removed almost
nothing: every one of its test flights had a training flight with the same speed and altitude,
differing only in payload. Holding out a whole value of one plan column does remove it: no
training flight climbs to that altitude, or cruises at that speed, or was flown that day. At an
edge of the grid the test flights are an extrapolation.

A stage of its own, so that changing only evaluate parameters re-evaluates the model without
training it again. Writes models_leave_out/ (model.ckpt, train.json, splits.json, held.json).
`make studies` holds out other values (studies/dvc.yaml, `mlfst study leave-out`).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow.parquet as pq

from mlfst import atomic
from mlfst.data.split import SPLITS, calibration_share, with_calibration
from mlfst.model.train import train_in_scratch
from mlfst.paths import resolve

log = logging.getLogger(__name__)

# Its own experiment: the pipeline's run (experiment mlfst) gets the figures as metrics.
EXPERIMENT = "mlfst-leave-out"
PLAN_COLUMNS = ("speed", "altitude", "payload", "date")


def parse_held(held: str) -> tuple[str, str]:
    """`column=value` (e.g. `altitude=100`, `date=2019-07-15`) as (column, value)."""
    column, sep, value = str(held).partition("=")
    if not sep or column not in PLAN_COLUMNS or not value:
        raise ValueError(f"a held-out value is COLUMN=VALUE with COLUMN one of "
                         f"{', '.join(PLAN_COLUMNS)}, got {held!r}")
    return column, value


def held_name(held: str) -> str:
    """A folder name for a held-out value: `altitude=100` -> `altitude-100`."""
    column, value = parse_held(held)
    return f"{column}-{value}"


def flight_plans(labelled: pd.DataFrame, column: str) -> pd.DataFrame:
    """One row per flight with its plan value in `column`: from the labelled steps (speed,
    altitude, payload), or, for the date, from data/raw/parameters.csv."""
    plans = labelled[["flight"]].drop_duplicates().reset_index(drop=True)
    if column in labelled.columns:
        return plans.merge(labelled[["flight", column]].drop_duplicates("flight"), on="flight")
    params = pd.read_csv(resolve("data/raw/parameters.csv"), usecols=["flight", column])
    return plans.merge(params, on="flight", how="left")


def _matches(values: pd.Series, value: str) -> np.ndarray:
    try:
        return np.isclose(values.astype(float).to_numpy(), float(value))
    except (TypeError, ValueError):
        return (values.astype(str) == value).to_numpy()


def leave_value_out(plans: pd.DataFrame, column: str, value: str,
                    fractions: Mapping[str, float], seed: int) -> dict[str, list[int]]:
    """Every flight whose plan `column` is `value` into test; the others into train and
    validation by the train and val fractions (shuffled with `seed`)."""
    held = _matches(plans[column], value)
    if not held.any():
        raise ValueError(f"no flight has {column} = {value} (values: "
                         f"{sorted(plans[column].dropna().astype(str).unique())})")
    rest = np.sort(plans.loc[~held, "flight"].astype(int).to_numpy())
    if len(rest) < 2:
        raise ValueError(f"holding out {column} = {value} leaves {len(rest)} flights to train on")
    rest = rest[np.random.default_rng(seed).permutation(len(rest))]
    share = fractions["val"] / (fractions["train"] + fractions["val"])
    n_val = min(max(1, int(round(len(rest) * share))), len(rest) - 1)
    out = {"train": rest[n_val:], "val": rest[:n_val],
           "test": plans.loc[held, "flight"].astype(int).to_numpy()}
    return {s: sorted(int(f) for f in out[s]) for s in SPLITS}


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
                               f"leave {held} out", EXPERIMENT,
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
