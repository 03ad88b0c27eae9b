"""The protocols whose windows are streams built from the test flights (joined mid-air, hover
hold, another pack, a low take-off: `base.PROTOCOLS` entries with a `stream`), run on the one
code path: the model and every baseline on every window of the built streams
(`evaluate_stream`, which is `score.evaluate_windows`), summarised by `base.summary`.

The baselines are those fitted for the default split (on its training flights), as the model
was trained there. Owns: `evaluate_stream`, `run_streams`, and `transformed_flights` (each
flight turned about its take-off point, half of them mirrored), which is no protocol: a model on
heading-frame inputs is invariant to the turn by construction, and the mirror tests the mirror
augmentation. The test suite checks both (tests/test_generalise.py).
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from typing import Any

import numpy as np
import pandas as pd

from mlfst.data.windows import flight_windows
from mlfst.evaluation.baselines.reference import ValidationReference
from mlfst.evaluation.baselines.suite import BaselineSuite
from mlfst.evaluation.protocols.base import PROTOCOLS, summary
from mlfst.evaluation.protocols.score import evaluate_windows
from mlfst.evaluation.result import Evaluation
from mlfst.kinematics import turn_flight
from mlfst.model.module import MLFSTModule

log = logging.getLogger(__name__)


def evaluate_stream(module: MLFSTModule, suite: BaselineSuite, steps: pd.DataFrame,
                    cfg: Mapping[str, Any], params: pd.DataFrame | None = None,
                    reference: ValidationReference | None = None) -> Evaluation:
    """The model and every baseline on every window of the flights of `steps`."""
    arrays = flight_windows(steps, sorted(steps["flight"].unique()), suite.scaling.channels,
                            suite.ws, suite.hs)
    return evaluate_windows(module, arrays, arrays["ends"], suite.scaling, cfg["evaluate"],
                            suite, params, seed=int(cfg["seed"]), progress=False,
                            reference=reference)


def run_streams(module: MLFSTModule, suite: BaselineSuite, test_steps: pd.DataFrame,
                cfg: Mapping[str, Any], params: pd.DataFrame | None = None,
                reference: ValidationReference | None = None) -> dict[str, Any]:
    """Every protocol with a stream, on the test flights' labelled steps: its summary and what
    each stream is (settings: evaluate.protocols.<name>)."""
    settings = cfg["evaluate"]["protocols"]
    out = {}
    for name, protocol in PROTOCOLS.items():
        if protocol.stream is None:
            continue
        log.info("protocol %s", name)
        made, done = protocol.stream(test_steps, int(cfg["seed"]), suite.hz,
                                     dict(settings[name]))
        results = evaluate_stream(module, suite, made, cfg, params, reference)
        out[name] = {**summary(results), "streams": done}
    return out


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
