"""Score a trained variant on flights that never choose anything final: never the test flights.

    python scripts/score_variant.py ROOT [--data DATA_ROOT] [--no-still | --still LAG LOW HIGH
                                                               LOW_CHANGE HIGH_CHANGE]

ROOT is a project root whose `models/model.ckpt` and `data/windows/{val,calib}` a variant's own
stages wrote (`MLFST_ROOT=ROOT mlfst params OVERRIDES...`, `mlfst windows`, `mlfst train`);
DATA_ROOT (default: ROOT) holds `data/labelled` and `data/splits`. It prints one JSON object:
the model, constant velocity and holding the last position, mean 3-D error in metres at
t+1 / t+2 / t+3 s on all and airborne windows, on the still windows where the fallback acts
(airborne and on the ground), and on the windows still by position alone whose states change
within the horizon (`unmoving_then_changing`), on

- `val`: the validation windows (the flights that choose the checkpoint);
- `calib`: the calibration windows (the flights the regions are calibrated on; stride 1);
- `hover_hold`, `joined_midair`, `low_takeoff`: the protocols' streams (`mlfst.data.streams`)
  built from the validation and calibration flights, windowed at stride 2.

The model is scored with the still-window fallback its checkpoint carries (`windows.still`);
`--no-still` scores the network alone, `--still LAG_S LOW_MPS HIGH_MPS LOW_CHANGE HIGH_CHANGE`
that fallback instead (`kinematics.still_weight`).

This is how a variant's inputs or augmentation are chosen (BENCHMARKS.md); the test flights are
scored only by the pipeline's evaluate stage.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from sklearn.metrics import f1_score

from mlfst.data import streams
from mlfst.data.windows import (
    Scaling,
    flight_windows,
    future_displacement,
    input_index,
    load_split,
)
from mlfst.evaluation.scoring.anticipation import transition_windows
from mlfst.kinematics import constant_velocity, horizon_steps, still_weight
from mlfst.model.module import MLFSTModule, load_model
from mlfst.model.predict import forecast_windows

HORIZONS_S = (1.0, 2.0, 3.0)
SEED = 7


def score(model: MLFSTModule, arrays: Mapping[str, np.ndarray],
          still: Mapping[str, Any] | None) -> dict[str, Any]:
    """Every predictor's error on every window of `arrays` (its `ends`), and the macro F1;
    with `still`, also on the still windows (`kinematics.still_weight` below 1) in the air and
    on the ground."""
    hp = model.hparams
    ends = np.asarray(arrays["ends"])
    steps = list(horizon_steps(HORIZONS_S, hp.hz, hp.hs).values())
    true = future_displacement(arrays, ends, hp.hs)
    forecast = forecast_windows(model, arrays, ends, Scaling.from_dict(hp.scaling),
                                progress=False)
    predictors = {
        "model": forecast.disp,
        "constant_velocity": constant_velocity(np.asarray(arrays["vel"])[ends].astype(float),
                                               hp.hs, hp.hz),
        "hold": np.zeros_like(true),
    }
    airborne = np.asarray(arrays["airborne"])[ends]
    subsets = {"all": np.ones(len(ends), bool), "airborne": airborne}
    if still is not None:
        past = np.asarray(arrays["pos"])[input_index(ends, hp.ws)]
        quiet = still_weight(past, forecast.change, hp.hz, still) < 1
        # still by position alone, whatever the model expects, and a change of state to come:
        # the take-offs that the anticipation head's share keeps from the fallback
        unmoving = still_weight(past, np.zeros(len(ends)), hp.hz, still) < 1
        changing = transition_windows(np.asarray(arrays["labels"]), ends, hp.hs)
        subsets |= {"still_airborne": quiet & airborne, "still_ground": quiet & ~airborne,
                    "unmoving_then_changing": unmoving & changing}
    out: dict[str, Any] = {"windows": {k: int(m.sum()) for k, m in subsets.items()}}
    for name, pred in predictors.items():
        err = np.linalg.norm(pred - true, axis=-1)
        out[name] = {subset: [round(float(err[mask][:, k].mean()), 3) for k in steps]
                     for subset, mask in subsets.items() if mask.any()}
    labels = np.asarray(arrays["labels"])[ends]
    out["f1_macro"] = round(float(f1_score(labels, (forecast.probs >= 0.5).astype(int),
                                           average="macro", zero_division=0)), 4)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("root", type=Path)
    parser.add_argument("--data", type=Path, default=None)
    still = parser.add_mutually_exclusive_group()
    still.add_argument("--no-still", action="store_true")
    still.add_argument("--still", type=float, nargs=5,
                       metavar=("LAG_S", "LOW_MPS", "HIGH_MPS", "LOW_CHANGE", "HIGH_CHANGE"))
    args = parser.parse_args()
    data = args.data or args.root
    model = load_model(args.root / "models/model.ckpt")
    hp = model.hparams
    if args.still:
        hp["still"] = {"lag_s": args.still[0], "speeds_mps": args.still[1:3],
                       "change": args.still[3:]}
    # the still windows are the fallback's (or the checkpoint's) even when it is not applied
    still = hp.get("still")
    if args.no_still:
        hp["still"] = None
    channels = Scaling.from_dict(hp.scaling).channels
    val = {k: np.asarray(v) for k, v in load_split(args.root / "data/windows/val").items()}
    calib = {k: np.asarray(v) for k, v in load_split(args.root / "data/windows/calib").items()}
    result = {"val": score(model, val, still), "calib": score(model, calib, still)}
    splits = json.loads((data / "data/splits/splits.json").read_text())
    flights = splits["val"] + splits.get("calib", [])
    steps = pd.read_parquet(data / "data/labelled/steps.parquet",
                            filters=[("flight", "in", flights)])
    made = {"hover_hold": streams.hover_hold(steps, SEED, hp.hz)[0],
            "joined_midair": streams.joined_midair(steps, SEED)[0],
            "low_takeoff": streams.low_takeoff(steps, SEED)[0]}
    for name, stream in made.items():
        arrays = flight_windows(stream, sorted(stream["flight"].unique()), channels, hp.ws,
                                hp.hs, stride=2)
        result[name] = score(model, arrays, still)
    print(json.dumps(result))


if __name__ == "__main__":
    main()
