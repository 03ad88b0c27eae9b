"""What decides what the evaluation report says: verdicts, best baselines, window groups."""

from __future__ import annotations

import numpy as np
import pandas as pd

from mlfst import STATES
from mlfst.evaluation.protocols.score import flight_parameters, window_groups
from mlfst.evaluation.report.markdown import verdict
from mlfst.evaluation.scoring.metrics import best_baselines


def test_verdict_reads_the_interval_of_the_difference() -> None:
    assert verdict({"low": -0.3, "high": -0.1}) == "better"
    assert verdict({"low": 0.1, "high": 0.3}) == "worse"
    assert verdict({"low": -0.1, "high": 0.2}) == "within noise"
    # for F1 a positive difference is the model being better
    assert verdict({"low": 0.01, "high": 0.05}, lower_is_better=False) == "better"
    assert verdict({"low": float("nan"), "high": 1.0}) == "no interval"


def test_best_baseline_is_the_lowest_mean_per_horizon_never_the_model() -> None:
    def tm(*means: float) -> dict:
        return {"all": {"3d": {h: {"mean": m} for h, m in zip(("1s", "3s"), means,
                                                               strict=True)}}}

    trajectory = {"model": tm(0.1, 0.1), "cv": tm(0.3, 2.0), "knn": tm(0.4, 1.0)}
    assert best_baselines(trajectory) == {"1s": "cv", "3s": "knn"}


def test_window_groups_follow_labels_airborne_and_flight_parameters() -> None:
    labels = np.zeros((4, len(STATES)), np.uint8)
    labels[[0, 1], STATES.index("TURN")] = 1
    labels[[1, 2, 3], STATES.index("HMSL")] = 1
    arrays = {"labels": labels, "airborne": np.array([1, 1, 1, 0], bool),
              "flight": np.array([5, 5, 9, 9])}
    steps = pd.DataFrame({"flight": [5, 5, 9], "speed": [4.0, 4.0, 12.0],
                          "altitude": [25.0, 25.0, 50.0]})
    groups = window_groups(arrays, np.arange(4), flight_parameters(steps))
    assert groups["state at t"]["TURN"].tolist() == [True, True, False, False]
    assert groups["state at t"]["HMSL"].tolist() == [False, True, True, True]
    assert groups["airborne at t"]["on the ground"].tolist() == [False, False, False, True]
    assert groups["planned speed"]["12 m/s"].tolist() == [False, False, True, True]
    assert set(groups["planned altitude"]) == {"25 m", "50 m"}
    assert "planned payload" not in groups
    assert set(window_groups(arrays, np.arange(4), None)) == {"state at t", "airborne at t"}


def test_the_opening_table_names_the_best_baseline_and_reads_the_paired_interval() -> None:
    from types import SimpleNamespace

    from mlfst.evaluation.report.markdown import opening_table

    def tm(all_m: float, air_m: float) -> dict:
        return {s: {"3d": {"3s": {"mean": m}}} for s, m in (("all", all_m), ("airborne", air_m))}

    def d(est: float, low: float, high: float) -> dict:
        return {"3s": {"estimate": est, "low": low, "high": high}}

    results = SimpleNamespace(
        horizons=["3s"],
        trajectory={"model": tm(0.8, 1.0), "ridge": tm(0.9, 1.4), "knn": tm(1.0, 1.2)},
        trajectory_intervals={
            "model_minus": {"ridge": d(-0.1, -0.2, -0.05), "knn": d(-0.2, -0.3, -0.1)},
            "model_minus_airborne": {"ridge": d(-0.4, -0.5, -0.3), "knn": d(-0.2, -0.3, 0.1)}})
    head, _, all_3s, air_3s = opening_table(results)
    assert head.startswith("| windows | horizon | model (m) | best baseline")
    assert all_3s.startswith("| all | 3 s | 0.800 | ridge on the window 0.900 | -0.100")
    assert all_3s.endswith("| better | none |")
    # on airborne windows kNN is the best baseline, and its interval reaches above zero
    assert "k nearest neighbours (heading frame) 1.200" in air_3s
    assert air_3s.endswith("| within noise | k nearest neighbours (heading frame) |")
