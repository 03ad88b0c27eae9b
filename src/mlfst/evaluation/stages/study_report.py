"""`mlfst study report`: the multi-task claim and the spread over split seeds, in one report.

Multi-task: the pipeline's joint model against the two single-task models (same trunk, data and
budget) on the default split's test windows, each difference with a paired flight-bootstrap
interval. Seeds: the default model's evaluation (model and every baseline) repeated on the test
flights of each seed's split. Writes reports/studies/ (results.json, every figure; metrics.json,
its headline scalars; report.md) and logs it to the experiment `mlflow.experiments.studies`.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import mlflow
import numpy as np
import pandas as pd

from mlfst import STATES, atomic, tracking
from mlfst.data.windows import Scaling, build_windows, future_displacement, load_split
from mlfst.evaluation.protocols.base import evaluate_test
from mlfst.evaluation.protocols.score import flight_parameters
from mlfst.evaluation.report import generalise as report_generalise
from mlfst.evaluation.report.markdown import ci, name, verdict
from mlfst.evaluation.result import Evaluation
from mlfst.evaluation.scoring.metrics import state_metrics, trajectory_errors
from mlfst.evaluation.scoring.regions_anticipation import anticipation_summary, region_scores
from mlfst.evaluation.scoring.uncertainty import FlightBootstrap, f1_difference
from mlfst.evaluation.stages.studies import seed_config, seed_dir, single_task_dir
from mlfst.kinematics import horizon_steps
from mlfst.model.module import MLFSTModule, load_model
from mlfst.model.predict import forecast_windows
from mlfst.paths import resolve

log = logging.getLogger(__name__)

DEFAULT_SEED_NOTE = "the pipeline's own split"


def multitask(joint: MLFSTModule, trajectory_only: MLFSTModule, state_only: MLFSTModule,
              test: Mapping[str, np.ndarray], steps: Mapping[str, int],
              cfg: Mapping[str, Any]) -> dict[str, Any]:
    """Joint minus single-task, per task, on the same test windows (paired intervals); `steps`
    are the reported horizons' step indices."""
    ends = np.asarray(test["ends"])
    hp = joint.hparams
    threshold = float(cfg["evaluate"]["threshold"])
    true = future_displacement(test, ends, hp.hs)
    labels = np.asarray(test["labels"][ends])
    boot = FlightBootstrap(np.asarray(test["flight"][ends]), int(cfg["evaluate"]["bootstrap"]),
                           int(cfg["seed"]))
    out: dict[str, Any] = {"windows": len(ends), "trajectory": {}, "states": {}}
    preds, window_forecasts = {}, {}
    for key, module in (("joint", joint), ("trajectory_only", trajectory_only),
                        ("state_only", state_only)):
        f = forecast_windows(module, test, ends, Scaling.from_dict(module.hparams.scaling),
                             progress=False)
        window_forecasts[key] = f
        preds[key] = (f.probs, trajectory_errors(f.disp, true)["3d"])
    for key in ("joint", "trajectory_only"):
        err = preds[key][1]
        out["trajectory"][key] = {h: boot.mean(err[:, k]).to_dict() for h, k in steps.items()}
    out["trajectory"]["joint_minus_single"] = {
        h: boot.mean(preds["joint"][1][:, k] - preds["trajectory_only"][1][:, k]).to_dict()
        for h, k in steps.items()}
    turn = STATES.index("TURN")
    on = {key: (preds[key][0] >= threshold).astype(int) for key in ("joint", "state_only")}
    for key in ("joint", "state_only"):
        m = state_metrics(labels, preds[key][0], threshold)
        out["states"][key] = {"macro_f1": m["macro"]["f1"],
                              "TURN_f1": m["per_class"]["TURN"]["f1"]}
    out["states"]["joint_minus_single"] = {
        "macro_f1": f1_difference(boot, labels, on["joint"], on["state_only"]).to_dict(),
        "TURN_f1": f1_difference(boot, labels, on["joint"], on["state_only"], turn).to_dict()}
    level = float(cfg["evaluate"]["region_level"])
    if joint.regions is not None and trajectory_only.regions is not None:
        out["regions"] = regions_comparison(
            {k: (preds[k][1], window_forecasts[k].radius(m.regions, level))
             for k, m in (("joint", joint), ("trajectory_only", trajectory_only))},
            boot, steps, level)
    if joint.ahead_steps and joint.ahead_steps == state_only.ahead_steps:
        out["anticipation"] = anticipation_comparison(
            test, ends, joint, window_forecasts["joint"].ahead,
            window_forecasts["state_only"].ahead, cfg)
    return out


