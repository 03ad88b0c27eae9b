"""The Optuna study: its storage, the seeded sampler, and the budget of trials it counts."""

from __future__ import annotations

import contextlib
import sqlite3
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import optuna
from optuna.trial import FrozenTrial, TrialState

from mlfst.tune.context import Context
from mlfst.tune.retry import with_retry
from mlfst.tune.space import baseline_point

FINISHED = (TrialState.COMPLETE, TrialState.PRUNED)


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
    return BaselineFirst(tpe, baseline_point(ctx.space, ctx.base) or {})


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


def wants_baseline(study: optuna.Study, ctx: Context) -> bool:
    """The study has no baseline trial yet, and the base config lies in the search space."""
    if not ctx.tune.get("baseline_trial") or baseline_point(ctx.space, ctx.base) is None:
        return False
    return not any(t.user_attrs.get("baseline") for t in study.get_trials(
        deepcopy=False, states=(*FINISHED, TrialState.RUNNING)))
