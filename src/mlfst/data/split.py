"""Stage `split`: flights (never windows) into train, validation and test, seeded; the validation
flights then into a checkpoint part (`val`: early stopping, checkpoint selection) and a
calibration part (`calib`: the conformal regions and the onset thresholds), so that the flights
that calibrate never chose the checkpoint."""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd

from mlfst import atomic
from mlfst.paths import resolve

log = logging.getLogger(__name__)

SPLITS = ("train", "val", "test")
CALIB = "calib"   # the validation flights that calibrate, apart from those that chose the model


def split_flights(flights: Sequence[int], fractions: Mapping[str, float],
                  seed: int) -> dict[str, list[int]]:
    """Shuffle the flight ids with `seed` and cut them by the train/val/test fractions.

    Each set gets at least one flight when there are three or more.
    """
    ids = np.array(sorted(set(int(f) for f in flights)))
    total = sum(fractions[s] for s in SPLITS)
    if total <= 0:
        raise ValueError(f"split fractions must add up to a positive number, got {fractions}")
    if len(ids) < 3:
        raise ValueError(f"need at least 3 flights to split into {SPLITS}, got {len(ids)}")
    rng = np.random.default_rng(seed)
    ids = ids[rng.permutation(len(ids))]
    n_val = max(1, int(round(len(ids) * fractions["val"] / total)))
    n_test = max(1, int(round(len(ids) * fractions["test"] / total)))
    n_train = len(ids) - n_val - n_test
    if n_train < 1:
        raise ValueError(f"{len(ids)} flights leave none for training with {fractions}")
    parts = np.split(ids, [n_train, n_train + n_val])
    return {s: sorted(p.tolist()) for s, p in zip(SPLITS, parts, strict=True)}


CONFIGURATION = ("speed", "payload", "altitude")  # a flight's plan, from parameters.csv


def split_configurations(plans: pd.DataFrame, fractions: Mapping[str, float],
                         seed: int) -> dict[str, list[int]]:
    """Leave-configuration-out: whole configurations (planned speed x payload x altitude) into
    train, validation and test, so that no test flight's plan is flown in training.

    `plans` has one row per flight: `flight` and the CONFIGURATION columns. Configurations are
    shuffled with `seed` and handed out in turn to whichever set is furthest below its share of
    the flights.
    """
    missing = [c for c in ("flight", *CONFIGURATION) if c not in plans.columns]
    if missing:
        raise ValueError(f"leave-configuration-out needs the flights' {missing} "
                         "(parameters.csv)")
    per_flight = plans.drop_duplicates("flight")
    groups = [sorted(g["flight"].astype(int).tolist())
              for _, g in per_flight.groupby(list(CONFIGURATION), dropna=False)]
    if len(groups) < 3:
        raise ValueError(f"need at least 3 configurations to split into {SPLITS}, "
                         f"got {len(groups)}")
    total = sum(fractions[s] for s in SPLITS)
    target = {s: fractions[s] / total * len(per_flight) for s in SPLITS}
    order = np.random.default_rng(seed).permutation(len(groups))
    out: dict[str, list[int]] = {s: [] for s in SPLITS}
    # every set gets one configuration first, then the one furthest below its share takes the next
    for i, g in enumerate(order):
        name = SPLITS[i] if i < len(SPLITS) else min(
            SPLITS, key=lambda s: len(out[s]) / target[s] if target[s] else np.inf)
        out[name] += groups[g]
    return {s: sorted(v) for s, v in out.items()}


def with_calibration(splits: Mapping[str, Sequence[int]], share: float,
                     seed: int) -> dict[str, list[int]]:
    """`splits` with `share` of its validation flights moved to `calib` (seeded, at least one
    and at least one left), train and test untouched; share 0 (or one validation flight) keeps
    them all in `val`, which then calibrates too."""
    out = {s: sorted(int(f) for f in v) for s, v in splits.items()}
    val = np.array(out["val"])
    if not 0.0 <= share < 1.0:
        raise ValueError(f"split.calibrate is a share of the validation flights in [0, 1), "
                         f"got {share}")
    if share == 0 or len(val) < 2:
        return out
    n = min(len(val) - 1, max(1, int(round(len(val) * share))))
    order = val[np.random.default_rng([seed, 1]).permutation(len(val))]
    out["val"], out[CALIB] = sorted(order[n:].tolist()), sorted(order[:n].tolist())
    return out


def calibration_share(split_cfg: Mapping[str, Any]) -> float:
    return float(split_cfg.get("calibrate", 0.0) or 0.0)


def run(cfg: Mapping[str, Any]) -> dict[str, list[int]]:
    flights = pd.read_parquet(resolve("data/labelled/steps.parquet"), columns=["flight"])
    seed = int(cfg["split"]["seed"])
    splits = with_calibration(split_flights(flights["flight"].unique(), cfg["split"], seed),
                              calibration_share(cfg["split"]), seed)
    atomic.write_json(resolve("data/splits/splits.json"), splits)
    log.info("split flights: %s", {s: len(v) for s, v in splits.items()})
    return splits
