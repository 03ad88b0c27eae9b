"""A trained model's prediction regions on the validation windows: the flights that choose the
checkpoint, never those that calibrate the regions, never the test flights.

    [MLFST_ROOT=<root>] python scripts/score_regions.py [--levels 0.90 0.91 0.92]

For each calibrated level: coverage (the share of windows whose flown position lies inside the
region) on all windows, on transition windows (the state changes within the longest horizon)
and on airborne windows at 9 m/s or faster, the worst flight's, and the mean radius over the
mean error, at t+1 / t+2 / t+3 s. At the configured level (`evaluate.region_level`) also the
online regions as the monitor gives them (`evaluate.online_gamma`): with one scale per drone
(one cell) and with one per drone and calibration cell, each two-sided and floored at the
calibrated radius (`regions.online_step`; the default: per drone and cell, floored at 0), and
per drone and cell floored at 0.90x and 0.82x the calibrated radius. One JSON object per line.
This is how the online rule was chosen, and what a user who wants transition windows covered
pays for a higher `--level` (BENCHMARKS.md).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Mapping
from typing import Any

import numpy as np

from mlfst.config import as_dict, load_params
from mlfst.data.windows import Scaling, future_displacement, load_split
from mlfst.evaluation.scoring.anticipation import transition_windows
from mlfst.model.module import load_model
from mlfst.model.predict import forecast_windows
from mlfst.paths import resolve
from mlfst.regions import replay_online

HORIZONS_S = (1.0, 2.0, 3.0)
FAST_MPS = 9.0


def summary(errors: np.ndarray, radius: np.ndarray, groups: Mapping[str, np.ndarray],
            flights: np.ndarray, steps: list[int]) -> dict[str, Any]:
    covered = errors <= radius
    out: dict[str, Any] = {name: [round(float(covered[m][:, k].mean()), 3) for k in steps]
                           for name, m in groups.items()}
    ids = np.unique(flights)
    out["worst_flight"] = [round(min(float(covered[flights == f][:, k].mean()) for f in ids), 3)
                           for k in steps]
    out["radius_over_error"] = [round(float(radius[:, k].mean() / errors[:, k].mean()), 2)
                                for k in steps]
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.partition("\n\n")[0])
    p.add_argument("--levels", type=float, nargs="+", default=[0.90, 0.91, 0.92, 0.93])
    args = p.parse_args()
    cfg = as_dict(load_params())["evaluate"]
    level, gamma = float(cfg["region_level"]), float(cfg["online_gamma"])
    module = load_model(resolve("models/model.ckpt"))
    hp, regions = module.hparams, module.regions
    val = {k: np.asarray(v) for k, v in load_split(resolve("data/windows/val")).items()}
    ends = val["ends"]
    f = forecast_windows(module, val, ends, Scaling.from_dict(hp.scaling), progress=False)
    errors = np.linalg.norm(f.disp - future_displacement(val, ends, hp.hs), axis=-1)
    steps = [round(h * hp.hz) - 1 for h in HORIZONS_S]
    flights = val["flight"][ends]
    groups = {"all": np.ones(len(ends), bool),
              "transition": transition_windows(val["labels"], ends, hp.hs),
              f"airborne_{FAST_MPS:g}mps_up": val["airborne"][ends]
              & (f.speed >= FAST_MPS)}
    print(json.dumps({"windows": int(len(ends)), "flights": int(len(np.unique(flights)))}))
    for lv in args.levels:
        print(json.dumps({"regions": "calibrated", "level": lv,
                          **summary(errors, f.radius(regions, lv), groups, flights, steps)}))
    base, cells = f.radius(regions, level), f.cells(regions)
    grid = np.round(val["t"][ends] * hp.hz).astype(np.int64)
    rules = [("drone", None, -np.inf), ("drone_and_cell", cells, -np.inf),
             ("drone", None, 0.0), ("drone_and_cell", cells, -0.2),
             ("drone_and_cell", cells, -0.1), ("drone_and_cell", cells, 0.0)]
    for keyed, key_cells, floor in rules:
        online = base.copy()
        for k in steps:
            online[:, k] = replay_online(base[:, k], errors[:, k], flights, grid, k + 1,
                                         1.0 - level, gamma, key_cells, floor)
        print(json.dumps({"regions": f"online per {keyed}", "level": level, "gamma": gamma,
                          "log_scale_floor": None if np.isinf(floor) else floor,
                          **summary(errors, online, groups, flights, steps)}))


if __name__ == "__main__":
    main()
