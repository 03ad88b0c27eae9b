"""The evaluate stage's core (the stage itself is `stage.run`): the model and every baseline
on the test flights, in metres.

`evaluate_windows` is the core: given step arrays and window ends it runs the model and the
baselines of a fitted `BaselineSuite` (or constant velocity alone, without one) on exactly the same
windows, and returns every figure with flight-bootstrap intervals as an `Evaluation`
(`mlfst.evaluation.result`). The stage applies it to the test split (`evaluate_test`) and to
the streams built from the test flights (`protocols`), and gathers the leave-one-value-out
stage's figures into the same report; `evaluate_folder` applies it to any folder of CMU-format
flights.
"""

from __future__ import annotations

import contextlib
import json
import logging
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import mlflow
import numpy as np
import pandas as pd
import pyarrow.parquet as pq

from mlfst import STATES, atomic, tracking
from mlfst.choice import choose_model
from mlfst.config import as_dict, load_params
from mlfst.data.labels import label_lookahead_s, label_steps
from mlfst.data.logs import missing_channels
from mlfst.data.prepare import prepare_checked
from mlfst.data.validate import FlightRules
from mlfst.data.windows import (
    Scaling,
    calibration_dir,
    flight_windows,
    future_displacement,
    load_split,
)
from mlfst.evaluation import coverage, forecasts, generalise, report
from mlfst.evaluation.anticipation import persistence
from mlfst.evaluation.baseline_suite import BaselineSuite
from mlfst.evaluation.metrics import (
    best_baselines,
    breakdown,
    label_set_names,
    state_metrics,
    trajectory_errors,
    trajectory_summary,
)
from mlfst.evaluation.result import Evaluation, WindowArrays
from mlfst.evaluation.uncertainty import FlightBootstrap, f1_difference, f1_intervals
from mlfst.kinematics import constant_velocity, horizon_steps
from mlfst.model.module import MLFSTModule, load_model
from mlfst.model.predict import WindowForecast, forecast_windows
from mlfst.paths import resolve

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
                     reference: forecasts.ValidationReference | None = None) -> Evaluation:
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
               reference: forecasts.ValidationReference | None) -> dict[str, Any] | None:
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
    out = forecasts.region_summary(boot, errors, radii, steps, subsets, level)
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
                    reference: forecasts.ValidationReference | None,
                    seed: int) -> dict[str, Any] | None:
    """Anticipation F1 of every predictor, and the model's onsets when a reference has the
    validation series to choose their thresholds on."""
    if not module.ahead_steps:
        return None
    labels = np.asarray(arrays["labels"])
    out = forecasts.anticipation_summary(
        labels, ends, flights, module.hparams.anticipate_s, module.ahead_steps, ahead_probs,
        float(eval_cfg["threshold"]), int(eval_cfg["bootstrap"]), seed)
    onsets = eval_cfg.get("onsets")
    if onsets and reference is not None and reference.onset_series is not None:
        j = forecasts.onset_column(module, float(onsets["horizon_s"]))
        out["onsets"] = forecasts.onset_summary(reference.onset_series,
                                                (labels, ends, f.ahead[:, j]),
                                                float(module.hparams.hz), onsets)
        out["onsets"]["horizon_s"] = float(onsets["horizon_s"])
    # how far past t the label at t already looks (labels.smooth_s, labels.centred)
    out["label_lookahead_s"] = label_lookahead_s(module.hparams.config["labels"],
                                                 float(module.hparams.hz))
    return out


