"""Fit the state and anticipation forests as the evaluation does, at several sizes, and score them
on the validation windows: how `evaluate.baselines.forest_trees` was chosen (BENCHMARKS.md).

    python scripts/score_forests.py [--trees 100 50] [--max-samples 0.5]

Run in a project root after `make repro` (it reads models/model.ckpt and data/windows). Each
forest is fitted on the evaluation's training windows (`evaluate.baselines.max_windows`, seeded,
and their mirror images) and timed; it prints the fit seconds and the macro F1 of the states at t
and at each anticipation horizon. Never the test flights.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import yaml
from sklearn.metrics import f1_score

from mlfst import kinematics as kin
from mlfst.data.windows import load_split
from mlfst.evaluation.baselines import predictors as bl
from mlfst.evaluation.baselines.suite import Geometry, TrainingWindows, _sample, can_mirror
from mlfst.evaluation.scoring import anticipation as ant
from mlfst.model.module import load_model


def macro_f1(labels: np.ndarray, probs: np.ndarray) -> float:
    return round(float(f1_score(labels, (probs >= 0.5).astype(int), average="macro",
                                zero_division=0)), 4)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trees", type=int, nargs="+", default=[100, 50])
    parser.add_argument("--max-samples", type=float, default=None,
                        help="also try the largest --trees with this bootstrap share")
    args = parser.parse_args()
    cfg = yaml.safe_load(Path("params.yaml").read_text())
    b, seed = cfg["evaluate"]["baselines"], int(cfg["seed"])
    geo = Geometry.of_model(load_model(Path("models/model.ckpt")))
    train, val = load_split(Path("data/windows/train")), load_split(Path("data/windows/val"))
    steps = list(kin.horizon_steps(cfg["evaluate"]["horizons_s"], geo.hz, geo.hs).values())
    mirror = can_mirror(geo.scaling, b)
    tr = TrainingWindows.of(train, _sample(train["ends"], int(b["max_windows"]), seed), geo.ws,
                            geo.hs, geo.hz, geo.scaling, geo.target, steps, mirror)
    va = TrainingWindows.of(val, np.asarray(val["ends"]), geo.ws, geo.hs, geo.hz, geo.scaling,
                            geo.target, steps, False)
    x, x_val = bl.window_summary_features(tr.x), bl.window_summary_features(va.x)
    ahead = ant.future_labels(np.asarray(train["labels"]), tr.ends, geo.ahead_steps)
    if mirror:   # the mirror images' future labels are the windows' own, as in the suite
        ahead = np.concatenate([ahead, ahead])
    ahead_val = ant.future_labels(np.asarray(val["labels"]), va.ends, geo.ahead_steps)
    print(f"{len(x)} training windows, {len(x_val)} validation windows, {x.shape[1]} features")
    sizes = [(n, None) for n in args.trees]
    if args.max_samples is not None:
        sizes.append((max(args.trees), args.max_samples))
    for trees, share in sizes:
        kw = {"n_estimators": trees, "max_windows": None, "max_samples": share}
        start = time.perf_counter()
        state = bl.fit_state_forest(x, tr.labels, seed, **kw)
        state_s = time.perf_counter() - start
        start = time.perf_counter()
        future = bl.fit_anticipation_forest(x, ahead, seed, **kw)
        future_s = time.perf_counter() - start
        probs = bl.predict_anticipation_forest(future, x_val, len(geo.ahead_steps))
        per_horizon = [macro_f1(ahead_val[:, i], probs[:, i]) for i in range(probs.shape[1])]
        print(f"{trees} trees, max_samples {share}: state fit {state_s:.1f} s, macro F1 "
              f"{macro_f1(va.labels, bl.predict_state_forest(state, x_val))}; anticipation fit "
              f"{future_s:.1f} s, macro F1 per horizon {per_horizon}")


if __name__ == "__main__":
    main()
