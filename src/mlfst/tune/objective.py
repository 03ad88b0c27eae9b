"""One trial: sample the space, compose its config, train it with `train.fit`, score it.

The objective, minimised, does not depend on the loss weights (a run cannot win by scaling its
loss down): val mean 3-D error at the horizon divided by the constant-velocity baseline's on the
same validation windows, plus (1 - val macro F1).
"""

from __future__ import annotations

import contextlib
import os
import socket
import tempfile
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import optuna
import pytorch_lightning as pl
import yaml
from mlflow.entities import Metric, Param
from mlflow.tracking import MlflowClient
from mlflow.utils.mlflow_tags import MLFLOW_PARENT_RUN_ID
from pytorch_lightning.callbacks import Callback

from mlfst import tracking
from mlfst.config import flatten
from mlfst.model.train import fit
from mlfst.paths import resolve
from mlfst.tune.cache import cached_windows, cv_fde
from mlfst.tune.context import Context, objective_step, trial_config
from mlfst.tune.retry import with_retry
from mlfst.tune.space import suggest
from mlfst.tune.storage import claimed, wants_baseline

OBJECTIVE_TEXT = ("val FDE@h / constant-velocity FDE@h on the same windows + (1 - val macro F1), "
                  "minimised")


def objective_value(fde_m: float, cv_fde_m: float, f1_macro: float) -> float:
    return fde_m / cv_fde_m + (1.0 - f1_macro)


class TrialReporter(Callback):
    """Reports the objective after every validation, and stops training when Optuna prunes."""

    def __init__(self, trial: optuna.Trial, cv_fde_m: float, horizon_s: int,
                 client: MlflowClient, run_id: str) -> None:
        self.trial, self.cv, self.horizon = trial, cv_fde_m, horizon_s
        self.client, self.run_id = client, run_id
        self.epochs: list[dict[str, float]] = []
        self.pruned = False

    def on_validation_end(self, trainer: pl.Trainer, module: pl.LightningModule) -> None:
        if trainer.sanity_checking:
            return
        m = {k: float(v) for k, v in trainer.callback_metrics.items() if k.startswith("val/")}
        value = objective_value(m[f"val/fde_{self.horizon}s_m"], self.cv, m["val/f1_macro"])
        self.epochs.append({**m, "objective": value, "epoch": trainer.current_epoch})
        with_retry(self.client.log_metric, self.run_id, "tune/objective", value,
                   step=trainer.global_step)
        self.trial.report(value, trainer.current_epoch)
        if self.trial.should_prune():
            # Stop like early stopping rather than raising through Lightning's teardown.
            self.pruned, trainer.should_stop = True, True

    def chosen(self) -> dict[str, float]:
        """The epoch train.run would keep (lowest val/loss); the last one when pruned."""
        if self.pruned:
            return self.epochs[-1]
        return min(self.epochs, key=lambda e: e.get("val/loss", np.inf))


