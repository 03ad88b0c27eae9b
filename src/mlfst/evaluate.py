"""Stage `evaluate`: the model and its baselines on the test flights, in metres.

`evaluate_windows` is the core: given step arrays and window ends it runs the model, the
constant-velocity baseline and (when given) a ridge model, and returns every figure. The stage
applies it to the test split; `evaluate_folder` to any folder of CMU-format flights.
"""

from __future__ import annotations

import json
import logging
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import mlflow
import numpy as np
import pandas as pd
import torch
from sklearn.linear_model import Ridge
from tqdm import tqdm

from mlfst import STATES, atomic, report, tracking
from mlfst.baselines import constant_velocity, fit_ridge, predict_ridge
from mlfst.labels import label_steps
from mlfst.metrics import (
    horizon_steps,
    label_set_names,
    state_metrics,
    trajectory_errors,
    trajectory_metrics,
)
from mlfst.model import MLFSTModule
from mlfst.paths import resolve
from mlfst.prepare import prepare_folder
from mlfst.windows import (
    Scaling,
    future_targets,
    gather_inputs,
    load_split,
    scale_steps,
    split_arrays,
    to_displacement,
    window_ends,
)

log = logging.getLogger(__name__)


def load_model(path: str | Path) -> MLFSTModule:
    """A trained checkpoint; plain hyperparameters only, so weights_only loading works."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no model at {path}: run `make repro` (or pass --model)")
    module = MLFSTModule.load_from_checkpoint(path, map_location="cpu", weights_only=True)
    return module.eval()


def predict(module: MLFSTModule, arrays: Mapping[str, np.ndarray], ends: np.ndarray,
            scaling: Scaling, batch_size: int = 2048, progress: bool = True,
            ) -> tuple[np.ndarray, np.ndarray]:
    """State probabilities (n, 5) and predicted displacements in metres (n, HS, 3)."""
    ws, hs = module.hparams.ws, module.hparams.hs
    probs, trajs = [], []
    with torch.no_grad():
        for a in tqdm(range(0, len(ends), batch_size), desc="predict", unit="batch",
                      disable=not progress):
            e = ends[a:a + batch_size]
            x = torch.from_numpy(gather_inputs(arrays["steps"], arrays["pos"], e, ws, scaling))
            p, traj = module.predict_metres(x)
            traj = to_displacement(traj.numpy().astype(np.float64), arrays, e, module.hparams.hz,
                                   module.hparams.target)
            probs.append(p.numpy())
            trajs.append(traj)
    if not probs:
        return np.zeros((0, len(STATES))), np.zeros((0, hs, 3))
    return np.concatenate(probs), np.concatenate(trajs)


def evaluate_windows(module: MLFSTModule, arrays: Mapping[str, np.ndarray], ends: np.ndarray,
                     scaling: Scaling, eval_cfg: Mapping[str, Any], ridge: Ridge | None = None,
                     progress: bool = True) -> dict[str, Any]:
    """Every figure for the model and the baselines on the windows ending at `ends`."""
    hp = module.hparams
    steps = horizon_steps(eval_cfg["horizons_s"], hp.hz, hp.hs)
    true = future_targets(arrays, ends, hp.hs, hp.hz, "displacement")
    airborne = np.asarray(arrays["airborne"][ends], dtype=bool)
    prob, traj = predict(module, arrays, ends, scaling, progress=progress)
    predictions = {"model": traj,
                   "constant_velocity": constant_velocity(np.asarray(arrays["vel"][ends],
                                                                     dtype=np.float64),
                                                          hp.hs, hp.hz)}
    if ridge is not None:
        x = gather_inputs(arrays["steps"], arrays["pos"], ends, hp.ws, scaling)
        predictions["ridge"] = predict_ridge(ridge, x, hp.hs)
    labels = np.asarray(arrays["labels"][ends])
    return {
        "windows": len(ends),
        "flights": len(np.unique(np.asarray(arrays["flight"][ends]))),
        "trajectory": {name: trajectory_metrics(p, true, airborne, steps)
                       for name, p in predictions.items()},
        "states": state_metrics(labels, prob, float(eval_cfg["threshold"])),
        "_arrays": {"true": true, "airborne": airborne, "prob": prob, "labels": labels,
                    "predictions": predictions, "steps": steps,
                    "errors_3d": {name: trajectory_errors(p, true)["3d"]
                                  for name, p in predictions.items()}},
    }


def ridge_from_train(train: Mapping[str, np.ndarray], scaling: Scaling, ws: int, hs: int,
                     hz: float, eval_cfg: Mapping[str, Any], seed: int) -> Ridge:
    """The ridge baseline fitted on (a seeded sample of) the training windows."""
    ends = np.asarray(train["ends"])
    cap = int(eval_cfg["ridge_max_windows"])
    if len(ends) > cap:
        ends = np.sort(np.random.default_rng(seed).choice(ends, cap, replace=False))
    x = gather_inputs(train["steps"], train["pos"], ends, ws, scaling)
    y = future_targets(train, ends, hs, hz, "displacement")
    return fit_ridge(x, y, float(eval_cfg["ridge_alpha"]))


def headline(results: Mapping[str, Any]) -> dict[str, float]:
    """The flat test/... metrics logged to MLflow and DVC."""
    out: dict[str, float] = {}
    for name, tm in results["trajectory"].items():
        prefix = "test" if name == "model" else f"test_{name}"
        for h, s in tm["all"]["3d"].items():
            out[f"{prefix}/fde_{h}_m"] = s["mean"]
            out[f"{prefix}/fde_{h}_median_m"] = s["median"]
            out[f"{prefix}/fde_{h}_p90_m"] = s["p90"]
        for h, s in tm["airborne"]["3d"].items():
            out[f"{prefix}/fde_{h}_airborne_m"] = s["mean"]
        out[f"{prefix}/ade_m"] = tm["all"]["ade_3d_mean"]
    st = results["states"]
    out["test/f1_macro"] = st["macro"]["f1"]
    out["test/f1_micro"] = st["micro"]["f1"]
    out["test/exact_match"] = st["exact_match"]
    for s, v in st["per_class"].items():
        out[f"test/f1_{s}"] = v["f1"]
    return out


def public(results: Mapping[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in results.items() if not k.startswith("_")}


def write_outputs(results: Mapping[str, Any], out_dir: Path, title: str) -> list[Path]:
    """metrics.json, DVC plot data, PNG figures and report.md under out_dir."""
    metrics = {"headline": headline(results), **public(results)}
    atomic.write_json(out_dir / "metrics.json", metrics)
    arr = results["_arrays"]
    q = np.linspace(0, 1, 201)
    quant = {"quantile": q}
    for name, key in (("model", "model"), ("cv", "constant_velocity"), ("ridge", "ridge")):
        if key in arr["errors_3d"]:
            err = arr["errors_3d"][key]
            for h, k in arr["steps"].items():
                quant[f"{name}_{h}_m"] = np.quantile(err[:, k], q)
    plots = out_dir / "plots"
    atomic.write_with(plots / "error_quantiles.csv",
                      lambda p: pd.DataFrame(quant).round(4).to_csv(p, index=False))
    states = pd.DataFrame({"actual": label_set_names(arr["labels"]),
                           "predicted": label_set_names((arr["prob"] >= 0.5).astype(int))})
    atomic.write_with(plots / "states.csv", lambda p: states.to_csv(p, index=False))
    figures = report.figures(results, out_dir / "figures")
    atomic.write_text(out_dir / "report.md", report.markdown(results, title))
    return [out_dir / "metrics.json", out_dir / "report.md", *figures]


def log_to_mlflow(results: Mapping[str, Any], files: list[Path], module: MLFSTModule,
                  sample_x: np.ndarray) -> None:
    from mlfst import export

    mlflow.log_metrics({k: v for k, v in headline(results).items() if np.isfinite(v)})
    for f in files:
        mlflow.log_artifact(str(f), artifact_path="reports" if f.suffix != ".png" else "figures")
    # the exportable network with its metadata, registered (evaluate.registered_model, default
    # "mlfst") so that `mlfst monitor --model models:/mlfst/N` finds it
    export.log_model(module, sample_x, export.registered_model_name(module))


def run(cfg: Mapping[str, Any]) -> dict[str, Any]:
    module = load_model(resolve("models/model.ckpt"))
    scaling = Scaling.from_dict(module.hparams.scaling)
    windows = resolve("data/windows")
    test, train = load_split(windows / "test"), load_split(windows / "train")
    ridge = ridge_from_train(train, scaling, module.hparams.ws, module.hparams.hs,
                             module.hparams.hz, cfg["evaluate"], int(cfg["seed"]))
    results = evaluate_windows(module, test, np.asarray(test["ends"]), scaling, cfg["evaluate"],
                               ridge)
    files = write_outputs(results, resolve("reports"), "test flights of the default split")
    train_info = json.loads(resolve("models/train.json").read_text())
    sample = gather_inputs(test["steps"], test["pos"], np.asarray(test["ends"][:8]),
                           module.hparams.ws, scaling)
    with tracking.mlflow_run("evaluate", run_id=train_info["mlflow_run_id"]):
        log_to_mlflow(results, files, module, sample)
    print(report.console_table(results))
    return public(results)


def evaluate_folder(folder: str | Path, model_path: str | Path | None = None,
                    log_mlflow: bool = True) -> dict[str, Any]:
    """A trained model and the baselines on any folder of CMU-format flights; prints the table.

    Preparation and labelling use the configuration the model was trained with (stored in its
    checkpoint); every flight of the folder is a test flight. The ridge baseline needs the
    pipeline's training windows and is left out when they are absent.
    """
    module = load_model(model_path or resolve("models/model.ckpt"))
    cfg = module.hparams.config
    scaling = Scaling.from_dict(module.hparams.scaling)
    ws, hs = module.hparams.ws, module.hparams.hs
    steps, dropped = prepare_folder(Path(folder), cfg["data"], routes=None)
    for d in dropped:
        log.warning("flight %s left out: %s", d["flight"], d["reason"])
    labelled = label_steps(steps, float(cfg["data"]["resample_hz"]), cfg["labels"])
    flights = sorted(labelled["flight"].unique())
    arrays = split_arrays(labelled, flights, scaling.features)
    ends = window_ends(arrays.pop("segment_key"), ws, hs, 1)
    if len(ends) == 0:
        raise ValueError(f"no flight in {folder} is long enough for a window of {ws} + {hs} "
                         f"steps at {cfg['data']['resample_hz']} Hz")
    arrays["steps"] = scale_steps(arrays["steps"], scaling)
    train_dir = resolve("data/windows/train")
    ridge = (ridge_from_train(load_split(train_dir), scaling, ws, hs,
                              float(cfg["data"]["resample_hz"]), cfg["evaluate"], int(cfg["seed"]))
             if (train_dir / "ends.npy").exists() else None)
    results = evaluate_windows(module, arrays, ends, scaling, cfg["evaluate"], ridge)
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
    return public(results)
