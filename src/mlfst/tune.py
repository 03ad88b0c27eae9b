"""`mlfst tune` (make tune): an Optuna study over the loss weights, window size and learning rate.

The study lives in an Optuna storage (sqlite:///optuna.db at the repository root by default), so
rerunning with the same study name continues it, and worker processes share it. `n_trials` is
the study's total of finished (complete or pruned) trials: workers stop when that many are
finished or running, and a trial that finds it would be one too many gives its place back.

Every trial is an MLflow child run under the study's parent run (experiment `mlfst-tune`), trained
by `train.fit` on windows built by the windows stage's code and cached per (WS, HS, strides).
The objective, minimised, does not depend on the loss weights (a run cannot win by scaling its
loss down): val mean 3-D error at 3 s divided by the constant-velocity baseline's on the same
validation windows, plus (1 - val macro F1). The best trial becomes conf/experiment/tuned.yaml.
"""

from __future__ import annotations

import contextlib
import ctypes
import fcntl
import hashlib
import json
import logging
import os
import shutil
import signal
import socket
import sqlite3
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import optuna
import pandas as pd
import pytorch_lightning as pl
import yaml
from mlflow.entities import Metric, Param
from mlflow.exceptions import MlflowException
from mlflow.tracking import MlflowClient
from mlflow.utils.mlflow_tags import MLFLOW_PARENT_RUN_ID
from optuna.trial import FrozenTrial, TrialState
from pytorch_lightning.callbacks import Callback

from mlfst import atomic, tracking
from mlfst.baselines import constant_velocity
from mlfst.config import as_dict, compose_config, flatten
from mlfst.paths import repo_root, resolve
from mlfst.schema import DataError
from mlfst.windows import build_windows, future_targets, load_split

log = logging.getLogger(__name__)

INPUTS = ("data/labelled/steps.parquet", "data/splits/splits.json")
FINISHED = (TrialState.COMPLETE, TrialState.PRUNED)
CACHED_SPLITS = ("train", "val")   # trials never touch the test flights
MAX_CONSECUTIVE_FAILURES = 3
T = TypeVar("T")


# --- settings -----------------------------------------------------------------------------------

@dataclass(frozen=True)
class Settings:
    """One `mlfst tune` invocation: CLI values, None where conf/tune decides."""

    n_trials: int | None = None
    study: str | None = None
    workers: int | None = None
    storage: str | None = None
    overrides: tuple[str, ...] = ()


@dataclass
class Context:
    """Everything a worker needs, composed from conf/ the same way in every process."""

    study: str
    n_trials: int
    workers: int
    storage: str                  # absolute URL
    tune: dict[str, Any]
    base_overrides: list[str]     # the user's overrides of the pipeline config
    base: dict[str, Any]          # the pipeline config they compose to
    experiment_id: str
    run_tags: dict[str, str] = field(default_factory=dict)


def split_overrides(overrides: Sequence[str]) -> tuple[str, list[str], list[str]]:
    """(tune group, tune.* overrides, pipeline overrides)."""
    group, tune_ov, base = "default", [], []
    for o in overrides:
        key, _, value = o.lstrip("+~").partition("=")
        if key == "tune":
            group = value
        elif key.startswith("tune."):
            tune_ov.append(o)
        else:
            base.append(o)
    return group, tune_ov, base


def storage_url(url: str) -> str:
    """A relative sqlite path is under the repository root, not the current directory."""
    prefix = "sqlite:///"
    if url.startswith(prefix) and not url[len(prefix):].startswith("/"):
        return f"{prefix}{repo_root() / url[len(prefix):]}"
    return url


def shown_url(url: str) -> str:
    """The URL without its password, and a sqlite file under the root as a relative path
    (what a committed tuned.yaml or a shared MLflow store should name)."""
    from sqlalchemy.engine import make_url

    prefix, root = "sqlite:///", f"{repo_root()}/"
    if url.startswith(prefix + root):
        return prefix + url[len(prefix + root):]
    return make_url(url).render_as_string(hide_password=True)


def build_context(settings: Settings) -> Context:
    group, tune_ov, base_ov = split_overrides(settings.overrides)
    composed = as_dict(compose_config([f"+tune={group}", *tune_ov, *base_ov]))
    tune = composed.pop("tune")
    return Context(
        study=settings.study or str(tune["study"]),
        n_trials=int(settings.n_trials if settings.n_trials is not None else tune["n_trials"]),
        workers=max(1, int(settings.workers or tune["workers"])),
        storage=storage_url(settings.storage or str(tune["storage"])),
        tune=tune, base_overrides=base_ov, base=as_dict(compose_config(base_ov)),
        experiment_id=with_retry(tracking.experiment_id, str(tune["mlflow_experiment"])),
        run_tags=tracking.run_tags("tune"),
    )