def headline(results: Evaluation) -> dict[str, float]:
    """The flat test/... metrics logged to MLflow and DVC."""
    out: dict[str, float] = {}
    intervals = results.trajectory_intervals["predictors"]
    for name, tm in results.trajectory.items():
        prefix = "test" if name == "model" else f"test_{name}"
        for h, s in tm["all"]["3d"].items():
            out[f"{prefix}/fde_{h}_m"] = s["mean"]
            out[f"{prefix}/fde_{h}_low_m"] = intervals[name][h]["mean"]["low"]
            out[f"{prefix}/fde_{h}_high_m"] = intervals[name][h]["mean"]["high"]
            out[f"{prefix}/fde_{h}_median_m"] = s["median"]
            out[f"{prefix}/fde_{h}_p90_m"] = s["p90"]
            out[f"{prefix}/fde_{h}_p95_m"] = s["p95"]
        for h, s in tm["airborne"]["3d"].items():
            out[f"{prefix}/fde_{h}_airborne_m"] = s["mean"]
        out[f"{prefix}/ade_m"] = tm["all"]["ade_3d_mean"]
    for protocol, s in (results.protocols or {}).items():
        out.update(generalise.headline(protocol, s))
    st = results.states
    out["test/f1_macro"] = st["macro"]["f1"]
    macro = results.state_intervals["predictors"]["model"]["macro"]
    out["test/f1_macro_low"], out["test/f1_macro_high"] = macro["low"], macro["high"]
    out["test/f1_micro"] = st["micro"]["f1"]
    out["test/exact_match"] = st["exact_match"]
    for s, v in st["per_class"].items():
        out[f"test/f1_{s}"] = v["f1"]
    for name, sb in results.state_baselines.items():
        out[f"test_{name}/f1_macro"] = sb["macro"]["f1"]
        out[f"test_{name}/f1_TURN"] = sb["per_class"]["TURN"]["f1"]
    for name, subs in (results.regions or {}).get("predictors", {}).items():
        prefix = "test" if name == "model" else f"test_{name}"
        for sub, per_h in subs.items():
            for h, v in per_h.items():
                for k in ("coverage", "radius_m"):
                    key = f"{prefix}/{k.removesuffix('_m')}_{h}_{sub}" + (
                        "_m" if k == "radius_m" else "")
                    out[key] = v[k]["estimate"]
                    out[key.replace(f"_{sub}", f"_{sub}_low")] = v[k]["low"]
                    out[key.replace(f"_{sub}", f"_{sub}_high")] = v[k]["high"]
    ant = results.anticipation or {}
    for name, subs in ant.get("predictors", {}).items():
        prefix = "test" if name == "model" else f"test_{name}"
        for sub, per_h in subs.items():
            for h, v in per_h.items():
                out[f"{prefix}/ahead_{h}_f1_macro_{sub}"] = v["f1_macro"]["estimate"]
    for state, o in ant.get("onsets", {}).get("states", {}).items():
        if o.get("threshold") is not None:
            out[f"test/onset_{state}_median_lead_s"] = o["median_lead_s"]
            out[f"test/onset_{state}_false_per_hour"] = o["false_per_hour"]
            low, high = o["false_per_hour_interval"]
            out[f"test/onset_{state}_false_per_hour_low"] = low
            out[f"test/onset_{state}_false_per_hour_high"] = high
            out[f"test/onset_{state}_recall"] = o["recall"]
    return out


def headline_metrics(full: Mapping[str, Any]) -> dict[str, float | str]:
    """The handful of scalars `dvc metrics show/diff` and `dvc exp show` display, taken from a
    results.json (`write_outputs`): the model's mean 3-D error per horizon (all and airborne
    windows), its macro F1 and exact match, the best baseline at the longest horizon, and the
    model's longest-horizon error and macro F1 under each other protocol present."""
    flat = full["headline"]
    horizons = list(full["best_baseline"])  # shortest first
    last, best = horizons[-1], full["best_baseline"][horizons[-1]]
    out: dict[str, float | str] = {}
    for h in horizons:
        out[f"test/fde_{h}_m"] = flat[f"test/fde_{h}_m"]
        out[f"test/fde_{h}_airborne_m"] = flat[f"test/fde_{h}_airborne_m"]
    out["test/f1_macro"] = flat["test/f1_macro"]
    out["test/exact_match"] = flat["test/exact_match"]
    out[f"best_baseline_{last}/name"] = best
    out[f"best_baseline_{last}/fde_m"] = flat[f"test_{best}/fde_{last}_m"]
    for protocol in generalise.PROTOCOLS:
        if protocol != "default" and f"{protocol}/model/fde_{last}_m" in flat:
            out[f"{protocol}/fde_{last}_m"] = flat[f"{protocol}/model/fde_{last}_m"]
            out[f"{protocol}/cv_fde_{last}_m"] = flat.get(
                f"{protocol}/constant_velocity/fde_{last}_m", float("nan"))
    # the forecasts: the region's coverage and radius at the longest horizon, anticipation
    # 1 s ahead on transition windows, and TURN onsets (the conditional and online coverages and
    # the false-alarm rate's interval are among the MLflow metrics, `headline`)
    for key in (f"test/coverage_{last}_all", f"test/radius_{last}_all_m",
                "test/ahead_1s_f1_macro_transition", "test/onset_TURN_median_lead_s",
                "test/onset_TURN_false_per_hour"):
        if key in flat:
            out[key] = flat[key]
    return out


