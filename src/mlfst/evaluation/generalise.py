"""Generalisation protocols: does a predictor know how drones move, or R1's mission script?

Every R1 flight flies one triangle from one site, and most of its plans are flown three times,
so a random split by flight puts a same-plan twin of every test flight in training, and every
stream starts on the ground, its height above a take-off fix, on one airframe's battery. The
protocols take those away one at a time, and every baseline is scored on the same windows:

- joined mid-air, hover hold, another pack (`mlfst.data.streams`, in the evaluate stage):
  the test flights as a monitor would see them joined in the air with GPS altitude drifting, a
  hover held for minutes, another airframe's battery;
- leave one value out (stages `leave-out-train`, `leave-out`; more in `make studies`): a model
  trained with every flight of one planned altitude, speed or date held out.

`transformed_flights` (each flight turned about its take-off point, half of them mirrored) is
no protocol: a model on heading-frame inputs is invariant to the turn by construction, and the
mirror tests the mirror augmentation. The test suite checks both (tests/test_generalise.py).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
import pandas as pd

from mlfst.evaluation.result import Evaluation
from mlfst.kinematics import turn_flight

PROTOCOLS = {
    "default": "R1 test flights, split by flight",
    "joined_midair": "joined mid-air, altitude drifting",
    "hover_hold": "a hover held for two minutes",
    "another_pack": "another airframe's battery",
    "leave_out": "leave one value out",
}


def transformed_flights(steps: pd.DataFrame, seed: int, mirror_share: float = 0.5,
                        ) -> tuple[pd.DataFrame, list[dict[str, Any]]]:
    """Each flight of `steps` turned by a seeded random heading (uniform in [0, 360) degrees);
    `mirror_share` of them (chosen with the same seed) mirrored first. Returns the steps and
    what was done to each flight."""
    flights = sorted(steps["flight"].unique())
    rng = np.random.default_rng(seed)
    angles = rng.uniform(0.0, 2 * np.pi, len(flights))
    mirrored = np.zeros(len(flights), dtype=bool)
    mirrored[rng.permutation(len(flights))[:int(round(mirror_share * len(flights)))]] = True
    parts, done = [], []
    for f, a, m in zip(flights, angles, mirrored, strict=True):
        parts.append(turn_flight(steps[steps["flight"] == f], float(a), bool(m)))
        done.append({"flight": int(f), "turned_deg": round(float(np.rad2deg(a)), 1),
                     "mirrored": bool(m)})
    return pd.concat(parts, ignore_index=True), done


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