def regions_comparison(per_model: Mapping[str, tuple[np.ndarray, np.ndarray]],
                       boot: FlightBootstrap, steps: Mapping[str, int],
                       level: float) -> dict[str, Any]:
    """Coverage and mean radius of the joint and trajectory-only regions, and joint minus
    single in interval score (paired)."""
    scores = {k: region_scores(e, r, level) for k, (e, r) in per_model.items()}
    out: dict[str, Any] = {"level": level}
    for k, (_, radius) in per_model.items():
        out[k] = {h: {"coverage": boot.mean(scores[k]["covered"][:, j]).to_dict(),
                      "radius_m": boot.mean(radius[:, j]).to_dict()} for h, j in steps.items()}
    out["joint_minus_single"] = {
        h: boot.mean(scores["joint"]["interval_score"][:, j]
                     - scores["trajectory_only"]["interval_score"][:, j]).to_dict()
        for h, j in steps.items()}
    return out


def anticipation_comparison(test: Mapping[str, np.ndarray], ends: np.ndarray,
                            joint: MLFSTModule, joint_ahead: np.ndarray,
                            state_ahead: np.ndarray, cfg: Mapping[str, Any]) -> dict[str, Any]:
    """Anticipation macro F1 of the joint and state-only models, all and transition windows,
    with joint minus single (paired)."""
    return anticipation_summary(
        np.asarray(test["labels"]), ends, np.asarray(test["flight"][ends]),
        joint.hparams.anticipate_s, joint.ahead_steps,
        {"model": joint_ahead, "state_only": state_ahead}, float(cfg["evaluate"]["threshold"]),
        int(cfg["evaluate"]["bootstrap"]), int(cfg["seed"]))


def seed_summary(results: Evaluation) -> dict[str, Any]:
    """The figures of one seed's evaluation that the spread is taken over."""
    traj, horizons = results.trajectory, results.horizons
    model_minus = results.trajectory_intervals["model_minus"]
    return {
        "test_flights": results.flights, "test_windows": results.windows,
        "model": {h: traj["model"]["all"]["3d"][h]["mean"] for h in horizons},
        "baselines": {b: {h: traj[b]["all"]["3d"][h]["mean"] for h in horizons}
                      for b in traj if b != "model"},
        "best_baseline": dict(results.best_baseline),
        "model_minus_best": {h: model_minus[b][h] for h, b in results.best_baseline.items()},
        "macro_f1": results.states["macro"]["f1"],
        "TURN_f1": results.states["per_class"]["TURN"]["f1"],
        "state_baselines_macro_f1": {k: v["macro"]["f1"]
                                     for k, v in results.state_baselines.items()},
    }


def spread(values: Sequence[float]) -> dict[str, float]:
    v = np.asarray(values, dtype=float)
    return {"mean": float(v.mean()), "sd": float(v.std(ddof=1)) if len(v) > 1 else 0.0,
            "min": float(v.min()), "max": float(v.max())}


def seeds_spread(per_seed: Mapping[int, Mapping[str, Any]], horizons: Sequence[str],
                 ) -> dict[str, Any]:
    first = next(iter(per_seed.values()))
    out: dict[str, Any] = {"model": {h: spread([s["model"][h] for s in per_seed.values()])
                                     for h in horizons}}
    out["baselines"] = {b: {h: spread([s["baselines"][b][h] for s in per_seed.values()])
                            for h in horizons} for b in first["baselines"]}
    out["macro_f1"] = spread([s["macro_f1"] for s in per_seed.values()])
    out["TURN_f1"] = spread([s["TURN_f1"] for s in per_seed.values()])
    return out


