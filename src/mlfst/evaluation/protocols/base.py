"""The generalisation protocols behind one interface: what each is, where its windows come
from, how each is scored (one code path) and what each reports.

Does a predictor know how drones move, or R1's mission script? Every R1 flight flies one
triangle from one site, and most of its plans are flown three times, so a random split by
flight puts a same-plan twin of every test flight in training, and every stream starts on the
ground, its height above a take-off fix, on one airframe's battery. The protocols take those
away one at a time, and every baseline is scored on the same windows:

- default: the default split's test flights (stage `evaluate`);
- joined mid-air, hover hold, another pack, a low take-off: streams built from the test
  flights (`Protocol.stream`, the transformations of `mlfst.data.streams`; run by
  `streams.run_streams` in stage `evaluate`): the test flights as a monitor would see them
  joined in the air with GPS altitude drifting, a hover held for minutes, another airframe's
  battery, a take-off that levels off a few metres up;
- leave one value out (`leave_out`: the split rule; stages `leave-out-train`, `leave-out`; more
  in `make studies`): a model trained with every flight of one planned altitude, speed or date
  held out.

Every protocol runs on one code path: its windows go through `evaluate_test` (a split) or
`streams.evaluate_stream` (built steps), both `score.evaluate_windows`, and `summary` says what
it reports; `headline` names its MLflow / DVC metrics. Owns: PROTOCOLS, `evaluate_test`,
`summary`, `headline`. Never reads a DVC path nor opens an MLflow run (the stages do).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from mlfst.data import streams
from mlfst.evaluation.baselines.reference import ValidationReference, reference_of
from mlfst.evaluation.baselines.suite import BaselineSuite, fit_suite
from mlfst.evaluation.protocols.score import evaluate_windows
from mlfst.evaluation.result import Evaluation
from mlfst.model.module import MLFSTModule

# how a protocol's test streams are made from the test flights' steps (seed, hz, its settings:
# evaluate.protocols.<name>), returning the steps and what was done to each flight
Stream = Callable[[pd.DataFrame, int, float, Mapping[str, Any]],
                  tuple[pd.DataFrame, list[dict[str, Any]]]]


@dataclass(frozen=True)
class Protocol:
    """One generalisation protocol: its title (the report's words) and where its windows come
    from: a stream built from the test flights (`stream`), or a split (`stream` None)."""

    title: str
    windows: str                  # where its windows come from, in words
    stream: Stream | None = None


PROTOCOLS: dict[str, Protocol] = {
    "default": Protocol("R1 test flights, split by flight",
                        "the default split's test flights (stage evaluate)"),
    "joined_midair": Protocol(
        "joined mid-air, altitude drifting", "streams built from the test flights",
        lambda s, seed, hz, p: streams.joined_midair(s, seed, **p)),
    "hover_hold": Protocol(
        "a hover held for two minutes", "streams built from the test flights",
        lambda s, seed, hz, p: streams.hover_hold(s, seed, hz, **p)),
    "another_pack": Protocol(
        "another airframe's battery", "streams built from the test flights",
        lambda s, seed, hz, p: streams.another_pack(s, seed, **p)),
    "low_takeoff": Protocol(
        "a take-off that levels off low", "streams built from the test flights",
        lambda s, seed, hz, p: streams.low_takeoff(s, seed, **p)),
    "leave_out": Protocol("leave one value out",
                          "its own model and split (stages leave-out-train, leave-out)"),
}


def title(key: str) -> str:
    """A protocol's title, as the report writes it."""
    return PROTOCOLS[key].title if key in PROTOCOLS else key


def evaluate_test(module: MLFSTModule, splits: Mapping[str, Mapping[str, np.ndarray]],
                  cfg: Mapping[str, Any], params: pd.DataFrame | None = None,
                  progress: bool = True, suite: BaselineSuite | None = None,
                  reference: ValidationReference | None = None) -> Evaluation:
    """The model and every baseline (fitted on train, k on val; regions and onset thresholds on
    the calibration flights, else val) on a split's test windows."""
    suite = suite or fit_suite(module, splits, cfg)
    reference = reference or reference_of(module, splits.get("calib", splits["val"]), cfg)
    test = splits["test"]
    return evaluate_windows(module, test, np.asarray(test["ends"]), suite.scaling,
                            cfg["evaluate"], suite, params, seed=int(cfg["seed"]),
                            progress=progress, reference=reference)


def summary(results: Evaluation) -> dict[str, Any]:
    """What a protocol reports: windows and flights, every predictor's mean error (all and
    airborne windows), the model minus each baseline with its interval, the state F1s, every
    region's coverage and mean radius (with intervals) and the anticipation macro F1s."""
    intervals = results.trajectory_intervals
    out = {
        "windows": results.windows, "flights": results.flights,
        "fde_m": {name: {subset: {h: s["mean"] for h, s in tm[subset]["3d"].items()}
                         for subset in ("all", "airborne")}
                  for name, tm in results.trajectory.items()},
        "model_minus": intervals["model_minus"],
        "model_minus_airborne": intervals["model_minus_airborne"],
        "f1_macro": {"model": results.states["macro"]["f1"],
                     **{k: v["macro"]["f1"] for k, v in results.state_baselines.items()}},
    }
    if results.regions is not None:
        out["regions"] = {
            "level": results.regions["level"],
            "predictors": {name: {sub: {h: {k: v[k] for k in ("windows", "coverage", "radius_m",
                                                              "error_m", "radius_over_error")}
                                        for h, v in per_h.items()}
                                  for sub, per_h in subs.items()}
                           for name, subs in results.regions["predictors"].items()},
            # the coverage per flight (evaluation.coverage.per_flight): worst, p10, median
            "per_flight": results.regions.get("per_flight", {})}
    if results.anticipation is not None:
        out["anticipation_f1_macro"] = {
            name: {sub: {h: v["f1_macro"] for h, v in per_h.items()}
                   for sub, per_h in subs.items()}
            for name, subs in results.anticipation["predictors"].items()}
    return out


def headline(protocol: str, s: Mapping[str, Any]) -> dict[str, float]:
    """Flat MLflow / DVC metrics of a protocol: `<protocol>/<predictor>/fde_<h>[_airborne]_m`."""
    out = {}
    for name, subsets in s["fde_m"].items():
        for subset, per_h in subsets.items():
            for h, v in per_h.items():
                suffix = "" if subset == "all" else "_airborne"
                out[f"{protocol}/{name}/fde_{h}{suffix}_m"] = float(v)
    out[f"{protocol}/model/f1_macro"] = float(s["f1_macro"]["model"])
    for sub, per_h in s.get("regions", {}).get("predictors", {}).get("model", {}).items():
        for h, v in per_h.items():
            out[f"{protocol}/model/coverage_{h}_{sub}"] = float(v["coverage"]["estimate"])
            out[f"{protocol}/model/radius_{h}_{sub}_m"] = float(v["radius_m"]["estimate"])
    return out
