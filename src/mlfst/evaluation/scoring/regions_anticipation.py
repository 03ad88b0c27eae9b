"""Forecasts an operator can act on, scored: the conformal regions and state anticipation.

Regions. Each predictor's 90 % region (evaluate.region_level) is a ball about its predicted
point: the model's of radius factor * spread (`mlfst.regions`), the baselines' of the plain
conformal radius of their validation errors. Per horizon and window subset (all, airborne,
TURN at t): coverage (the share of windows whose true position lies inside), the mean radius
and mean error, the interval score radius + (error - radius)+ / alpha (lower is better: wide
regions and misses both cost), and the negative log-likelihood of the error vector under the
isotropic 3-D Gaussian whose `level` ball is the region. Intervals: the flight bootstrap.

Anticipation. The states at t + h for each anticipation horizon h: the model's anticipation
head against persistence (the label at t held), the causal rule at t held, and a forest on the
window trained for the future labels. Macro F1 on all windows and on transition windows (those
whose label changes within the horizon), with paired flight-bootstrap intervals, and the onsets
of TURN, ASCEND and DESCEND (`anticipation.onset_detection`, threshold chosen on validation
flights for at most evaluate.onsets.max_false_per_hour).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from scipy.stats import chi2

from mlfst import STATES
from mlfst.evaluation.scoring import anticipation as ant
from mlfst.evaluation.scoring.uncertainty import FlightBootstrap, f1_difference, f1_intervals

# --------------------------------------------------------------------------------------------
# Regions
# --------------------------------------------------------------------------------------------

def region_scores(errors: np.ndarray, radius: np.ndarray, level: float) -> dict[str, np.ndarray]:
    """Per window and step: covered (0/1), interval score and Gaussian NLL; (n, HS) each."""
    errors, radius = np.asarray(errors, np.float64), np.asarray(radius, np.float64)
    alpha = 1.0 - level
    sigma = radius / np.sqrt(chi2.ppf(level, df=3))
    return {
        "covered": (errors <= radius).astype(np.float64),
        "interval_score": radius + np.maximum(errors - radius, 0.0) / alpha,
        "nll": 3 * np.log(sigma) + 1.5 * np.log(2 * np.pi) + errors ** 2 / (2 * sigma ** 2),
    }


def region_subsets(labels: np.ndarray, airborne: np.ndarray) -> dict[str, np.ndarray]:
    turn = np.asarray(labels)[:, STATES.index("TURN")].astype(bool)
    return {"all": np.ones(len(turn), bool), "airborne": np.asarray(airborne, bool),
            "TURN": turn}


def region_summary(boot: FlightBootstrap, errors: Mapping[str, np.ndarray],
                   radii: Mapping[str, np.ndarray], steps: Mapping[str, int],
                   subsets: Mapping[str, np.ndarray], level: float) -> dict[str, Any]:
    """Every predictor's region figures with intervals, and the model minus each baseline
    in interval score and NLL (paired, on the same windows)."""
    scores = {name: region_scores(errors[name], r, level) for name, r in radii.items()}
    out: dict[str, Any] = {"level": level, "predictors": {}, "model_minus": {}}
    for name, sc in scores.items():
        per: dict[str, Any] = {}
        for sub, mask in subsets.items():
            per[sub] = {}
            for h, k in steps.items():
                radius = boot.mean(radii[name][:, k], where=mask)
                error = boot.mean(errors[name][:, k], where=mask)
                per[sub][h] = {
                    "windows": int(mask.sum()),
                    "coverage": boot.mean(sc["covered"][:, k], where=mask).to_dict(),
                    "radius_m": radius.to_dict(), "error_m": error.to_dict(),
                    "radius_over_error": radius.estimate / error.estimate
                    if error.estimate > 0 else float("nan"),
                    "interval_score": boot.mean(sc["interval_score"][:, k], where=mask).to_dict(),
                    "nll": boot.mean(sc["nll"][:, k], where=mask).to_dict(),
                }
        out["predictors"][name] = per
    model = scores["model"]
    for name, sc in scores.items():
        if name == "model":
            continue
        out["model_minus"][name] = {
            sub: {h: {m: boot.mean(model[m][:, k] - sc[m][:, k], where=mask).to_dict()
                      for m in ("interval_score", "nll")} for h, k in steps.items()}
            for sub, mask in subsets.items()}
    return out


# --------------------------------------------------------------------------------------------
# Anticipation
# --------------------------------------------------------------------------------------------

def anticipation_summary(labels: np.ndarray, ends: np.ndarray, flights: np.ndarray,
                         ahead_s: Sequence[float], ahead_steps: Sequence[int],
                         predicted: Mapping[str, np.ndarray], threshold: float, n_boot: int,
                         seed: int) -> dict[str, Any]:
    """Macro and per-state F1 at each horizon, on all and on transition windows, of every
    anticipation predictor (name -> (n, A, 5) probabilities); the model minus each baseline
    (macro F1, flight-bootstrap paired, on transition windows and on all)."""
    future = ant.future_labels(labels, ends, ahead_steps)
    out: dict[str, Any] = {"horizons_s": list(ahead_s), "predictors": {}, "model_minus": {}}
    for j, (h, k) in enumerate(zip(ahead_s, ahead_steps, strict=True)):
        name_h = f"{h:g}s"
        transition = ant.transition_windows(labels, ends, k)
        subsets = {"all": np.ones(len(ends), bool), "transition": transition}
        for sub, mask in subsets.items():
            if not mask.any():
                continue
            boot = FlightBootstrap(flights[mask], n_boot, seed)
            true = future[mask, j]
            preds = {n: (p[mask, j] >= threshold).astype(int) for n, p in predicted.items()}
            for n, pred in preds.items():
                f1 = f1_intervals(boot, true, pred, list(STATES))
                out["predictors"].setdefault(n, {}).setdefault(sub, {})[name_h] = {
                    "windows": int(mask.sum()),
                    "f1_macro": f1["macro"].to_dict(),
                    "f1": {s: f1[s].estimate for s in STATES}}
            for n, pred in preds.items():
                if n != "model":
                    out["model_minus"].setdefault(n, {}).setdefault(sub, {})[name_h] = (
                        f1_difference(boot, true, preds["model"], pred).to_dict())
    return out


def segment_groups(ends: np.ndarray) -> tuple[np.ndarray, int]:
    """Group ids of runs of evenly spaced windows (a segment of a flight), and the spacing."""
    ends = np.asarray(ends)
    if len(ends) < 2:
        return np.zeros(len(ends), np.int64), 1
    stride = int(np.min(np.diff(ends)[np.diff(ends) > 0])) if (np.diff(ends) > 0).any() else 1
    return np.r_[0, np.cumsum(np.diff(ends) != stride)], stride


def onset_signal(labels: np.ndarray, ends: np.ndarray, prob_ahead: np.ndarray, state: str,
                 hz: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """What onset detection reads for one state: on at t, the alarm probability, the groups,
    and the windows' rate (hz over the stride)."""
    group, stride = segment_groups(ends)
    j = STATES.index(state)
    return (np.asarray(labels)[ends, j].astype(bool), np.asarray(prob_ahead)[:, j], group,
            hz / stride)


