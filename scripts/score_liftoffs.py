"""A trained model on lift-off windows, against constant velocity: what it predicts while the
drone climbs away from the ground. Every R1 take-off climbs on to a cruise altitude of 21 m or
more, so the model has only ever seen a lift-off go on climbing; another mission may level off
a few metres up.

    [MLFST_ROOT=<root>] python scripts/score_liftoffs.py [--flights DIR] [--model PATH]

A lift-off window: the drone climbs faster than 0.3 m/s at t, and at t it is 0.2 to 3 m above
the window's first step. Without --flights, the windows of the root's validation flights (R1);
with --flights, every window of the folder's flights (CMU CSVs or autopilot logs, any site),
prepared and labelled as `mlfst evaluate --flights` prepares them. Prints one JSON object: the
windows and flights, the mean vertical displacement 3 s ahead (flown, the model's, constant
velocity's) and the mean 3-D error at t+1 / t+2 / t+3 s of the model and of constant velocity.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pandas as pd

from mlfst.data.labels import label_steps
from mlfst.data.prepare import prepare_checked
from mlfst.data.validate import FlightRules
from mlfst.data.windows import Scaling, flight_windows, future_displacement
from mlfst.kinematics import constant_velocity
from mlfst.model.module import load_model
from mlfst.model.predict import forecast_windows
from mlfst.paths import resolve

CLIMB_MPS = 0.3
ABOVE_START_M = (0.2, 3.0)
HORIZONS_S = (1, 2, 3)


def folder_steps(folder: Path, cfg: dict) -> pd.DataFrame:
    rules = FlightRules.from_config(cfg, use_site=False)
    steps = prepare_checked(folder, cfg["data"], routes=None, rules=rules).steps
    return label_steps(steps, float(cfg["data"]["resample_hz"]), cfg["labels"])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.partition("\n\n")[0])
    p.add_argument("--flights", type=Path, default=None)
    p.add_argument("--model", default=None)
    args = p.parse_args()
    module = load_model(args.model or resolve("models/model.ckpt"))
    hp, cfg = module.hparams, dict(module.hparams.config)
    scaling = Scaling.from_dict(hp.scaling)
    if args.flights is None:
        flights = json.loads(resolve("data/splits/splits.json").read_text())["val"]
        steps = pd.read_parquet(resolve("data/labelled/steps.parquet"),
                                filters=[("flight", "in", flights)])
    else:
        steps = folder_steps(args.flights, cfg)
    arrays = flight_windows(steps, sorted(steps["flight"].unique()), scaling.channels, hp.ws,
                            hp.hs)
    ends = np.asarray(arrays["ends"])
    pos = np.asarray(arrays["pos"])
    above = pos[ends, 2] - pos[ends - hp.ws + 1, 2]
    lift = ((np.asarray(arrays["vel"])[ends, 2] > CLIMB_MPS) & (above > ABOVE_START_M[0])
            & (above < ABOVE_START_M[1]))
    ends = ends[lift]
    if len(ends) == 0:
        print(json.dumps({"windows": 0}))
        return
    f = forecast_windows(module, arrays, ends, scaling, progress=False)
    flown = future_displacement(arrays, ends, hp.hs)
    cv = constant_velocity(np.asarray(arrays["vel"][ends], np.float64), hp.hs, hp.hz)
    steps_at = [round(h * hp.hz) - 1 for h in HORIZONS_S]
    last = steps_at[-1]

    def error(pred: np.ndarray) -> list[float]:
        e = np.linalg.norm(pred - flown, axis=-1)
        return [round(float(e[:, k].mean()), 3) for k in steps_at]

    print(json.dumps({
        "windows": int(len(ends)), "flights": int(len(np.unique(arrays["flight"][ends]))),
        "dz_3s_m": {"flown": round(float(flown[:, last, 2].mean()), 2),
                    "model": round(float(f.disp[:, last, 2].mean()), 2),
                    "constant_velocity": round(float(cv[:, last, 2].mean()), 2)},
        "error_m": {"model": error(f.disp), "constant_velocity": error(cv)},
    }))


if __name__ == "__main__":
    main()