def require_inputs() -> None:
    for rel in INPUTS:
        if not resolve(rel).exists():
            raise DataError(resolve(rel), "missing: the tuner trains on the labelled steps and "
                                          "the flight split; run `dvc repro split` first")


# --- storage ------------------------------------------------------------------------------------

def with_retry(fn: Callable[..., T], *args: Any, attempts: int = 8, **kwargs: Any) -> T:
    """Call fn, retrying while a shared sqlite file is locked by another worker."""
    for i in range(attempts):
        try:
            return fn(*args, **kwargs)
        except Exception as exc:
            if "locked" not in str(exc).lower() or i == attempts - 1:
                raise
            time.sleep(0.2 * 2 ** i)
    raise AssertionError("unreachable")


def make_storage(ctx: Context) -> optuna.storages.RDBStorage:
    engine_kwargs: dict[str, Any] = {}
    if ctx.storage.startswith("sqlite:///"):
        path = Path(ctx.storage[len("sqlite:///"):].split("?")[0])
        path.parent.mkdir(parents=True, exist_ok=True)
        # WAL: readers do not block the writer; the timeout makes writers wait for each other.
        with contextlib.closing(sqlite3.connect(path, timeout=60)) as db:
            db.execute("PRAGMA journal_mode=WAL")
        engine_kwargs = {"connect_args": {"timeout": 120}}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        return optuna.storages.RDBStorage(
            ctx.storage, engine_kwargs=engine_kwargs,
            heartbeat_interval=int(ctx.tune["heartbeat_s"]), grace_period=int(ctx.tune["grace_s"]))


class BaselineFirst(optuna.samplers.BaseSampler):
    """TPE, except that a trial marked `baseline` takes the base config's values.

    Not enqueue_trial: on sqlite two workers can pop the same waiting trial and both run it.
    """

    def __init__(self, inner: optuna.samplers.BaseSampler, baseline: Mapping[str, Any]) -> None:
        self.inner, self.baseline = inner, dict(baseline)

    def infer_relative_search_space(self, study: optuna.Study, trial: FrozenTrial,
                                    ) -> dict[str, Any]:
        return self.inner.infer_relative_search_space(study, trial)

    def sample_relative(self, study: optuna.Study, trial: FrozenTrial,
                        search_space: dict[str, Any]) -> dict[str, Any]:
        return self.inner.sample_relative(study, trial, search_space)

    def sample_independent(self, study: optuna.Study, trial: FrozenTrial, param_name: str,
                           param_distribution: Any) -> Any:
        if trial.user_attrs.get("baseline") and param_name in self.baseline:
            return self.baseline[param_name]
        return self.inner.sample_independent(study, trial, param_name, param_distribution)

    def before_trial(self, study: optuna.Study, trial: FrozenTrial) -> None:
        self.inner.before_trial(study, trial)

    def after_trial(self, study: optuna.Study, trial: FrozenTrial, state: TrialState,
                    values: Sequence[float] | None) -> None:
        self.inner.after_trial(study, trial, state, values)


def make_sampler(ctx: Context, seed: int) -> BaselineFirst:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        tpe = optuna.samplers.TPESampler(
            seed=seed, n_startup_trials=int(ctx.tune["sampler"]["n_startup_trials"]),
            constant_liar=bool(ctx.tune["sampler"]["constant_liar"]))
    return BaselineFirst(tpe, baseline_params(ctx.tune["space"], ctx.base) or {})


def open_study(ctx: Context, create: bool = False) -> optuna.Study:
    p = ctx.tune["pruner"]
    pruner = optuna.pruners.MedianPruner(n_startup_trials=int(p["n_startup_trials"]),
                                         n_warmup_steps=int(p["n_warmup_steps"]),
                                         interval_steps=int(p["interval_steps"]))
    kwargs = {"study_name": ctx.study, "storage": make_storage(ctx), "pruner": pruner,
              "sampler": make_sampler(ctx, int(ctx.tune["seed"]))}
    if create:
        return with_retry(optuna.create_study, direction="minimize", load_if_exists=True,
                          **kwargs)
    return with_retry(optuna.load_study, **kwargs)