def _seed_figure(per_seed: Mapping[int, Mapping[str, Any]], horizons: Sequence[str],
                 path: Path) -> Path:
    keys = ["model", *sorted({b for s in per_seed.values() for b in s["best_baseline"].values()}),
            "constant_velocity"]
    keys = list(dict.fromkeys(keys))
    fig, axes = plt.subplots(1, len(horizons), figsize=(4.2 * len(horizons), 3.6))
    for ax, h in zip(np.atleast_1d(axes), horizons, strict=True):
        for i, key in enumerate(keys):
            vals = [s["model"][h] if key == "model" else s["baselines"][key][h]
                    for s in per_seed.values()]
            ax.scatter(np.full(len(vals), i) + np.linspace(-0.12, 0.12, len(vals)), vals,
                       color="black" if key == "model" else f"C{i}", s=18)
        ax.set_xticks(range(len(keys)), [name(k) for k in keys], rotation=25, ha="right",
                      fontsize=8)
        ax.set_title(f"t + {h[:-1]} s")
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3, axis="y")
    np.atleast_1d(axes)[0].set_ylabel("mean 3-D error (m)")
    fig.suptitle(f"Test error over {len(per_seed)} split seeds (one dot per seed)", y=1.02)
    atomic.write_with(path, lambda p: fig.savefig(p, format="png", dpi=110, bbox_inches="tight"))
    plt.close(fig)
    return path


def forecast_rows(mt: Mapping[str, Any]) -> list[str]:
    """Rows of the multi-task table for the regions and anticipation, when scored."""
    rows = []
    reg = mt.get("regions")
    if reg:
        for h, d in reg["joint_minus_single"].items():
            j, s = reg["joint"][h], reg["trajectory_only"][h]
            rows.append(
                f"| regions | {reg['level']:.0%} coverage / mean radius t+{h[:-1]} s, interval "
                f"score difference | {j['coverage']['estimate']:.3f} / "
                f"{j['radius_m']['estimate']:.2f} m | {s['coverage']['estimate']:.3f} / "
                f"{s['radius_m']['estimate']:.2f} m | {ci(d, '+.3f')} | joint {verdict(d)} |")
    ant = mt.get("anticipation")
    if ant:
        for h, d in ant["model_minus"]["state_only"].get("transition", {}).items():
            j = ant["predictors"]["model"]["transition"][h]["f1_macro"]["estimate"]
            s = ant["predictors"]["state_only"]["transition"][h]["f1_macro"]["estimate"]
            rows.append(f"| anticipation | macro F1 at t+{h[:-1]} s, transition windows | "
                        f"{j:.3f} | {s:.3f} | {ci(d, '+.3f')} | joint "
                        f"{verdict(d, lower_is_better=False)} |")
    return rows


