"""The one code path every protocol is scored on: `evaluate_windows` runs the model and the
baselines of a fitted `BaselineSuite` (or constant velocity alone, without one) on exactly the
same windows, and returns every figure with flight-bootstrap intervals as an `Evaluation`
(`mlfst.evaluation.result`): trajectory errors and their breakdowns, state metrics, the regions
(`regions_of`) and anticipation with onsets (`anticipation_of`).

Owns: the window groups of the breakdowns (FLIGHT_PARAMETERS, `window_groups`), the interval
sets (`trajectory_intervals`, `state_intervals`) and `evaluate_windows`. Reads no file and
writes none; the figures' names are `mlfst.evaluation.report.files`'.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from typing import Any

import numpy as np
import pandas as pd

from mlfst import STATES
from mlfst.data.labels import label_lookahead_s
from mlfst.data.windows import Scaling, future_displacement
from mlfst.evaluation.baselines.predictors import persistence
from mlfst.evaluation.baselines.reference import ValidationReference, onset_column
from mlfst.evaluation.baselines.suite import BaselineSuite
from mlfst.evaluation.result import Evaluation, WindowArrays
from mlfst.evaluation.scoring import coverage, regions_anticipation
from mlfst.evaluation.scoring.metrics import (
    best_baselines,
    breakdown,
    state_metrics,
    trajectory_errors,
    trajectory_summary,
)
from mlfst.evaluation.scoring.uncertainty import FlightBootstrap, f1_difference, f1_intervals
from mlfst.kinematics import constant_velocity, horizon_steps
from mlfst.model.module import MLFSTModule
from mlfst.model.predict import WindowForecast, forecast_windows

log = logging.getLogger(__name__)

# parameters.csv columns per flight, with their units, for the error breakdowns
FLIGHT_PARAMETERS = {"speed": "m/s", "altitude": "m", "payload": "g"}


def flight_parameters(steps: pd.DataFrame) -> pd.DataFrame | None:
    """Each flight's planned cruise speed, altitude and payload (parameters.csv), when known."""
    cols = [c for c in FLIGHT_PARAMETERS if c in steps.columns]
    if not cols:
        return None
    return steps[["flight", *cols]].drop_duplicates("flight").set_index("flight")


def window_groups(arrays: Mapping[str, np.ndarray], ends: np.ndarray,
                  params: pd.DataFrame | None) -> dict[str, dict[str, np.ndarray]]:
    """Named subsets of the windows for the error breakdowns (states overlap)."""
    labels = np.asarray(arrays["labels"][ends]).astype(bool)
    airborne = np.asarray(arrays["airborne"][ends], dtype=bool)
    groups = {"state at t": {s: labels[:, i] for i, s in enumerate(STATES)},
              "airborne at t": {"airborne": airborne, "on the ground": ~airborne}}
    if params is not None:
        flights = np.asarray(arrays["flight"][ends])
        for col, unit in FLIGHT_PARAMETERS.items():
            if col not in params.columns:
                continue
            per_window = params[col].reindex(flights).to_numpy(dtype=float)
            groups[f"planned {col}"] = {f"{v:g} {unit}": per_window == v
                                        for v in np.unique(per_window[np.isfinite(per_window)])}
    return groups


def trajectory_intervals(boot: FlightBootstrap, errors_3d: Mapping[str, np.ndarray],
                         steps: Mapping[str, int], airborne: np.ndarray) -> dict[str, Any]:
    """Mean, p90 and p95 of every predictor with intervals, and the model minus each baseline
    (all windows, and airborne windows only)."""
    out: dict[str, Any] = {"predictors": {}, "model_minus": {}, "model_minus_airborne": {}}
    for name, e in errors_3d.items():
        out["predictors"][name] = {
            h: {"mean": boot.mean(e[:, k]).to_dict(),
                "p90": boot.quantile(e[:, k], 0.90).to_dict(),
                "p95": boot.quantile(e[:, k], 0.95).to_dict()}
            for h, k in steps.items()}
    model = errors_3d["model"]
    for name, e in errors_3d.items():
        if name != "model":
            out["model_minus"][name] = {h: boot.mean(model[:, k] - e[:, k]).to_dict()
                                        for h, k in steps.items()}
            out["model_minus_airborne"][name] = {
                h: boot.mean(model[:, k] - e[:, k], where=airborne).to_dict()
                for h, k in steps.items()}
    return out