def poisson_rate_interval(events: int, hours: float, level: float = 0.95) -> list[float]:
    """The exact (Garwood) interval of a Poisson rate per hour: few false alarms in a few
    flight-hours say little about the rate."""
    if hours <= 0:
        return [float("nan"), float("nan")]
    tail = (1 - level) / 2
    low = chi2.ppf(tail, 2 * events) / 2 if events else 0.0
    return [float(low / hours), float(chi2.ppf(1 - tail, 2 * events + 2) / 2 / hours)]


def onset_summary(val: tuple[np.ndarray, np.ndarray, np.ndarray],
                  test: tuple[np.ndarray, np.ndarray, np.ndarray], hz: float,
                  cfg: Mapping[str, Any]) -> dict[str, Any]:
    """Onsets of each state in evaluate.onsets.states: on the test windows, at the threshold
    chosen on the validation windows; with the test precision-recall curve.

    `val` and `test` are (labels (steps, 5), ends (n,), alarm probabilities (n, 5)).
    """
    grid = np.round(np.arange(0.05, 1.0, 0.05), 2)
    out: dict[str, Any] = {"max_lead_s": float(cfg["max_lead_s"]), "late_s": float(cfg["late_s"]),
                           "max_false_per_hour": float(cfg["max_false_per_hour"]), "states": {}}
    lead, late = float(cfg["max_lead_s"]), float(cfg["late_s"])
    for state in cfg["states"]:
        v_on, v_p, v_g, v_hz = onset_signal(*val, state, hz)
        chosen = ant.choose_threshold(ant.onset_curve(v_on, v_p, v_g, v_hz, grid, lead, late),
                                      float(cfg["max_false_per_hour"]))
        t_on, t_p, t_g, t_hz = onset_signal(*test, state, hz)
        curve = ant.onset_curve(t_on, t_p, t_g, t_hz, grid, lead, late)
        entry: dict[str, Any] = {"threshold": chosen, "curve": curve.to_dict()}
        if chosen is not None:
            s = ant.onset_detection(t_on, t_p, t_g, t_hz, chosen, lead, late)
            entry.update(onsets=s.n_onsets, detected=s.n_detected, alarms=s.n_alarms,
                         false_alarms=s.n_false_alarms, hours=s.hours,
                         median_lead_s=s.median_lead_s, false_per_hour=s.false_per_hour,
                         false_per_hour_interval=poisson_rate_interval(s.n_false_alarms,
                                                                       s.hours),
                         recall=s.recall, precision=s.precision,
                         lead_p25_s=float(np.percentile(s.leads_s, 25)) if s.n_detected
                         else float("nan"),
                         lead_p75_s=float(np.percentile(s.leads_s, 75)) if s.n_detected
                         else float("nan"))
        out["states"][state] = entry
    return out