def markdown(mt: Mapping[str, Any], per_seed: Mapping[int, Mapping[str, Any]],
             seeds: Mapping[str, Any], trained: Mapping[str, Mapping[str, Any]],
             default_seed: int, horizons: Sequence[str]) -> str:
    tv = {h: verdict(mt["trajectory"]["joint_minus_single"][h]) for h in horizons}
    sv = {k: verdict(mt["states"]["joint_minus_single"][k], lower_is_better=False)
          for k in ("macro_f1", "TURN_f1")}
    lines = [
        "# MLF-ST studies: the multi-task claim and the spread over split seeds",
        "",
        "## Does one shared model do both tasks as well as two?",
        "",
        "The joint model is the pipeline's (models/model.ckpt); each single-task model has the "
        "same trunk, windows, seed and training budget with the other task's loss weight set "
        f"to 0. All three are scored on the same {mt['windows']:,} test windows; intervals "
        "are paired flight-bootstrap 95 % intervals of the difference (joint − single).",
        "",
        "| task | figure | joint | single-task | joint − single [95 % CI] | verdict |",
        "|---|---|---|---|---|---|",
    ]
    for h in horizons:
        lines.append(
            f"| trajectory | mean 3-D error t+{h[:-1]} s (m) | "
            f"{mt['trajectory']['joint'][h]['estimate']:.3f} | "
            f"{mt['trajectory']['trajectory_only'][h]['estimate']:.3f} | "
            f"{ci(mt['trajectory']['joint_minus_single'][h], '+.3f')} | joint {tv[h]} |")
    for k, label in (("macro_f1", "macro F1"), ("TURN_f1", "TURN F1")):
        lines.append(
            f"| state | {label} | {mt['states']['joint'][k]:.3f} | "
            f"{mt['states']['state_only'][k]:.3f} | "
            f"{ci(mt['states']['joint_minus_single'][k], '+.3f')} | joint {sv[k]} |")
    lines += forecast_rows(mt)
    lines += ["", "Training (epochs until early stopping or max_epochs, best validation loss):",
              ""]
    for key, t in trained.items():
        lines.append(f"- {key}: {t['epochs']} epochs, {t['wall_s']:.0f} s, best val/loss "
                     f"{t['best_val_loss']:.4f}")
    lines += [
        "",
        "## Spread over split seeds",
        "",
        f"The default pipeline from the split on (split, windows, training, every baseline) "
        f"with {len(per_seed)} seeds; seed {default_seed} is {DEFAULT_SEED_NOTE}. Each seed "
        "puts different flights in the test set, so this spread is what a reader should "
        "expect between two honest runs of the same code.",
        "",
        "| seed | test flights | " + " | ".join(f"model t+{h[:-1]} s" for h in horizons)
        + " | best baseline at 3 s | model − it at 3 s [95 % CI] | macro F1 | TURN F1 |",
        "|---|---|" + "---|" * len(horizons) + "---|---|---|---|",
    ]
    last = horizons[-1]
    for seed, s in per_seed.items():
        b = s["best_baseline"][last]
        lines.append(
            f"| {seed} | {s['test_flights']} | "
            + " | ".join(f"{s['model'][h]:.3f}" for h in horizons)
            + f" | {name(b)} {s['baselines'][b][last]:.3f} | "
            f"{ci(s['model_minus_best'][last], '+.3f')} | {s['macro_f1']:.3f} | "
            f"{s['TURN_f1']:.3f} |")
    lines += ["", "Across seeds (mean ± sd, min – max):", "",
              "| figure | model | " + " | ".join(name(b) for b in seeds["baselines"]) + " |",
              "|---|---|" + "---|" * len(seeds["baselines"])]
    for h in horizons:
        cell = [seeds["model"][h], *(seeds["baselines"][b][h] for b in seeds["baselines"])]
        lines.append(f"| mean 3-D error t+{h[:-1]} s (m) | " + " | ".join(
            f"{c['mean']:.3f} ± {c['sd']:.3f} ({c['min']:.3f} – {c['max']:.3f})" for c in cell)
            + " |")
    for k, label in (("macro_f1", "macro F1"), ("TURN_f1", "TURN F1")):
        c = seeds[k]
        lines.append(f"| {label} | {c['mean']:.3f} ± {c['sd']:.3f} ({c['min']:.3f} – "
                     f"{c['max']:.3f}) |" + " – |" * len(seeds["baselines"]))
    lines += ["", "![seeds](figures/seeds.png)", ""]
    return "\n".join(lines)


def headline(results: Mapping[str, Any]) -> dict[str, float]:
    """The scalars of a studies results.json that `dvc metrics show` and MLflow get: joint minus
    single-task per task and horizon, the model's error and macro F1 over split seeds."""
    mt, seeds = results["multitask"], results["seed_spread"]
    flat = {f"multitask/{task}_{h}": iv["estimate"]
            for task, d in (("traj_joint_minus_single", mt["trajectory"]["joint_minus_single"]),
                            ("state_joint_minus_single", mt["states"]["joint_minus_single"]),
                            ("regions_joint_minus_single",
                             mt.get("regions", {}).get("joint_minus_single", {})))
            for h, iv in d.items()}
    for h, iv in (mt.get("anticipation", {}).get("model_minus", {}).get("state_only", {})
                  .get("transition", {}).items()):
        flat[f"multitask/ahead_joint_minus_single_transition_{h}"] = iv["estimate"]
    for h, v in seeds["model"].items():
        flat[f"seeds/model_fde_{h}_mean_m"] = v["mean"]
        flat[f"seeds/model_fde_{h}_sd_m"] = v["sd"]
    flat["seeds/macro_f1_mean"] = seeds["macro_f1"]["mean"]
    flat["seeds/macro_f1_sd"] = seeds["macro_f1"]["sd"]
    return flat


