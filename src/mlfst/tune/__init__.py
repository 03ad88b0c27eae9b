"""`mlfst tune` (make tune): an Optuna study over the loss weights, window size and learning rate.

The study lives in an Optuna storage (the journal file optuna-journal.log at the repository root
by default; a PostgreSQL URL for workers on several machines), so rerunning with the same study
name continues it, and worker processes, on this machine or others, share it. `n_trials` is the
study's total of finished (complete or pruned) trials: a worker starts a trial only while fewer
are finished or running, waits while others' running trials claim the rest, and a trial that
finds it would be one too many gives its place back.

Every trial is an MLflow child run under the study's parent run (experiment `mlfst-tune`), trained
by `train.fit` on windows built by the windows stage's code and cached per (WS, HS, strides).
The objective, minimised, does not depend on the loss weights (a run cannot win by scaling its
loss down): val mean 3-D error at 3 s divided by the constant-velocity baseline's on the same
validation windows, plus (1 - val macro F1). The best trial becomes conf/experiment/tuned.yaml.

Rooms: `context` (settings, composition), `space` (the search space), `cache` (trial windows),
`storage` (the Optuna study), `objective` (one trial), `workers` (worker processes), `summary`
(the parent run, the summary, tuned.yaml). This module starts a study and is `mlfst tune`.
"""

from __future__ import annotations

import time
from typing import Any

from mlfst import tracking
from mlfst.tune.context import Settings, build_context, require_inputs, shown_url
from mlfst.tune.retry import with_retry
from mlfst.tune.storage import claimed, create_or_open, open_study
from mlfst.tune.summary import parent_run, print_summary, summarise
from mlfst.tune.workers import die_with_parent, quiet_logs, reap_dead, run_worker, spawn_workers

__all__ = ["Settings", "main", "run_study"]


def run_study(settings: Settings) -> dict[str, Any]:
    """The study to its n_trials (continuing a stored one), then tuned.yaml and the summary."""
    require_inputs()
    quiet_logs()
    ctx = build_context(settings)
    client = tracking.client()
    study, created = create_or_open(ctx)
    parent = parent_run(ctx, study, client, created)
    reap_dead(study, ctx)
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
