"""Stage `portable-train`: the portable model, for logs without a battery monitor or an
anemometer (most PX4 and ArduPilot logs).

The default model with the inputs that read the battery or the wind left out
(`choice.portable_features`: the default's `windows.features` minus `wind_x`, `wind_y`,
`wind_speed`, `battery_current_rel`, `battery_voltage_rel`), everything else the default's:
the same labelled steps, split, windows settings, network, training and calibration. Its windows
are built in a temporary folder (the steps stored per split are the channels its features
need) and its checkpoint goes to models_portable/model.ckpt, where `mlfst evaluate --flights`,
`monitor` and `live` find it for such logs (`mlfst.choice`). `experiment=portable` is the same
model as a whole-pipeline variant.
"""

from __future__ import annotations

import copy
import json
import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import pandas as pd

from mlfst.choice import portable_features
from mlfst.model.train import train_in_scratch
from mlfst.paths import resolve

log = logging.getLogger(__name__)

def portable_config(cfg: Mapping[str, Any]) -> dict[str, Any]:
    """The configuration with the portable model's input features."""
    out = copy.deepcopy(dict(cfg))
    out["windows"] = {**out["windows"], "features": portable_features(cfg["windows"]["features"])}
    return out


def train_portable(cfg: Mapping[str, Any], out_dir: Path) -> dict[str, Any]:
    """Windows of the pipeline's split with the portable features, and the model trained on
    them: out_dir/model.ckpt and train.json."""
    pcfg = portable_config(cfg)
    labelled = pd.read_parquet(resolve("data/labelled/steps.parquet"))
    splits = json.loads(resolve("data/splits/splits.json").read_text())
    log.info("portable model: features %s", pcfg["windows"]["features"])
    return train_in_scratch(pcfg, labelled, splits, out_dir, "portable-train", "portable model",
                            cfg["mlflow"]["experiments"]["portable"])


def run(cfg: Mapping[str, Any]) -> dict[str, Any]:
    return train_portable(cfg, resolve("models_portable"))