def write_outputs(results: Evaluation, out_dir: Path, title: str) -> list[Path]:
    """results.json (every figure), metrics.json (its headline scalars), DVC plot data, PNG
    figures and report.md under out_dir."""
    full = {"headline": headline(results), **results.to_json()}
    atomic.write_json(out_dir / "results.json", full)
    atomic.write_json(out_dir / "metrics.json", headline_metrics(full))
    per_window = results.per_window
    q = np.linspace(0, 1, 201)
    quant = {"quantile": q}
    for key, err in per_window.errors_3d.items():
        short = {"constant_velocity": "cv"}.get(key, key)
        for h, k in results.horizon_steps.items():
            quant[f"{short}_{h}_m"] = np.quantile(err[:, k], q)
    plots = out_dir / "plots"
    atomic.write_with(plots / "error_quantiles.csv",
                      lambda p: pd.DataFrame(quant).round(4).to_csv(p, index=False))
    predicted = (per_window.prob >= results.threshold).astype(int)
    states = pd.DataFrame({"actual": label_set_names(per_window.labels),
                           "predicted": label_set_names(predicted)})
    atomic.write_with(plots / "states.csv", lambda p: states.to_csv(p, index=False))
    figures = report.figures(results, out_dir / "figures")
    atomic.write_text(out_dir / "report.md", report.markdown(results, title))
    return [out_dir / "metrics.json", out_dir / "results.json", out_dir / "report.md", *figures]


def fit_suite(module: MLFSTModule, splits: Mapping[str, Mapping[str, np.ndarray]],
              cfg: Mapping[str, Any]) -> BaselineSuite:
    """Every baseline, fitted on a split's training windows (kNN's k on its validation ones)."""
    hp = module.hparams
    return BaselineSuite.fit(splits["train"], splits["val"], Scaling.from_dict(hp.scaling),
                             hp.ws, hp.hs, hp.hz, cfg, int(cfg["seed"]))


def reference_of(module: MLFSTModule, val: Mapping[str, np.ndarray], cfg: Mapping[str, Any],
                 ) -> forecasts.ValidationReference:
    """The baselines' regions and the onset series, from a split's validation windows."""
    onsets = cfg["evaluate"].get("onsets")
    return forecasts.validation_reference(module, val,
                                          float(onsets["horizon_s"]) if onsets else None)


def evaluate_test(module: MLFSTModule, splits: Mapping[str, Mapping[str, np.ndarray]],
                  cfg: Mapping[str, Any], params: pd.DataFrame | None = None,
                  progress: bool = True, suite: BaselineSuite | None = None,
                  reference: forecasts.ValidationReference | None = None) -> Evaluation:
    """The model and every baseline (fitted on train, k, regions and onset thresholds on val)
    on a split's test windows."""
    suite = suite or fit_suite(module, splits, cfg)
    reference = reference or reference_of(module, splits.get("calib", splits["val"]), cfg)
    test = splits["test"]
    return evaluate_windows(module, test, np.asarray(test["ends"]), suite.scaling,
                            cfg["evaluate"], suite, params, seed=int(cfg["seed"]),
                            progress=progress, reference=reference)


def labelled_parameters() -> pd.DataFrame | None:
    path = resolve("data/labelled/steps.parquet")
    cols = ["flight", *FLIGHT_PARAMETERS]
    if not path.exists():
        return None
    available = set(pq.read_schema(path).names)
    return flight_parameters(pd.read_parquet(path, columns=[c for c in cols if c in available]))


def _project_config(module: MLFSTModule) -> dict[str, Any]:
    """The model's own configuration, with this project's evaluation settings when it has any
    (a model trained by an older version may lack newer evaluation keys)."""
    cfg = dict(module.hparams.config)
    with contextlib.suppress(FileNotFoundError, RuntimeError, KeyError):
        cfg["evaluate"] = as_dict(load_params())["evaluate"]
    return cfg


def flight_fingerprints(steps: pd.DataFrame) -> pd.DataFrame:
    """Per flight: its first fix (lat, lon, alt), rounded, and its duration: what identifies a
    flight whatever its file is called."""
    g = steps.sort_values(["flight", "t"]).groupby("flight")
    first = g[["lat", "lon", "alt"]].first().round({"lat": 7, "lon": 7, "alt": 2})
    first["duration_s"] = (g["t"].last() - g["t"].first()).round(1)
    return first


def training_twins(steps: pd.DataFrame) -> dict[int, int]:
    """The flights of `steps` that are training flights of the pipeline (same first fix and
    duration), as {flight of steps: training flight}; empty when the pipeline has no split."""
    labelled, splits = resolve("data/labelled/steps.parquet"), resolve("data/splits/splits.json")
    if not (labelled.exists() and splits.exists()):
        return {}
    train = json.loads(splits.read_text())["train"]
    known = flight_fingerprints(pd.read_parquet(
        labelled, columns=["flight", "t", "lat", "lon", "alt"], filters=[("flight", "in", train)]))
    mine = flight_fingerprints(steps)
    index = {tuple(r): f for f, r in zip(known.index, known.to_numpy(), strict=True)}
    return {int(f): int(index[tuple(r)]) for f, r in zip(mine.index, mine.to_numpy(),
                                                         strict=True) if tuple(r) in index}