def reseed(study: optuna.Study, ctx: Context, worker: int) -> None:
    """A sampler seeded per trial: reruns and workers do not repeat each other's random draws."""
    study.sampler = make_sampler(ctx, int(ctx.tune["seed"]) + 1009 * worker + len(study.trials))


def claimed(study: optuna.Study, before: int | None = None) -> int:
    """Trials finished, plus those running (numbered below `before`, when given)."""
    n = 0
    for t in study.get_trials(deepcopy=False):
        running = t.state == TrialState.RUNNING and (before is None or t.number < before)
        n += t.state in FINISHED or running
    return n


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    with contextlib.suppress(OSError):  # a zombie is dead
        return Path(f"/proc/{pid}/stat").read_text().split(") ")[-1][:1] != "Z"
    return True


def reap_dead(study: optuna.Study) -> list[int]:
    """Fail the running trials whose worker is gone: on this host by pid, elsewhere by heartbeat.

    Their places in the budget free up; their MLflow runs are closed as failed in the summary.
    """
    dead = []
    for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        w = t.user_attrs.get("worker") or {}
        if w.get("host") == socket.gethostname() and w.get("pid") and not pid_alive(w["pid"]):
            study.tell(t.number, state=TrialState.FAIL, skip_if_finished=True)
            dead.append(t.number)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        optuna.storages.fail_stale_trials(study)
    return dead


# --- search space -------------------------------------------------------------------------------

def get_key(cfg: Mapping[str, Any], dotted: str) -> Any:
    node: Any = cfg
    for part in dotted.split("."):
        node = node[part]
    return node


def has_key(cfg: Mapping[str, Any], dotted: str) -> bool:
    try:
        get_key(cfg, dotted)
    except (KeyError, TypeError):
        return False
    return True


def sample(trial: optuna.Trial, name: str, spec: Mapping[str, Any]) -> Any:
    kind = spec["type"]
    if kind == "float":
        return trial.suggest_float(name, float(spec["low"]), float(spec["high"]),
                                   log=bool(spec.get("log", False)))
    if kind == "int":
        return trial.suggest_int(name, int(spec["low"]), int(spec["high"]),
                                 step=int(spec.get("step", 1)), log=bool(spec.get("log", False)))
    if kind == "categorical":
        return trial.suggest_categorical(name, list(spec["choices"]))
    raise ValueError(f"tune.space.{name}.type must be float, int or categorical, got {kind}")


def suggest(trial: optuna.Trial, space: Mapping[str, Any], base: Mapping[str, Any],
            ) -> dict[str, Any]:
    """The trial's config values {dotted key: value}, sampled from the search space."""
    values: dict[str, Any] = {}
    for name, spec in space.items():
        if not spec or (spec.get("requires") and not has_key(base, spec["requires"])):
            continue
        value = sample(trial, name, spec)
        num, _, den = str(spec["key"]).partition("/")
        if den:  # a ratio: keep the base sum, so only the balance of the two changes
            total = float(get_key(base, num)) + float(get_key(base, den))
            values[num], values[den] = total * value / (1 + value), total / (1 + value)
        else:
            values[num] = value
    ws = int(values.get("windows.ws", base["windows"]["ws"]))
    hs = int(values.get("windows.hs", base["windows"]["hs"]))
    head = values.get("model.traj_head", base["model"]["traj_head"])
    if ws < hs and head == "time_distributed":  # the paper's head needs hs <= ws
        values["model.traj_head"] = "flat"
    return values


def in_space(spec: Mapping[str, Any], value: Any) -> bool:
    if spec["type"] == "categorical":
        return value in list(spec["choices"])
    return float(spec["low"]) <= float(value) <= float(spec["high"])


def baseline_params(space: Mapping[str, Any], base: Mapping[str, Any]) -> dict[str, Any] | None:
    """The base config as a point of the search space; None when it lies outside the space."""
    params = {}
    for name, spec in space.items():
        if not spec or (spec.get("requires") and not has_key(base, spec["requires"])):
            continue
        num, _, den = str(spec["key"]).partition("/")
        value = (float(get_key(base, num)) / float(get_key(base, den)) if den
                 else get_key(base, num))
        if not in_space(spec, value):
            return None
        params[name] = value
    return params


def wants_baseline(study: optuna.Study, ctx: Context) -> bool:
    """The study has no baseline trial yet, and the base config lies in the search space."""
    if not ctx.tune.get("baseline_trial") or baseline_params(ctx.tune["space"], ctx.base) is None:
        return False
    return not any(t.user_attrs.get("baseline") for t in study.get_trials(
        deepcopy=False, states=(*FINISHED, TrialState.RUNNING)))