def state_intervals(boot: FlightBootstrap, labels: np.ndarray,
                    predicted: Mapping[str, np.ndarray]) -> dict[str, Any]:
    """Per-class and macro F1 of every state predictor, and the model minus each baseline."""
    turn = STATES.index("TURN")
    out: dict[str, Any] = {
        "predictors": {name: {k: iv.to_dict() for k, iv in
                              f1_intervals(boot, labels, pred, list(STATES)).items()}
                       for name, pred in predicted.items()},
        "model_minus": {},
    }
    for name, pred in predicted.items():
        if name != "model":
            out["model_minus"][name] = {
                "macro": f1_difference(boot, labels, predicted["model"], pred).to_dict(),
                "TURN": f1_difference(boot, labels, predicted["model"], pred, turn).to_dict()}
    return out


def evaluate_windows(module: MLFSTModule, arrays: Mapping[str, np.ndarray], ends: np.ndarray,
                     scaling: Scaling, eval_cfg: Mapping[str, Any],
                     suite: BaselineSuite | None = None,
                     params: pd.DataFrame | None = None, seed: int = 0,
                     progress: bool = True,
                     reference: ValidationReference | None = None) -> Evaluation:
    """Every figure for the model and the baselines on the windows ending at `ends`.

    Without a fitted suite only constant velocity (which needs no fitting) is compared, and
    persistence for anticipation; without a validation `reference` only the model has a
    region (when it is calibrated) and onsets are not scored.
    """
    hp = module.hparams
    steps = horizon_steps(eval_cfg["horizons_s"], hp.hz, hp.hs)
    threshold = float(eval_cfg["threshold"])
    true = future_displacement(arrays, ends, hp.hs)
    airborne = np.asarray(arrays["airborne"][ends], dtype=bool)
    labels = np.asarray(arrays["labels"][ends])
    flights = np.asarray(arrays["flight"][ends])
    f = forecast_windows(module, arrays, ends, scaling, progress=progress)
    prob, traj = f.probs, f.disp
    predictions = {"model": traj}
    state_probs = {"model": prob}
    ahead_probs = {"model": f.ahead}
    if suite is not None:
        w = suite.inputs(arrays, ends)
        predictions.update(suite.trajectories(w))
        state_probs.update(suite.states(w))
        if module.ahead_steps:
            ahead_probs.update(suite.anticipations(w, np.asarray(arrays["labels"]), ends))
        del w
    else:
        ahead_probs["persistence"] = persistence(np.asarray(arrays["labels"]), ends,
                                                 len(module.ahead_steps)).astype(np.float64)
        predictions["constant_velocity"] = constant_velocity(
            np.asarray(arrays["vel"][ends], dtype=np.float64), hp.hs, hp.hz)
    errors = {name: trajectory_errors(p, true) for name, p in predictions.items()}
    errors_3d = {name: e["3d"] for name, e in errors.items()}
    trajectory = {name: trajectory_summary(e, airborne, steps) for name, e in errors.items()}
    best = best_baselines(trajectory)
    boot = FlightBootstrap(flights, int(eval_cfg["bootstrap"]), seed)
    predicted = {name: (p >= threshold).astype(int) for name, p in state_probs.items()}
    groups = window_groups(arrays, ends, params)
    return Evaluation(
        horizon_steps=steps,
        per_window=WindowArrays(true=true, airborne=airborne, prob=prob, labels=labels,
                                flights=flights, ends=np.asarray(ends), pos=arrays["pos"],
                                predictions=predictions, errors_3d=errors_3d),
        windows=len(ends),
        flights=len(np.unique(flights)),
        threshold=threshold,
        trajectory=trajectory,
        best_baseline=best,
        states=state_metrics(labels, prob, threshold),
        state_baselines={name: state_metrics(labels, p, threshold)
                         for name, p in state_probs.items() if name != "model"},
        intervals={"level": boot.level, "resamples": len(boot.weights), "unit": "test flight",
                   "trajectory": trajectory_intervals(boot, errors_3d, steps, airborne),
                   "states": state_intervals(boot, labels, predicted)},
        breakdowns={name: breakdown(errors[name], steps, groups)
                    for name in dict.fromkeys(["model", best[list(steps)[-1]]])},
        baselines_fitted=suite.fitted() if suite is not None else {},
        regions=regions_of(module, f, errors_3d, arrays, ends, boot, steps, eval_cfg,
                           reference),
        anticipation=anticipation_of(module, arrays, ends, flights, f, ahead_probs, eval_cfg,
                                     reference, seed),
    )