def report(cfg: Mapping[str, Any]) -> dict[str, Any]:
    out_dir = resolve("reports/studies")
    joint = load_model(resolve("models/model.ckpt"))
    singles = {task: load_model(single_task_dir(task) / "model.ckpt")
               for task in ("trajectory", "state")}
    test = load_split(resolve("data/windows/test"))
    steps = horizon_steps(cfg["evaluate"]["horizons_s"], joint.hparams.hz, joint.hparams.hs)
    horizons = list(steps)
    log.info("multi-task comparison on %d test windows", len(test["ends"]))
    mt = multitask(joint, singles["trajectory"], singles["state"], test, steps, cfg)
    trained = {"joint": json.loads(resolve("models/train.json").read_text()),
               **{f"{t} only": json.loads((single_task_dir(t) / "train.json").read_text())
                  for t in singles}}

    labelled = pd.read_parquet(resolve("data/labelled/steps.parquet"))
    params = flight_parameters(labelled)
    hz = float(cfg["data"]["resample_hz"])
    default_seed = int(cfg["seed"])
    per_seed: dict[int, dict[str, Any]] = {}
    for seed in [default_seed, *[int(s) for s in cfg["studies"]["seeds"]]]:
        seed_cfg = seed_config(cfg, seed)
        if seed == default_seed:
            module, splits_path = joint, resolve("data/splits/splits.json")
        else:
            module = load_model(seed_dir(seed) / "model.ckpt")
            splits_path = seed_dir(seed) / "splits.json"
        splits = json.loads(splits_path.read_text())
        per_split, _ = build_windows(labelled, splits, seed_cfg["windows"], hz)
        log.info("seed %d: evaluating on %d test flights", seed, len(splits["test"]))
        per_seed[seed] = seed_summary(evaluate_test(module, per_split, seed_cfg, params,
                                                    progress=False))
        if seed != default_seed:
            trained[f"seed {seed}"] = json.loads((seed_dir(seed) / "train.json").read_text())
    seeds = seeds_spread(per_seed, horizons)
    # leave one value out, for the values make studies holds out (study leave-out)
    held = {h: json.loads((resolve("studies/leave_out") / h / "results.json").read_text())
            for h in cfg["evaluate"].get("leave_out", {}).get("studies", [])
            if (resolve("studies/leave_out") / h / "results.json").exists()}
    results = {"multitask": mt, "seeds": {str(k): v for k, v in per_seed.items()},
               "seed_spread": seeds, "trained": trained, "leave_out": held}
    atomic.write_json(out_dir / "results.json", results)
    atomic.write_json(out_dir / "metrics.json", headline(results))
    fig = _seed_figure(per_seed, horizons, out_dir / "figures" / "seeds.png")
    text = markdown(mt, per_seed, seeds, trained, default_seed, horizons)
    if held:
        text += "\n" + "\n".join(["## Leave one value out", "", *(
            line for h, r in held.items()
            for line in report_generalise.block("leave_out", r, f"Leave {h} out"))])
    atomic.write_text(out_dir / "report.md", text)
    with tracking.mlflow_run("study-report", run_name="studies report",
                             experiment=cfg["mlflow"]["experiments"]["studies"]):
        mlflow.set_tag("study", "report")
        mlflow.log_metrics(headline(results))
        for f in (out_dir / "metrics.json", out_dir / "results.json", out_dir / "report.md", fig):
            mlflow.log_artifact(str(f))
    print(text)
    return results