def pipeline_suite(module: MLFSTModule, cfg: Mapping[str, Any],
                   ) -> tuple[BaselineSuite, forecasts.ValidationReference] | None:
    """Baselines fitted on the pipeline's training windows, with the validation reference,
    when they exist and were scaled like the model's inputs (the model is the pipeline's, or
    trained on the same windows)."""
    windows = resolve("data/windows")
    if not (windows / "train" / "ends.npy").exists():
        log.warning("no pipeline windows (data/windows): only constant velocity is compared")
        return None
    scaling = Scaling.from_dict(module.hparams.scaling)
    if json.loads((windows / "scaling.json").read_text()) != scaling.to_dict():
        log.warning("the model was not trained on data/windows: only constant velocity is "
                    "compared")
        return None
    splits = {name: load_split(windows / name) for name in ("train", "val")}
    calib = load_split(calibration_dir(windows))
    return fit_suite(module, splits, cfg), reference_of(module, calib, cfg)


def site_warnings(skipped: list[dict[str, Any]], site: Any) -> list[str]:
    """A warning per flight left out because it lies outside data.site (not for a swap)."""
    return [f"flight {d['flight']} ({d['file']}) lies outside the site the model was trained "
            f"at (data.site: latitude {site['lat']}, longitude {site['lon']}; "
            f"{d['reason']}): left out; --any-site evaluates it"
            for d in skipped if any(p.get("kind") == "site" for p in d.get("problems", []))]


def evaluate_folder(folder: str | Path, model_path: str | Path | None = None,
                    log_mlflow: bool = True, any_site: bool = False) -> Evaluation:
    """A trained model and the baselines on any folder of CMU-format flights; prints the table.

    Preparation and labelling use the configuration the model was trained with (stored in its
    checkpoint); every flight of the folder is a test flight. A flight outside the model's
    data.site is left out with a warning, unless `any_site`. The fitted baselines need the
    pipeline's training windows; without them only constant velocity is compared.
    """
    model_path = choose_model(None if model_path is None else str(model_path),
                              missing_channels([folder]), log)
    module = load_model(model_path or resolve("models/model.ckpt"))
    cfg = _project_config(module)
    scaling = Scaling.from_dict(module.hparams.scaling)
    ws, hs = module.hparams.ws, module.hparams.hs
    # the pipeline's rules, the site check (data.site, unless any_site), the plausibility
    # checks and the window length included
    rules = FlightRules.from_config(cfg, use_site=not any_site)
    prepared = prepare_checked(Path(folder), cfg["data"], routes=None, rules=rules)
    steps, dropped = prepared.steps, prepared.dropped
    elsewhere = site_warnings(prepared.quality.skipped, rules.site) if rules.site else []
    for text in elsewhere:
        log.warning("%s", text)
    for d in dropped:
        log.warning("flight %s left out: %s", d["flight"], d["reason"])
    labelled = label_steps(steps, float(cfg["data"]["resample_hz"]), cfg["labels"])
    for mine, known in training_twins(labelled).items():
        log.warning("flight %s of %s is training flight %s of the pipeline: its figures are not "
                    "those of an unseen flight", mine, folder, known)
    arrays = flight_windows(labelled, sorted(labelled["flight"].unique()), scaling.channels, ws,
                            hs)
    ends = arrays["ends"]
    if len(ends) == 0:
        raise ValueError(f"no flight in {folder} is long enough for a window of {ws} + {hs} "
                         f"steps at {cfg['data']['resample_hz']} Hz")
    suite, reference = pipeline_suite(module, cfg) or (None, None)
    results = evaluate_windows(module, arrays, ends, scaling, cfg["evaluate"], suite,
                               flight_parameters(labelled), seed=int(cfg["seed"]),
                               reference=reference)
    print(report.console_table(results))
    if log_mlflow:
        with tempfile.TemporaryDirectory() as tmp, tracking.mlflow_run(
            "evaluate-folder", run_name=f"evaluate {Path(folder).name}",
            experiment="mlfst-evaluate",
        ):
            mlflow.set_tag("flights_dir", str(Path(folder).resolve()))
            mlflow.set_tag("model", str(Path(model_path or "models/model.ckpt")))
            files = write_outputs(results, Path(tmp), f"flights in {Path(folder).name}")
            mlflow.log_metrics({k: v for k, v in headline(results).items() if np.isfinite(v)})
            for f in files:
                mlflow.log_artifact(str(f))
    return results
