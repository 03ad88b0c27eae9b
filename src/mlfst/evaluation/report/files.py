"""The evaluation's files: results.json (every figure, after its flat headline), metrics.json
(the handful of scalars `dvc metrics` shows), the DVC plot data (plots/*.csv), the PNG figures
and report.md, all under the folder its caller names (the stage names reports/).

Owns every metric name (`headline`, `headline_metrics`) and `write_outputs`; the markdown and
the figures are `markdown`'s. Never opens an MLflow run: the stages log these files.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from mlfst import atomic
from mlfst.evaluation.protocols.base import PROTOCOLS
from mlfst.evaluation.protocols.base import headline as protocol_headline
from mlfst.evaluation.report import markdown
from mlfst.evaluation.result import Evaluation
from mlfst.evaluation.scoring.metrics import label_set_names


def headline(results: Evaluation, protocols: Mapping[str, Any] | None = None,
             ) -> dict[str, float]:
    """The flat test/... metrics logged to MLflow and DVC (with each protocol's,
    `protocols.base.headline`)."""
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
    for protocol, s in (protocols or {}).items():
        out.update(protocol_headline(protocol, s))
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
    for protocol in PROTOCOLS:
        if protocol != "default" and f"{protocol}/model/fde_{last}_m" in flat:
            out[f"{protocol}/fde_{last}_m"] = flat[f"{protocol}/model/fde_{last}_m"]
            out[f"{protocol}/cv_fde_{last}_m"] = flat.get(
                f"{protocol}/constant_velocity/fde_{last}_m", float("nan"))
    # the regions: their coverage and radius at the longest horizon; anticipation
    # 1 s ahead on transition windows, and TURN onsets (the conditional and online coverages and
    # the false-alarm rate's interval are among the MLflow metrics, `headline`)
    for key in (f"test/coverage_{last}_all", f"test/radius_{last}_all_m",
                "test/ahead_1s_f1_macro_transition", "test/onset_TURN_median_lead_s",
                "test/onset_TURN_false_per_hour"):
        if key in flat:
            out[key] = flat[key]
    return out


def write_outputs(results: Evaluation, out_dir: Path, title: str,
                  protocols: Mapping[str, Any] | None = None) -> list[Path]:
    """results.json (every figure), metrics.json (its headline scalars), DVC plot data, PNG
    figures and report.md under out_dir; `protocols` (name -> `protocols.base.summary`, the
    evaluate stage's) side by side in each."""
    full = {"headline": headline(results, protocols), **results.to_json()}
    if protocols is not None:
        full["protocols"] = dict(protocols)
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
    figures = markdown.figures(results, out_dir / "figures")
    atomic.write_text(out_dir / "report.md", markdown.markdown(results, title, protocols))
    return [out_dir / "metrics.json", out_dir / "results.json", out_dir / "report.md", *figures]
