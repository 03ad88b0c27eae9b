"""The pipeline's files that the evaluation stages read (the DVC paths, through
`mlfst.paths.resolve`): the windows and their splits, the labelled steps' flight plans, the
test flights, and baselines fitted on the pipeline's own windows for any model trained on them.

Owns: `default_splits`, `labelled_parameters`, `test_steps`, `pipeline_suite`,
`training_twins`. Only stage modules import it (the rule in `mlfst.evaluation`).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping
from typing import Any

import numpy as np
import pandas as pd
import pyarrow.parquet as pq

from mlfst.data.windows import Scaling, calibration_dir, load_split
from mlfst.evaluation.baselines.reference import ValidationReference, reference_of
from mlfst.evaluation.baselines.suite import BaselineSuite, fit_suite
from mlfst.evaluation.protocols.score import FLIGHT_PARAMETERS, flight_parameters
from mlfst.model.module import MLFSTModule
from mlfst.paths import resolve

log = logging.getLogger(__name__)


def default_splits() -> dict[str, dict[str, np.ndarray]]:
    """The windows stage's train, val, test and calibration windows (data/windows)."""
    windows = resolve("data/windows")
    splits = {name: load_split(windows / name) for name in ("train", "val", "test")}
    splits["calib"] = load_split(calibration_dir(windows))
    return splits


def test_steps() -> pd.DataFrame:
    """The labelled steps of the default split's test flights (the protocols' streams are built
    from them)."""
    test_flights = json.loads(resolve("data/splits/splits.json").read_text())["test"]
    return pd.read_parquet(resolve("data/labelled/steps.parquet"),
                           filters=[("flight", "in", list(test_flights))])


def labelled_parameters() -> pd.DataFrame | None:
    """Each labelled flight's planned speed, altitude and payload, when known."""
    path = resolve("data/labelled/steps.parquet")
    cols = ["flight", *FLIGHT_PARAMETERS]
    if not path.exists():
        return None
    available = set(pq.read_schema(path).names)
    return flight_parameters(pd.read_parquet(path, columns=[c for c in cols if c in available]))


def flight_fingerprints(steps: pd.DataFrame) -> pd.DataFrame:
    """Per flight: its first fix (lat, lon, alt), rounded, and its duration: what identifies a
    flight whatever its file is called."""
    g = steps.sort_values(["flight", "t"]).groupby("flight")
    first = g[["lat", "lon", "alt"]].first().round({"lat": 7, "lon": 7, "alt": 2})
    first["duration_s"] = (g["t"].last() - g["t"].first()).round(1)
    return first


def training_twins(steps: pd.DataFrame) -> dict[int, int]:
    """The flights of `steps` that are training flights of the pipeline (same first fix and
    duration), as {flight of steps: training flight}; empty when the pipeline has no split."""
    labelled, splits = resolve("data/labelled/steps.parquet"), resolve("data/splits/splits.json")
    if not (labelled.exists() and splits.exists()):
        return {}
    train = json.loads(splits.read_text())["train"]
    known = flight_fingerprints(pd.read_parquet(
        labelled, columns=["flight", "t", "lat", "lon", "alt"], filters=[("flight", "in", train)]))
    mine = flight_fingerprints(steps)
    index = {tuple(r): f for f, r in zip(known.index, known.to_numpy(), strict=True)}
    return {int(f): int(index[tuple(r)]) for f, r in zip(mine.index, mine.to_numpy(),
                                                         strict=True) if tuple(r) in index}


def pipeline_suite(module: MLFSTModule, cfg: Mapping[str, Any],
                   ) -> tuple[BaselineSuite, ValidationReference] | None:
    """Baselines fitted on the pipeline's training windows, with the validation reference,
    when they exist and were scaled like the model's inputs (the model is the pipeline's, or
    trained on the same windows)."""
    windows = resolve("data/windows")
    if not (windows / "train" / "ends.npy").exists():
        log.warning("no pipeline windows (data/windows): only constant velocity is compared")
        return None
    scaling = Scaling.from_dict(module.hparams.scaling)
    if json.loads((windows / "scaling.json").read_text()) != scaling.to_dict():
        log.warning("the model was not trained on data/windows: only constant velocity is "
                    "compared")
        return None
    splits = {name: load_split(windows / name) for name in ("train", "val")}
    calib = load_split(calibration_dir(windows))
    return fit_suite(module, splits, cfg), reference_of(module, calib, cfg)