def hydra_value(value: Any) -> str:
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, str):
        return f"'{value}'"
    return repr(value)


def as_overrides(values: Mapping[str, Any]) -> list[str]:
    return [f"{k}={hydra_value(v)}" for k, v in values.items()]


def deep_merge(base: dict[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in over.items():
        out[k] = deep_merge(out[k], v) if isinstance(v, Mapping) and isinstance(
            out.get(k), dict) else v
    return out


def trial_config(ctx: Context, overrides: Sequence[str]) -> dict[str, Any]:
    """The pipeline config with the trial's values, then the short-trial budget over it."""
    cfg = deep_merge(as_dict(compose_config([*ctx.base_overrides, *overrides])),
                     ctx.tune.get("trial") or {})
    # Workers share the cores the config grants one training run.
    cfg["train"]["num_threads"] = max(1, int(cfg["train"]["num_threads"]) // ctx.workers)
    # The baseline figure is computed on all validation windows: validate on all of them.
    cfg["train"]["limit_val_batches"] = 1.0
    h, hs, hz = ctx.tune["objective"]["horizon_s"], cfg["windows"]["hs"], cfg["data"]["resample_hz"]
    if int(hs / hz) < int(h):
        raise ValueError(f"tune.objective.horizon_s={h} is beyond the {hs} steps predicted")
    return cfg


# --- window cache -------------------------------------------------------------------------------

def cache_key(win: Mapping[str, Any]) -> str:
    return f"ws{win['ws']}_hs{win['hs']}_s{win['stride_train']}_v{win['stride_val']}"


def fingerprint(cfg: Mapping[str, Any]) -> str:
    """What the cached windows depend on besides the key: the rest of `windows`, the inputs."""
    inputs = {rel: [resolve(rel).stat().st_size, resolve(rel).stat().st_mtime_ns]
              for rel in INPUTS}
    blob = json.dumps({"windows": cfg["windows"], "hz": cfg["data"]["resample_hz"],
                       "inputs": inputs}, sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def cache_valid(path: Path, fp: str) -> bool:
    meta = path / "meta.json"
    return meta.exists() and json.loads(meta.read_text()).get("fingerprint") == fp


@contextlib.contextmanager
def file_lock(path: Path) -> Iterator[None]:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def build_cache(cfg: Mapping[str, Any], out: Path, fp: str) -> None:
    """The windows stage's arrays for train and val, written aside and renamed into place."""
    labelled = pd.read_parquet(resolve(INPUTS[0]))
    splits = json.loads(resolve(INPUTS[1]).read_text())
    per_split, scaling = build_windows(labelled, splits, cfg["windows"],
                                       float(cfg["data"]["resample_hz"]))
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=out.parent))
    try:
        for name in CACHED_SPLITS:
            (tmp / name).mkdir()
            for key, arr in per_split[name].items():
                np.save(tmp / name / f"{key}.npy", arr)
        atomic.write_json(tmp / "scaling.json", scaling.to_dict())
        atomic.write_json(tmp / "meta.json", {
            "fingerprint": fp, "ws": int(cfg["windows"]["ws"]), "hs": int(cfg["windows"]["hs"]),
            "windows": {n: len(per_split[n]["ends"]) for n in CACHED_SPLITS}})
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def cached_windows(cfg: Mapping[str, Any], cache_root: Path) -> tuple[Path, bool]:
    """(windows dir, built now): each key is built once, by whichever worker needs it first."""
    out, fp = cache_root / cache_key(cfg["windows"]), fingerprint(cfg)
    if cache_valid(out, fp):
        return out, False
    with file_lock(cache_root / f"{out.name}.lock"):
        if cache_valid(out, fp):  # another worker built it while this one waited
            return out, False
        build_cache(cfg, out, fp)
    return out, True


def cv_fde(val_dir: Path, hs: int, hz: float, horizon_s: float) -> float:
    """Constant velocity's mean 3-D error at the horizon on exactly the validation windows."""
    a = load_split(val_dir)
    ends, k = np.asarray(a["ends"]), int(round(horizon_s * hz)) - 1
    cv = constant_velocity(np.asarray(a["vel"][ends], dtype=np.float64), hs, hz)[:, k]
    true = future_targets(a, ends, hs, hz, "displacement")[:, k]
    return float(np.linalg.norm(cv - true, axis=-1).mean())


# --- objective ----------------------------------------------------------------------------------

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
        self.client = MlflowClient(tracking.tracking_uri())
        self.cache_root = resolve(str(ctx.tune["cache_dir"]))

    def __call__(self, trial: optuna.Trial) -> float:
        if claimed(trial.study, before=trial.number) >= self.ctx.n_trials:
            # Another worker took the last place at the same moment: give this one back.
            trial.set_user_attr("surplus", True)
            trial.study.stop()
            return float("nan")
        trial.set_user_attr("worker", {"host": socket.gethostname(), "pid": os.getpid(),
                                       "index": self.worker})
        if self.worker == 0 and wants_baseline(trial.study, self.ctx):
            trial.set_user_attr("baseline", True)  # BaselineFirst gives it the base values
        values = suggest(trial, self.ctx.tune["space"], self.ctx.base)
        overrides = as_overrides(values)
        trial.set_user_attr("overrides", overrides)
        cfg = trial_config(self.ctx, overrides)
        started = time.perf_counter()
        windows_dir, built = cached_windows(cfg, self.cache_root)
        trial.set_user_attr("windows_built_s", round(time.perf_counter() - started, 1)
                            if built else 0.0)
        horizon = int(self.ctx.tune["objective"]["horizon_s"])
        cv = cv_fde(windows_dir / "val", int(cfg["windows"]["hs"]),
                    float(cfg["data"]["resample_hz"]), horizon)
        run_id = self.start_run(trial, cfg, values)
        trial.set_user_attr("mlflow_run_id", run_id)
        try:
            value = self.train(trial, cfg, windows_dir, run_id, cv, horizon)
        except optuna.TrialPruned:
            raise
        except BaseException as exc:
            self.end_run(run_id, "failed", {}, f"{type(exc).__name__}: {exc}")
            raise
        return value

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
              run_id: str, cv: float, horizon: int) -> float:
        from mlfst.train import fit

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


# --- workers ------------------------------------------------------------------------------------

class AfterTrial:
    """Per finished trial: a progress line, the next seed, and the budget check."""

    def __init__(self, ctx: Context, worker: int) -> None:
        self.ctx, self.worker, self.failures = ctx, worker, 0

    def __call__(self, study: optuna.Study, t: FrozenTrial) -> None:
        if t.user_attrs.get("surplus"):
            return
        print(progress_line(t, self.worker if self.ctx.workers > 1 else None), flush=True)
        self.failures = self.failures + 1 if t.state == TrialState.FAIL else 0
        if self.failures >= MAX_CONSECUTIVE_FAILURES:
            print(f"[tune] {self.failures} trials in a row failed: this worker stops",
                  file=sys.stderr, flush=True)
            study.stop()
        reseed(study, self.ctx, self.worker)
        if claimed(study) >= self.ctx.n_trials:
            study.stop()


def progress_line(t: FrozenTrial, worker: int | None = None) -> str:
    a = t.user_attrs
    params = " ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}"
                      for k, v in t.params.items())
    where = (" [conf/ defaults]" if a.get("baseline") else "") + (
        f" [worker {worker}]" if worker is not None else "")
    if t.state == TrialState.FAIL:
        return f"[tune] trial {t.number:3d} failed     {params}{where}"
    state = "complete" if t.state == TrialState.COMPLETE else "pruned  "
    value = t.value if t.value is not None else a.get("objective", float("nan"))
    rel = next((v for k, v in a.items() if k.endswith("_rel_cv")), None)
    detail = (f" (FDE {rel:.2f}x CV, F1 {a.get('val_f1_macro', float('nan')):.3f})"
              if rel is not None else "")
    epochs = int(a.get("epochs_run", 0))
    secs = (t.duration.total_seconds() if t.duration else a.get("wall_s", 0.0))
    return (f"[tune] trial {t.number:3d} {state} objective {value:.4f}{detail}  {params}  "
            f"{epochs} ep {secs:.0f} s{where}")


