"""Generalisation protocols: does a predictor know how drones move, or where R1 goes?

Every R1 flight flies one triangle from one site, and 53 of its 61 plans (speed x payload x
altitude) are flown three times, so a random split by flight puts a twin of most test flights in
training. Two protocols take that away, and every baseline is scored on the same windows:

- transformed test flights (`transformed_flights`, in the evaluate stage): each test flight
  turned about its take-off point by a seeded random heading, half of them mirrored as well.
  The drone's motion is the same; only the route's place and sense on the ground change, so a
  predictor that memorised the route shows it. The default model's heading-frame inputs make it
  exactly invariant to the turn; to the mirror it is invariant only as far as its training
  (mirrored windows) made it.
- leave-configuration-out (stage `lco`): a model trained and evaluated on a split where no test
  flight's plan is flown in training (`split.split_configurations`).
"""

from __future__ import annotations

import logging
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import mlflow
import numpy as np
import pandas as pd

from mlfst import atomic, tracking
from mlfst.kinematics import turn_flight
from mlfst.paths import resolve
from mlfst.split import SPLITS, split_configurations
from mlfst.windows import build_windows, load_split, save_windows, split_arrays, window_ends

log = logging.getLogger(__name__)

PROTOCOLS = {
    "default": "R1 test flights, split by flight",
    "transformed": "R1 test flights turned (and half mirrored)",
    "lco": "leave-configuration-out",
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


def windowed(steps: pd.DataFrame, channels: list[str], ws: int, hs: int,
             stride: int = 1) -> dict[str, np.ndarray]:
    """The step arrays and window ends of every flight in `steps` (unscaled, like a split)."""
    arrays = split_arrays(steps, sorted(steps["flight"].unique()), channels)
    arrays["ends"] = window_ends(arrays.pop("segment_key"), ws, hs, stride)
    return arrays


def summary(results: Mapping[str, Any]) -> dict[str, Any]:
    """What a protocol reports: windows and flights, every predictor's mean error (all and
    airborne windows), the model minus each baseline with its interval, and the state F1s."""
    traj = results["trajectory"]
    out: dict[str, Any] = {
        "windows": results["windows"], "flights": results["flights"],
        "fde_m": {name: {subset: {h: s["mean"] for h, s in tm[subset]["3d"].items()}
                         for subset in ("all", "airborne")} for name, tm in traj.items()},
        "model_minus": results["intervals"]["trajectory"]["model_minus"],
        "model_minus_airborne": results["intervals"]["trajectory"].get("model_minus_airborne",
                                                                         {}),
        "f1_macro": {"model": results["states"]["macro"]["f1"],
                     **{k: v["macro"]["f1"] for k, v in results["state_baselines"].items()}},
    }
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
    return out


# --------------------------------------------------------------------------------------------
# Stage `lco`
# --------------------------------------------------------------------------------------------


def lco_splits(labelled: pd.DataFrame, cfg: Mapping[str, Any]) -> dict[str, list[int]]:
    plans = labelled.drop_duplicates("flight")
    return split_configurations(plans, cfg["split"], int(cfg["split"]["seed"]))


def run(cfg: Mapping[str, Any]) -> dict[str, Any]:
    """Train the default model on a leave-configuration-out split and evaluate it, with every
    baseline, on its test flights: models/lco/, reports/lco/metrics.json."""
    # imported here: evaluate imports this module for the transformed protocol
    from mlfst.evaluate import evaluate_test, labelled_parameters
    from mlfst.model import load_model
    from mlfst.train import train_best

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
        with tracking.mlflow_run("lco", config=cfg, run_name="leave-configuration-out") as run_:
            mlflow.set_tag("protocol", "lco")
            train_best(cfg, windows_dir, ckpt, out_dir, run_.info.run_id)
            module = load_model(out_dir / "model.ckpt")
            arrays = {s: load_split(windows_dir / s) for s in SPLITS}
            results = evaluate_test(module, arrays, cfg, labelled_parameters())
            s = summary(results)
            mlflow.log_metrics(headline("lco", s))
    atomic.write_json(out_dir / "splits.json", splits)
    atomic.write_json(resolve("reports/lco/metrics.json"), {"splits": {
        k: len(v) for k, v in splits.items()}, **s})
    return s
