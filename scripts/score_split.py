"""A trained model's errors on one split's windows, model only (no baselines): the figures the
evaluate stage reports for the model, without fitting its baselines or building its protocols.

    [MLFST_ROOT=<root>] python scripts/score_split.py [--split test] [--model PATH]

The windows are built from the root's labelled steps and split (`data/labelled`,
`data/splits`) with the model's own input channels, every window (stride 1), so a model of
another feature set (the portable model, models_portable/model.ckpt) is scored on the same
windows as the default.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import pandas as pd

from mlfst.data.batches import Scaling
from mlfst.data.windows import flight_windows
from mlfst.evaluation.protocols.score import evaluate_windows
from mlfst.evaluation.stages.inputs import labelled_parameters
from mlfst.model.module import load_model
from mlfst.paths import resolve


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.partition("\n\n")[0])
    p.add_argument("--split", default="test")
    p.add_argument("--model", default=None)
    args = p.parse_args()
    module = load_model(args.model or resolve("models/model.ckpt"))
    cfg, hp = module.hparams.config, module.hparams
    scaling = Scaling.from_dict(hp.scaling)
    flights = json.loads(resolve("data/splits/splits.json").read_text())[args.split]
    steps = pd.read_parquet(resolve("data/labelled/steps.parquet"),
                            filters=[("flight", "in", flights)])
    split = flight_windows(steps, sorted(flights), scaling.channels, hp.ws, hp.hs, stride=1)
    res = evaluate_windows(module, split, np.asarray(split["ends"]), scaling, cfg["evaluate"],
                           None, labelled_parameters(), seed=int(cfg["seed"]), progress=False)
    model = res.trajectory["model"]
    out = {"windows": int(len(split["ends"]))}
    for subset in ("all", "airborne"):
        out[subset] = {h: round(float(model[subset]["3d"][h]["mean"]), 3)
                       for h in res.horizon_steps}
    out["f1_macro"] = round(float(res.states["macro"]["f1"]), 3)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