def quiet_logs() -> None:
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    for name in ("pytorch_lightning", "lightning.pytorch", "lightning_fabric", "lightning"):
        logging.getLogger(name).setLevel(logging.WARNING)
    for msg in (".*does not have many workers.*", ".*smaller than the logging interval.*",
                ".*Checkpoint directory.*exists and is not empty.*", ".*treespec.*"):
        warnings.filterwarnings("ignore", message=msg)
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)


def run_worker(ctx: Context, worker: int = 0) -> int:
    """Trials until the study has n_trials finished or running; 1 if it gave up on failures."""
    quiet_logs()
    study = open_study(ctx)
    parent = study.user_attrs.get("mlflow_parent_run_id")
    if parent is None:
        raise RuntimeError(f"study {ctx.study} has no MLflow parent run: start it with "
                           "`mlfst tune`, not --worker")
    reap_dead(study)
    if claimed(study) >= ctx.n_trials:
        return 0
    reseed(study, ctx, worker)
    after = AfterTrial(ctx, worker)
    study.optimize(Objective(ctx, parent, worker), callbacks=[after], catch=(Exception,),
                   gc_after_trial=True)
    return int(after.failures >= MAX_CONSECUTIVE_FAILURES)


def die_with_parent() -> None:
    """A worker gets SIGTERM when `mlfst tune` dies (even by kill -9), and fails its trial."""
    signal.signal(signal.SIGTERM, _interrupt)
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    if os.getppid() == 1:
        raise KeyboardInterrupt


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def worker_command(ctx: Context, settings: Settings, worker: int) -> list[str]:
    return [sys.executable, "-m", "mlfst.cli", "tune", "--worker", str(worker),
            "--study", ctx.study, "--n-trials", str(ctx.n_trials), "--workers",
            str(ctx.workers), "--storage", ctx.storage, "--", *settings.overrides]


