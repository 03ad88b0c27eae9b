"""The Optuna study: its storage, the seeded sampler, and the budget of trials it counts."""

from __future__ import annotations

import time
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import optuna
from optuna.storages import BaseStorage, RetryFailedTrialCallback
from optuna.storages.journal import JournalFileBackend, JournalStorage
from optuna.trial import FrozenTrial, TrialState

from mlfst.tune.context import Context
from mlfst.tune.space import baseline_point

FINISHED = (TrialState.COMPLETE, TrialState.PRUNED)
# A trial whose worker died is run again with the same parameters, at most this many times
# (a trial that kills every worker it runs on, e.g. out of memory, is not retried for ever).
MAX_RETRY = 2


def retry_failed() -> RetryFailedTrialCallback:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        return RetryFailedTrialCallback(max_retry=MAX_RETRY)


def is_journal(url: str) -> bool:
    """A path (no scheme) is an Optuna journal file; anything else an SQLAlchemy URL."""
    return "://" not in url


def make_storage(ctx: Context) -> BaseStorage:
    """A journal file on one host; a database (PostgreSQL) for workers on several machines.

    Only the database has heartbeats: a running trial whose worker stopped beating for grace_s
    is failed by the next worker that looks, and retried. A journal's workers share one host, so
    a dead one is found by its pid (workers.reap_dead).
    """
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        if is_journal(ctx.storage):
            Path(ctx.storage).parent.mkdir(parents=True, exist_ok=True)
            return JournalStorage(JournalFileBackend(ctx.storage))
        return optuna.storages.RDBStorage(
            ctx.storage, heartbeat_interval=int(ctx.tune["heartbeat_s"]),
            grace_period=int(ctx.tune["grace_s"]), failed_trial_callback=retry_failed())


class BaselineFirst(optuna.samplers.BaseSampler):
    """TPE, except that a trial marked `baseline` takes the base config's values."""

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


def _study_kwargs(ctx: Context) -> dict[str, Any]:
    p = ctx.tune["pruner"]
    pruner = optuna.pruners.MedianPruner(n_startup_trials=int(p["n_startup_trials"]),
                                         n_warmup_steps=int(p["n_warmup_steps"]),
                                         interval_steps=int(p["interval_steps"]))
    return {"study_name": ctx.study, "storage": make_storage(ctx), "pruner": pruner,
            "sampler": make_sampler(ctx, int(ctx.tune["seed"]))}


def open_study(ctx: Context) -> optuna.Study:
    return optuna.load_study(**_study_kwargs(ctx))


def create_or_open(ctx: Context) -> tuple[optuna.Study, bool]:
    """(the study, whether this call created it). Creating is atomic in the storage (a unique
    name), so of several machines starting at once exactly one creates the study."""
    kwargs = _study_kwargs(ctx)
    try:
        return optuna.create_study(direction="minimize", **kwargs), True
    except optuna.exceptions.DuplicatedStudyError:
        return optuna.load_study(**kwargs), False


def wait_user_attr(study: optuna.Study, key: str, timeout_s: float) -> Any:
    """The study's user attribute `key`, waiting up to timeout_s for another process to set it."""
    deadline = time.monotonic() + timeout_s
    while (value := study.user_attrs.get(key)) is None and time.monotonic() < deadline:
        time.sleep(0.5)
    return value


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


def finished(study: optuna.Study) -> int:
    return len(study.get_trials(deepcopy=False, states=FINISHED))


def wants_baseline(study: optuna.Study, ctx: Context) -> bool:
    """The study has no baseline trial yet, and the base config lies in the search space."""
    if not ctx.tune.get("baseline_trial") or baseline_point(ctx.space, ctx.base) is None:
        return False
    return not any(t.user_attrs.get("baseline") for t in study.get_trials(
        deepcopy=False, states=(*FINISHED, TrialState.RUNNING)))
