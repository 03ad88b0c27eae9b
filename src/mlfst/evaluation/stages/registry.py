"""The registry's aliases: a newly registered model is `champion` when it beats the current
champion on the same test windows, `challenger` otherwise.

The criterion is the model's mean 3-D error at the last horizon (3 s) on all test windows,
lower is better, strictly. Two figures are only compared when they were measured on the same
problem: each version carries a fingerprint of its test windows (`windows_fingerprint`: the
flight of each window and its true future position at that horizon), so the same flights cut
into the same windows with the same truth give the same fingerprint whatever else changed in
the configuration. A champion measured on other windows (another split seed, window size or
data version) is not comparable from logged figures: the new model is then `challenger`, with
the reason on its version, and promoting it is a person's decision (README, Serving).
"""

from __future__ import annotations

import hashlib
import logging
from dataclasses import dataclass

import numpy as np
from mlflow.exceptions import MlflowException
from mlflow.tracking import MlflowClient

log = logging.getLogger(__name__)

CHAMPION, CHALLENGER = "champion", "challenger"
# model version tags
METRIC_TAG, SCORE_TAG, WINDOWS_TAG, REASON_TAG = ("mlfst.score_metric", "mlfst.score",
                                                  "mlfst.test_windows", "mlfst.alias_reason")


@dataclass(frozen=True)
class Score:
    """A model's figure (metres, lower is better), which one, and the windows it was taken on."""

    metric: str
    value: float
    windows: str


def windows_fingerprint(flights: np.ndarray, true_at_horizon: np.ndarray) -> str:
    """A short hash of the test windows: each window's flight and true displacement (metres,
    to the micrometre) at the scored horizon, in window order."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(np.asarray(flights, dtype=np.int64)).tobytes())
    h.update(np.ascontiguousarray(np.round(np.asarray(true_at_horizon, np.float64), 6)).tobytes())
    return h.hexdigest()[:16]


def choose_alias(new: Score, champion: Score | None) -> tuple[str, str]:
    """The alias for a new model, and why."""
    if champion is None:
        return CHAMPION, "no champion yet"
    if (champion.metric, champion.windows) != (new.metric, new.windows):
        return CHALLENGER, (f"not comparable: the champion's {champion.metric} was measured on "
                            f"test windows {champion.windows}, this model's {new.metric} on "
                            f"{new.windows}")
    if new.value < champion.value:
        return CHAMPION, f"{new.metric} {new.value:.3f} m < champion's {champion.value:.3f} m"
    return CHALLENGER, f"{new.metric} {new.value:.3f} m >= champion's {champion.value:.3f} m"


def version_score(client: MlflowClient, name: str, version: str) -> Score | None:
    """The score a version was registered with; None when it carries none."""
    tags = client.get_model_version(name, version).tags
    if not {METRIC_TAG, SCORE_TAG, WINDOWS_TAG} <= set(tags):
        return None
    return Score(tags[METRIC_TAG], float(tags[SCORE_TAG]), tags[WINDOWS_TAG])


def champion_version(client: MlflowClient, name: str) -> str | None:
    try:
        return client.get_model_version_by_alias(name, CHAMPION).version
    except MlflowException as exc:
        if exc.error_code == "RESOURCE_DOES_NOT_EXIST" or "alias" in str(exc).lower():
            return None
        raise


def assign_alias(client: MlflowClient, name: str, version: str, score: Score) -> str:
    """Record the version's score, compare it with the champion's, set its alias; the alias."""
    for key, value in ((METRIC_TAG, score.metric), (SCORE_TAG, repr(score.value)),
                       (WINDOWS_TAG, score.windows)):
        client.set_model_version_tag(name, version, key, value)
    current = champion_version(client, name)
    champion = None
    if current is not None:
        # a champion without a score (set by hand on an unscored version) cannot be compared
        champion = version_score(client, name, current) or Score("unknown", np.inf, "unknown")
    alias, reason = choose_alias(score, champion)
    client.set_model_version_tag(name, version, REASON_TAG, reason)
    client.set_registered_model_alias(name, alias, version)
    log.info("%s version %s is %s: %s", name, version, alias, reason)
    print(f"registry: {name} version {version} is @{alias} ({reason})", flush=True)
    return alias