def spawn_workers(ctx: Context, settings: Settings) -> int:
    env = {**os.environ, "MLFST_ROOT": str(repo_root())}
    procs = [subprocess.Popen(worker_command(ctx, settings, i), env=env)
             for i in range(ctx.workers)]
    try:
        return max(p.wait() for p in procs)
    except KeyboardInterrupt:
        for p in procs:
            with contextlib.suppress(ProcessLookupError):
                p.send_signal(signal.SIGINT)
        for p in procs:
            p.wait()
        raise


# --- parent run and summary ---------------------------------------------------------------------

def parent_run(ctx: Context, study: optuna.Study, client: MlflowClient) -> str:
    """The study's MLflow parent run, reopened on a rerun (its id is kept in the study)."""
    rid = study.user_attrs.get("mlflow_parent_run_id")
    if rid:
        with contextlib.suppress(MlflowException):
            if client.get_run(rid).info.lifecycle_stage == "active":
                with_retry(client.update_run, rid, status="RUNNING")
                return rid
    tags = {**ctx.run_tags, "stage": "tune", "optuna.study": ctx.study,
            "optuna.storage": shown_url(ctx.storage)}
    run = with_retry(client.create_run, ctx.experiment_id, run_name=f"study {ctx.study}",
                     tags=tags)
    rid = run.info.run_id
    params = {"study": ctx.study, "storage": shown_url(ctx.storage), "direction": "minimize",
              "objective": OBJECTIVE_TEXT, "base_overrides": " ".join(ctx.base_overrides)}
    with_retry(client.log_batch, rid, params=[Param(k, v[:6000]) for k, v in params.items()])
    study.set_user_attr("mlflow_parent_run_id", rid)
    return rid


OBJECTIVE_TEXT = ("val FDE@h / constant-velocity FDE@h on the same windows + (1 - val macro F1), "
                  "minimised")


def close_dead_runs(study: optuna.Study, client: MlflowClient) -> None:
    """MLflow runs of trials that died with their worker are closed as failed."""
    for t in study.get_trials(deepcopy=False, states=(TrialState.FAIL,)):
        rid = t.user_attrs.get("mlflow_run_id")
        with contextlib.suppress(MlflowException):
            if rid and client.get_run(rid).info.status == "RUNNING":
                with_retry(client.set_tag, rid, "trial_state", "failed")
                with_retry(client.set_terminated, rid, "FAILED")


def overlay(cfg: Mapping[str, Any], default: Mapping[str, Any]) -> dict[str, Any]:
    """The leaves of cfg that differ from default, nested."""
    out: dict[str, Any] = {}
    for k, v in cfg.items():
        d = default.get(k)
        if isinstance(v, Mapping) and isinstance(d, Mapping):
            sub = overlay(v, d)
            if sub:
                out[k] = sub
        elif k not in default or v != d:
            out[k] = v
    return out


