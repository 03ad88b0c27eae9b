"""Figures of merit: trajectory errors in metres per horizon, and multilabel state metrics."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from sklearn.metrics import (
    accuracy_score,
    f1_score,
    multilabel_confusion_matrix,
    precision_recall_fscore_support,
    precision_score,
    recall_score,
)

from mlfst import STATES


def error_stats(err: np.ndarray) -> dict[str, float]:
    if len(err) == 0:
        return {k: float("nan") for k in ("mean", "median", "p90", "p95")}
    p50, p90, p95 = np.percentile(err, [50, 90, 95])
    return {"mean": float(np.mean(err)), "median": float(p50), "p90": float(p90),
            "p95": float(p95)}


def trajectory_errors(pred_m: np.ndarray, true_m: np.ndarray) -> dict[str, np.ndarray]:
    """Per-window, per-step errors (n, HS) in metres: 3-D, horizontal and |vertical|."""
    diff = pred_m - true_m
    return {"3d": np.linalg.norm(diff, axis=-1),
            "horizontal": np.linalg.norm(diff[..., :2], axis=-1),
            "vertical": np.abs(diff[..., 2])}


def trajectory_metrics(pred_m: np.ndarray, true_m: np.ndarray, airborne: np.ndarray,
                       steps: dict[str, int]) -> dict[str, Any]:
    """{"all"|"airborne": {kind: {"1s": {mean, median, p90, p95}}}} plus the ADE."""
    return trajectory_summary(trajectory_errors(pred_m, true_m), airborne, steps)


def trajectory_summary(errs: dict[str, np.ndarray], airborne: np.ndarray,
                       steps: dict[str, int]) -> dict[str, Any]:
    """`trajectory_metrics` from errors already computed by `trajectory_errors`."""
    out: dict[str, Any] = {}
    for subset, mask in (("all", np.ones(len(airborne), bool)), ("airborne", airborne)):
        out[subset] = {kind: {h: error_stats(e[mask, k]) for h, k in steps.items()}
                       for kind, e in errs.items()}
        out[subset]["ade_3d_mean"] = float(errs["3d"][mask].mean()) if mask.any() else float(
            "nan")
        out[subset]["windows"] = int(mask.sum())
    return out


def breakdown(errors: dict[str, np.ndarray], steps: dict[str, int],
              groups: dict[str, dict[str, np.ndarray]]) -> dict[str, Any]:
    """Error statistics per horizon inside each subset of windows.

    `groups` maps a grouping ("state", "cruise speed", ...) to named boolean masks over the
    windows; masks may overlap (a window is in every state that is on).
    """
    out: dict[str, Any] = {}
    for group, masks in groups.items():
        out[group] = {}
        for name, mask in masks.items():
            mask = np.asarray(mask, dtype=bool)
            out[group][name] = {"windows": int(mask.sum()),
                                **{kind: {h: error_stats(e[mask, k]) for h, k in steps.items()}
                                   for kind, e in errors.items()}}
    return out


def state_metrics(true: np.ndarray, prob: np.ndarray, threshold: float) -> dict[str, Any]:
    """Per-class precision, recall, F1 and confusion matrices; micro and macro; exact match."""
    pred = (prob >= threshold).astype(int)
    true = true.astype(int)
    p, r, f, support = precision_recall_fscore_support(true, pred, average=None, zero_division=0)
    cms = multilabel_confusion_matrix(true, pred)
    per_class = {
        s: {"precision": float(p[i]), "recall": float(r[i]), "f1": float(f[i]),
            "support": int(support[i]), "confusion": cms[i].tolist()}
        for i, s in enumerate(STATES)
    }
    avg = {
        a: {"precision": float(precision_score(true, pred, average=a, zero_division=0)),
            "recall": float(recall_score(true, pred, average=a, zero_division=0)),
            "f1": float(f1_score(true, pred, average=a, zero_division=0))}
        for a in ("micro", "macro")
    }
    return {"per_class": per_class, **avg, "exact_match": float(accuracy_score(true, pred))}


def label_set_names(multi_hot: np.ndarray) -> list[str]:
    """"ASCEND+HMSL"-style names of each row's label set, for an exact-match confusion plot."""
    names = np.array(STATES)
    return ["+".join(names[row.astype(bool)]) or "(none)" for row in multi_hot]


def best_baselines(trajectory: Mapping[str, Any], subset: str = "all") -> dict[str, str]:
    """Per horizon, the baseline with the lowest mean 3-D error on `subset` windows."""
    horizons = list(trajectory["model"][subset]["3d"])
    return {h: min((n for n in trajectory if n != "model"),
                   key=lambda n: trajectory[n][subset]["3d"][h]["mean"]) for h in horizons}