class Objective:
    def __init__(self, ctx: Context, parent_run_id: str, worker: int) -> None:
        self.ctx, self.parent_run_id, self.worker = ctx, parent_run_id, worker
        self.client = tracking.client()
        self.cache_root = resolve(str(ctx.tune["cache_dir"]))

    def __call__(self, trial: optuna.Trial) -> float:
        if claimed(trial.study, before=trial.number) >= self.ctx.n_trials:
            # Another worker took the last place at the same moment: give this one back.
            trial.set_user_attr("surplus", True)
            return float("nan")
        trial.set_user_attr("worker", {"host": socket.gethostname(), "pid": os.getpid(),
                                       "index": self.worker})
        if self.worker == 0 and wants_baseline(trial.study, self.ctx):
            trial.set_user_attr("baseline", True)  # BaselineFirst gives it the base values
        values = suggest(trial, self.ctx.space, self.ctx.base)
        trial.set_user_attr("config_values", values)  # what tuned.yaml is written from
        cfg = trial_config(self.ctx, values)
        started = time.perf_counter()
        windows_dir, built = cached_windows(cfg, self.cache_root)
        trial.set_user_attr("windows_built_s", round(time.perf_counter() - started, 1)
                            if built else 0.0)
        cv = cv_fde(windows_dir / "val", int(cfg["windows"]["hs"]),
                    float(cfg["data"]["resample_hz"]), objective_step(self.ctx, cfg))
        run_id = self.start_run(trial, cfg, values)
        trial.set_user_attr("mlflow_run_id", run_id)
        try:
            return self.train(trial, cfg, windows_dir, run_id, cv)
        except optuna.TrialPruned:
            raise
        except BaseException as exc:
            self.end_run(run_id, "failed", {}, f"{type(exc).__name__}: {exc}")
            raise

    def start_run(self, trial: optuna.Trial, cfg: Mapping[str, Any],
                  values: Mapping[str, Any]) -> str:
        tags = {**self.ctx.run_tags, "stage": "tune-trial", MLFLOW_PARENT_RUN_ID:
                self.parent_run_id, "optuna.study": self.ctx.study,
                "optuna.trial": str(trial.number), "trial_state": "running"}
        run = with_retry(self.client.create_run, self.ctx.experiment_id,
                         run_name=f"{self.ctx.study} trial {trial.number}", tags=tags)
        rid = run.info.run_id
        params = {**{f"tune.{k}": v for k, v in trial.params.items()},
                  **{f"tune.set.{k}": v for k, v in values.items()}, **flatten(dict(cfg))}
        items = [Param(k, str(v)[:6000]) for k, v in params.items()]
        for i in range(0, len(items), 100):
            with_retry(self.client.log_batch, rid, params=items[i:i + 100])
        with_retry(self.client.log_text, rid, yaml.safe_dump(dict(cfg), sort_keys=False),
                   "config.yaml")
        return rid

    def train(self, trial: optuna.Trial, cfg: Mapping[str, Any], windows_dir: Path,
              run_id: str, cv: float) -> float:
        horizon = self.ctx.horizon_s
        reporter = TrialReporter(trial, cv, horizon, self.client, run_id)
        started = time.perf_counter()
        with tempfile.TemporaryDirectory(prefix="mlfst-trial-") as models:
            try:
                fit(cfg, windows_dir, Path(models), run_id, extra_callbacks=[reporter],
                    progress=False)
            except SystemExit as exc:
                # Lightning turns Ctrl-C into sys.exit(1), which Optuna would not record:
                # make it the interrupt it was, so the trial is failed and the study stops.
                raise KeyboardInterrupt from exc
        if not reporter.epochs:
            raise RuntimeError("training ended before its first validation")
        e = reporter.chosen()
        final = {"objective": e["objective"], f"cv_fde_{horizon}s_m": cv,
                 f"fde_{horizon}s_rel_cv": e[f"val/fde_{horizon}s_m"] / cv,
                 "epoch": e["epoch"], "epochs_run": len(reporter.epochs),
                 "wall_s": time.perf_counter() - started,
                 **{k.replace("val/", "val_"): v for k, v in e.items() if k.startswith("val/")}}
        for k in ("objective", f"cv_fde_{horizon}s_m", f"fde_{horizon}s_rel_cv", "epochs_run",
                  "wall_s", "val_f1_macro", f"val_fde_{horizon}s_m"):
            trial.set_user_attr(k, float(final[k]))
        state = "pruned" if reporter.pruned else "complete"
        self.end_run(run_id, state, final)
        if reporter.pruned:
            raise optuna.TrialPruned(f"at epoch {e['epoch']}")
        return float(e["objective"])

    def end_run(self, run_id: str, state: str, final: Mapping[str, float],
                error: str | None = None) -> None:
        now = int(time.time() * 1000)
        metrics = [Metric(f"final/{k}", float(v), now, 0) for k, v in final.items()
                   if np.isfinite(v)]
        with contextlib.suppress(Exception):  # never lose the trial's result to its log
            with_retry(self.client.log_batch, run_id, metrics=metrics)
            with_retry(self.client.set_tag, run_id, "trial_state", state)
            if error:
                with_retry(self.client.set_tag, run_id, "error", error[:5000])
            with_retry(self.client.set_terminated, run_id,
                       "FAILED" if state == "failed" else "FINISHED")