def tuned_text(ctx: Context, best: FrozenTrial, counts: Mapping[str, int],
               body: Mapping[str, Any], baseline: FrozenTrial | None = None) -> str:
    a, h = best.user_attrs, int(ctx.tune["objective"]["horizon_s"])
    params = ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                       for k, v in best.params.items())
    header = [
        "# @package _global_",
        f"# Written by `mlfst tune`: the best trial of Optuna study '{ctx.study}' in",
        f"# {shown_url(ctx.storage)}",
        f"# Trial {best.number}, best of {counts['finished']} finished ({counts['complete']} "
        f"complete, {counts['pruned']} pruned), objective {best.value:.4f}",
        f"# = val FDE@{h}s / constant velocity's ({a.get(f'fde_{h}s_rel_cv', float('nan')):.3f})"
        f" + (1 - val macro F1 {a.get('val_f1_macro', float('nan')):.3f}), on short trials.",
        f"# Parameters: {params}.",
        *([f"# The untuned conf/ defaults scored {baseline.value:.4f} on the same budget "
           f"(trial {baseline.number})."] if baseline is not None else []),
        f"# Base overrides: {' '.join(ctx.base_overrides) or '(none)'}.",
        "# Below: where that trial's config differs from conf/'s defaults (the short-trial",
        "# budget tune.trial is not part of it). Reproduce: make repro EXPERIMENT=tuned",
    ]
    return "\n".join(header) + "\n" + yaml.safe_dump(dict(body), sort_keys=False)


def write_tuned(ctx: Context, best: FrozenTrial, counts: Mapping[str, int],
                baseline: FrozenTrial | None = None) -> Path:
    cfg = as_dict(compose_config([*ctx.base_overrides, *best.user_attrs["overrides"]]))
    body = overlay(cfg, as_dict(compose_config([])))
    path = resolve(str(ctx.tune["tuned_path"]))
    atomic.write_text(path, tuned_text(ctx, best, counts, body, baseline))
    if path.parent == repo_root() / "conf" / "experiment":
        composed = as_dict(compose_config([f"experiment={path.stem}"]))
        if composed != cfg:
            log.warning("%s does not compose to the best trial's config", path)
    return path