def regions_of(module: MLFSTModule, f: WindowForecast, errors_3d: Mapping[str, np.ndarray],
               arrays: Mapping[str, np.ndarray], ends: np.ndarray, boot: FlightBootstrap,
               steps: Mapping[str, int], eval_cfg: Mapping[str, Any],
               reference: ValidationReference | None) -> dict[str, Any] | None:
    """The regions' figures: the model's (when calibrated), the same replayed online over each
    flight (`model_online`) and the reference's baselines', on all windows and on the
    conditional subsets (`coverage.conditional_subsets`); and the spread across flights."""
    if module.regions is None:
        log.warning("the model has no calibrated regions (trained before they existed): "
                    "retrain it to score them")
        return None
    level = float(eval_cfg["region_level"])
    gamma = float(eval_cfg["online_gamma"])
    flights = np.asarray(arrays["flight"][ends])
    model = f.radius(module.regions, level)
    grid = np.round(np.asarray(arrays["t"][ends]) * float(module.hparams.hz)).astype(np.int64)
    radii = {"model": model, "model_online": coverage.online_radii(
        model, errors_3d["model"], flights, grid, f.cells(module.regions), steps, level, gamma)}
    errors = {"model": errors_3d["model"], "model_online": errors_3d["model"]}
    for name, reg in (reference.regions if reference else {}).items():
        source = "model" if name == "model_constant" else name
        radii[name] = np.broadcast_to(reg.factor(level), errors_3d[source].shape)
        errors[name] = errors_3d[source]
    airborne = np.asarray(arrays["airborne"][ends], dtype=bool)
    subsets = coverage.conditional_subsets(np.asarray(arrays["labels"]), ends, airborne, f.speed,
                                           max(steps.values()) + 1)
    out = regions_anticipation.region_summary(boot, errors, radii, steps, subsets, level)
    out["online_gamma"] = gamma
    out["per_flight"] = {name: coverage.per_flight(errors[name], radii[name], flights, steps)
                         for name in ("model", "model_online")}
    if module.regions.groups is not None:
        out["cells"] = {"names": module.regions.groups.names(),
                        "calibration_windows": list(module.regions.counts)}
    return out


def anticipation_of(module: MLFSTModule, arrays: Mapping[str, np.ndarray], ends: np.ndarray,
                    flights: np.ndarray, f: WindowForecast,
                    ahead_probs: Mapping[str, np.ndarray], eval_cfg: Mapping[str, Any],
                    reference: ValidationReference | None,
                    seed: int) -> dict[str, Any] | None:
    """Anticipation F1 of every predictor, and the model's onsets when a reference has the
    validation series to choose their thresholds on."""
    if not module.ahead_steps:
        return None
    labels = np.asarray(arrays["labels"])
    out = regions_anticipation.anticipation_summary(
        labels, ends, flights, module.hparams.anticipate_s, module.ahead_steps, ahead_probs,
        float(eval_cfg["threshold"]), int(eval_cfg["bootstrap"]), seed)
    onsets = eval_cfg.get("onsets")
    if onsets and reference is not None and reference.onset_series is not None:
        j = onset_column(module, float(onsets["horizon_s"]))
        out["onsets"] = regions_anticipation.onset_summary(reference.onset_series,
                                                (labels, ends, f.ahead[:, j]),
                                                float(module.hparams.hz), onsets)
        out["onsets"]["horizon_s"] = float(onsets["horizon_s"])
    # how far past t the label at t already looks (labels.smooth_s, labels.centred)
    out["label_lookahead_s"] = label_lookahead_s(module.hparams.config["labels"],
                                                 float(module.hparams.hz))
    return out


