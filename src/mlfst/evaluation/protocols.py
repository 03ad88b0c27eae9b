"""The evaluate stage's generalisation protocols: the model and every baseline on streams built
from the test flights (`mlfst.data.streams`), and the leave-one-value-out stage's figures
gathered beside them (`mlfst.evaluation.leave_out`).

Every protocol is scored with `evaluate.evaluate_windows`: every predictor on exactly the same
windows, paired flight-bootstrap intervals, all and airborne windows. The baselines are those
fitted for the default split (on its training flights), as the model was trained there.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Mapping
from typing import Any

import pandas as pd

from mlfst.data import streams
from mlfst.data.windows import flight_windows
from mlfst.evaluation import forecasts, generalise
from mlfst.evaluation.baseline_suite import BaselineSuite
from mlfst.evaluation.evaluate import evaluate_windows
from mlfst.evaluation.result import Evaluation
from mlfst.model.module import MLFSTModule
from mlfst.paths import resolve

log = logging.getLogger(__name__)

Stream = Callable[[pd.DataFrame, int, float, Mapping[str, Any]],
                  tuple[pd.DataFrame, list[dict[str, Any]]]]

# protocol -> how its test streams are made from the test flights' steps (seed, hz, settings)
STREAMS: dict[str, Stream] = {
    "joined_midair": lambda s, seed, hz, p: streams.joined_midair(s, seed, **p),
    "hover_hold": lambda s, seed, hz, p: streams.hover_hold(s, seed, hz, **p),
    "another_pack": lambda s, seed, hz, p: streams.another_pack(s, seed, **p),
}


def evaluate_stream(module: MLFSTModule, suite: BaselineSuite, steps: pd.DataFrame,
                    cfg: Mapping[str, Any], params: pd.DataFrame | None = None,
                    reference: forecasts.ValidationReference | None = None) -> Evaluation:
    """The model and every baseline on every window of the flights of `steps`."""
    hp = module.hparams
    arrays = flight_windows(steps, sorted(steps["flight"].unique()), suite.scaling.channels,
                            hp.ws, hp.hs)
    return evaluate_windows(module, arrays, arrays["ends"], suite.scaling, cfg["evaluate"],
                            suite, params, seed=int(cfg["seed"]), progress=False,
                            reference=reference)


def evaluate_protocols(module: MLFSTModule, suite: BaselineSuite, test_flights: list[int],
                       cfg: Mapping[str, Any], params: pd.DataFrame | None = None,
                       reference: forecasts.ValidationReference | None = None,
                       ) -> dict[str, Any]:
    """Every protocol of STREAMS on the test flights: its summary and what each stream is."""
    steps = pd.read_parquet(resolve("data/labelled/steps.parquet"),
                            filters=[("flight", "in", list(test_flights))])
    settings = cfg["evaluate"].get("protocols", {})
    out = {}
    for name, make in STREAMS.items():
        log.info("protocol %s", name)
        made, done = make(steps, int(cfg["seed"]), float(module.hparams.hz),
                          dict(settings.get(name, {})))
        results = evaluate_stream(module, suite, made, cfg, params, reference)
        out[name] = {**generalise.summary(results), "streams": done}
    return out


def protocols(default: Evaluation, built: Mapping[str, Any]) -> dict[str, Any]:
    """The generalisation protocols side by side: the default split, the streams built from
    its test flights, and leave-one-value-out from its own stage."""
    out = {"default": generalise.summary(default), **built}
    held = resolve("reports/leave_out/results.json")
    if held.exists():
        result = json.loads(held.read_text())
        if "skipped" in result:
            log.warning("leave %s out was skipped: %s", result["held"], result["skipped"])
        else:
            out["leave_out"] = result
    else:
        log.warning("no reports/leave_out/results.json: run the leave-out stage")
    return out
