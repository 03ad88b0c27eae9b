"""The fitted baselines on real pipeline arrays: causal, complete, and on the model's windows."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mlfst import STATES
from mlfst.data.labels import label_steps
from mlfst.data.prepare import prepare_folder
from mlfst.data.windows import build_windows
from mlfst.evaluation.baselines.suite import (
    STATE_BASELINES,
    TRAJECTORY_BASELINES,
    BaselineSuite,
    Geometry,
)


@pytest.fixture
def windows(synthetic_raw: Path, cfg: dict[str, Any]) -> tuple[dict, Any, dict[str, Any]]:
    cfg["evaluate"]["baselines"].update(max_windows=300, forest_trees=10,
                                        boosting={"max_iter": 10, "learning_rate": 0.3})
    hz = float(cfg["data"]["resample_hz"])
    steps, _ = prepare_folder(synthetic_raw, cfg["data"], routes=cfg["data"]["routes"])
    labelled = label_steps(steps, hz, cfg["labels"])
    flights = sorted(labelled["flight"].unique())
    splits = {"train": flights[:2], "val": flights[2:3], "test": flights[3:]}
    per_split, scaling = build_windows(labelled, splits, cfg["windows"], hz)
    return per_split, scaling, cfg


def _suite(per_split: dict, scaling: Any, cfg: dict[str, Any]) -> BaselineSuite:
    w = cfg["windows"]
    geometry = Geometry(ws=int(w["ws"]), hs=int(w["hs"]), hz=float(cfg["data"]["resample_hz"]),
                        scaling=scaling, target=str(w["target"]),
                        anticipate_s=tuple(float(a) for a in w["anticipate_s"]))
    return BaselineSuite.fit(per_split["train"], per_split["val"], geometry, cfg, seed=0)


def test_every_baseline_predicts_every_window(windows) -> None:
    per_split, scaling, cfg = windows
    suite = _suite(per_split, scaling, cfg)
    test = per_split["test"]
    ends = np.asarray(test["ends"])
    w = suite.inputs(test, ends)
    traj = suite.trajectories(w)
    states = suite.states(w)
    assert list(traj) == list(TRAJECTORY_BASELINES)
    assert list(states) == list(STATE_BASELINES)
    for name, pred in traj.items():
        assert pred.shape == (len(ends), suite.hs, 3), name
        assert np.isfinite(pred).all(), name
    for name, prob in states.items():
        assert prob.shape == (len(ends), len(STATES)), name
        assert ((prob >= 0) & (prob <= 1)).all(), name
    # kNN keeps every training window, and its mirror image when the baselines are mirrored
    copies = 2 if suite.fitted()["mirror_augmented"] else 1
    assert suite.fitted()["knn_windows"] == copies * len(per_split["train"]["ends"])


def test_baselines_see_only_the_input_window(windows) -> None:
    """Overwriting everything after each window's last step changes no baseline's output."""
    per_split, scaling, cfg = windows
    suite = _suite(per_split, scaling, cfg)
    test = per_split["test"]
    ends = np.asarray(test["ends"])[::50]
    before_t = suite.trajectories(suite.inputs(test, ends))
    before_s = suite.states(suite.inputs(test, ends))
    for end in ends:
        future = {k: np.array(v, copy=True) for k, v in test.items()}
        rng = np.random.default_rng(int(end))
        for key in ("steps", "pos", "vel"):
            future[key][end + 1:] = rng.normal(size=future[key][end + 1:].shape) * 100
        future["airborne"][end + 1:] = ~future["airborne"][end + 1:]
        i = int(np.flatnonzero(ends == end)[0])
        w = suite.inputs(future, ends[i:i + 1])
        for name, pred in suite.trajectories(w).items():
            # float32 ridge sums differ in the last bits between batch sizes; a leak of the
            # future (scaled by 100) would be metres
            np.testing.assert_allclose(pred[0], before_t[name][i], atol=1e-4, err_msg=name)
        for name, prob in suite.states(w).items():
            np.testing.assert_allclose(prob[0], before_s[name][i], atol=1e-6, err_msg=name)