def save_plots(study: optuna.Study, out: Path) -> list[Path]:
    """Optuna's matplotlib plots as PNGs; a plot the study cannot draw yet is left out."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from optuna.visualization import matplotlib as ovm

    written = []
    for name, plot in (("optimization_history", ovm.plot_optimization_history),
                       ("param_importances", ovm.plot_param_importances),
                       ("parallel_coordinate", ovm.plot_parallel_coordinate)):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                ax = plot(study)
            fig = np.ravel(ax)[0].figure
            fig.savefig(out / f"{name}.png", dpi=110, bbox_inches="tight")
            plt.close(fig)
            written.append(out / f"{name}.png")
        except Exception as exc:
            log.warning("plot %s left out: %s", name, exc)
    return written


def state_counts(study: optuna.Study) -> dict[str, int]:
    """Trials by state; a surplus trial (a place given back) is not a failure."""
    trials = study.get_trials(deepcopy=False)
    complete = sum(t.state == TrialState.COMPLETE for t in trials)
    pruned = sum(t.state == TrialState.PRUNED for t in trials)
    failed = sum(t.state == TrialState.FAIL and not t.user_attrs.get("surplus") for t in trials)
    return {"complete": complete, "pruned": pruned, "failed": failed,
            "finished": complete + pruned}


def log_summary(client: MlflowClient, parent: str, study: optuna.Study, summary: dict[str, Any],
                ctx: Context) -> None:
    step = summary["finished"]
    now = int(time.time() * 1000)
    metrics = {k: summary[k] for k in ("complete", "pruned", "failed", "finished", "wall_s")}
    if summary.get("best_value") is not None:
        metrics["best_value"] = summary["best_value"]
    with_retry(client.log_batch, parent,
               metrics=[Metric(f"study/{k}", float(v), now, step) for k, v in metrics.items()])
    tags = {"n_trials": str(ctx.n_trials), "best_trial": str(summary.get("best_trial")),
            **{f"best.{k}": str(v) for k, v in (summary.get("best_params") or {}).items()}}
    for k, v in tags.items():
        with_retry(client.set_tag, parent, k, v)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        atomic.write_json(out / "study_summary.json", summary)
        (out / "tune.yaml").write_text(yaml.safe_dump(ctx.tune, sort_keys=False))
        trials = study.trials_dataframe(attrs=("number", "state", "value", "params",
                                               "duration", "user_attrs"))
        trials.to_csv(out / "trials.csv", index=False)
        save_plots(study, out)
        with_retry(client.log_artifacts, parent, tmp)


def summarise(ctx: Context, study: optuna.Study, client: MlflowClient, parent: str,
              wall_s: float) -> dict[str, Any]:
    close_dead_runs(study, client)
    counts = state_counts(study)
    summary: dict[str, Any] = {"study": ctx.study, "storage": shown_url(ctx.storage),
                               "n_trials": ctx.n_trials, **counts, "wall_s": round(wall_s, 1),
                               "mlflow_parent_run_id": parent, "tuned_path": None}
    baseline = next((t for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
                     if t.user_attrs.get("baseline")), None)
    if baseline is not None:
        summary.update(baseline_trial=baseline.number, baseline_value=baseline.value,
                       baseline=dict(baseline.user_attrs))
    if counts["complete"]:
        best = study.best_trial
        summary.update(best_trial=best.number, best_value=best.value, best_params=best.params,
                       best=dict(best.user_attrs),
                       tuned_path=str(write_tuned(ctx, best, counts, baseline)))
    log_summary(client, parent, study, summary, ctx)
    status = "FINISHED" if counts["finished"] >= ctx.n_trials else "KILLED"
    with_retry(client.set_terminated, parent, status)
    return summary


def print_summary(s: Mapping[str, Any]) -> None:
    print(f"[tune] study '{s['study']}': {s['finished']}/{s['n_trials']} trials finished "
          f"({s['complete']} complete, {s['pruned']} pruned, {s['failed']} failed) "
          f"in {s['wall_s']:.0f} s this run")
    if s.get("best_value") is None:
        print("[tune] no complete trial yet: nothing tuned")
        return
    b = s["best"]
    rel = next((v for k, v in b.items() if k.endswith("_rel_cv")), float("nan"))
    print(f"[tune] best: trial {s['best_trial']}, objective {s['best_value']:.4f} "
          f"(FDE {rel:.3f}x constant velocity, macro F1 {b.get('val_f1_macro', float('nan')):.3f})")
    print(f"[tune] best params: {s['best_params']}")
    if s.get("baseline_value") is not None:
        c = s["baseline"]
        rel = next((v for k, v in c.items() if k.endswith("_rel_cv")), float("nan"))
        print(f"[tune] untuned conf/ defaults: trial {s['baseline_trial']}, objective "
              f"{s['baseline_value']:.4f} (FDE {rel:.3f}x constant velocity, macro F1 "
              f"{c.get('val_f1_macro', float('nan')):.3f})")
    print(f"[tune] tuned config: {s['tuned_path']} (make repro EXPERIMENT=tuned)")
    print(f"[tune] MLflow: parent run {s['mlflow_parent_run_id']} (make ui)")


# --- entry points -------------------------------------------------------------------------------

def run_study(settings: Settings) -> dict[str, Any]:
    """The study to its n_trials (continuing a stored one), then tuned.yaml and the summary."""
    require_inputs()
    quiet_logs()
    ctx = build_context(settings)
    client = MlflowClient(tracking.tracking_uri())
    study = open_study(ctx, create=True)
    parent = parent_run(ctx, study, client)
    reap_dead(study)
    print(f"[tune] study '{ctx.study}' ({shown_url(ctx.storage)}): {claimed(study)} of "
          f"{ctx.n_trials} trials finished or running, {ctx.workers} worker(s); "
          f"MLflow experiment {ctx.tune['mlflow_experiment']}, parent run {parent}", flush=True)
    started = time.perf_counter()
    try:
        rc = run_worker(ctx) if ctx.workers == 1 else spawn_workers(ctx, settings)
    except KeyboardInterrupt:
        with_retry(client.set_terminated, parent, "KILLED")
        print("[tune] interrupted: rerun the same command to continue the study", flush=True)
        raise
    summary = summarise(ctx, open_study(ctx), client, parent, time.perf_counter() - started)
    summary["workers_rc"] = rc
    print_summary(summary)
    return summary


def main(args: Any) -> int:
    """`mlfst tune` from the CLI's parsed arguments."""
    settings = Settings(n_trials=args.n_trials, study=args.study, workers=args.workers,
                        storage=args.storage, overrides=tuple(args.overrides))
    try:
        if args.worker is not None:
            die_with_parent()
            return run_worker(build_context(settings), int(args.worker))
        summary = run_study(settings)
    except KeyboardInterrupt:
        return 130
    return 0 if summary["finished"] >= summary["n_trials"] and not summary["workers_rc"] else 1
