"""Worker processes on one study: each runs trials until the study has n_trials finished.

`mlfst tune` with one worker runs the trials itself; with more it starts them as
`mlfst tune --worker I` subprocesses and waits; other machines run `mlfst tune` on the same
storage and study. A worker that dies (even by kill -9) leaves a RUNNING trial: with a database
it is failed once its heartbeat is grace_s old, with a journal file (one host) as soon as its pid
is gone; either way it is retried with the same parameters (storage.retry_failed). A worker
whose budget is taken by others' running trials waits until they finish or fail.
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import os
import signal
import socket
import subprocess
import sys
import time
import warnings
from datetime import datetime
from pathlib import Path
from typing import Any

import optuna
from optuna.trial import FrozenTrial, TrialState

from mlfst.paths import repo_root
from mlfst.tune.context import Context, Settings
from mlfst.tune.objective import Objective
from mlfst.tune.storage import claimed, finished, is_journal, open_study, reseed, retry_failed
from mlfst.tune.summary import PARENT_ATTR

MAX_CONSECUTIVE_FAILURES = 3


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


def reap_dead(study: optuna.Study, ctx: Context) -> None:
    """Fail (and retry) the running trials whose worker is gone: by heartbeat on a database,
    by pid on a journal file. Their MLflow runs are closed as failed in the summary."""
    if not is_journal(ctx.storage):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            optuna.storages.fail_stale_trials(study)  # runs the storage's retry callback
        return
    retry = retry_failed()
    for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        if worker_gone(t, float(ctx.tune["grace_s"])):
            with contextlib.suppress(optuna.exceptions.UpdateFinishedTrialError):
                study.tell(t.number, state=TrialState.FAIL)
                retry(study, t)


def worker_gone(t: FrozenTrial, grace_s: float) -> bool:
    """The running trial's worker, on this host, is dead (journal storage)."""
    w = t.user_attrs.get("worker")
    if not w:  # killed before it recorded itself, which a live worker does at once
        started = t.datetime_start
        return started is not None and (datetime.now() - started).total_seconds() > grace_s
    return w.get("host") == socket.gethostname() and not pid_alive(int(w["pid"]))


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


class AfterTrial:
    """Per finished trial: a progress line and the count of failures in a row."""

    def __init__(self, ctx: Context, worker: int) -> None:
        self.ctx, self.worker, self.failures = ctx, worker, 0

    def __call__(self, study: optuna.Study, t: FrozenTrial) -> None:
        if t.user_attrs.get("surplus"):
            return
        print(progress_line(t, self.worker if self.ctx.workers > 1 else None), flush=True)
        self.failures = self.failures + 1 if t.state == TrialState.FAIL else 0
        if self.gave_up:
            print(f"[tune] {self.failures} trials in a row failed: this worker stops",
                  file=sys.stderr, flush=True)

    @property
    def gave_up(self) -> bool:
        return self.failures >= MAX_CONSECUTIVE_FAILURES


def quiet_logs() -> None:
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    for name in ("pytorch_lightning", "lightning.pytorch", "lightning_fabric", "lightning"):
        logging.getLogger(name).setLevel(logging.WARNING)
    for msg in (".*does not have many workers.*", ".*smaller than the logging interval.*",
                ".*Checkpoint directory.*exists and is not empty.*", ".*treespec.*"):
        warnings.filterwarnings("ignore", message=msg)
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)


def run_worker(ctx: Context, worker: int = 0) -> int:
    """Trials until the study has n_trials finished; 1 if it gave up on failures.

    Before each trial the budget is counted: while the others' running trials claim the rest,
    this worker waits (and fails those whose worker died), so the study ends with exactly
    n_trials finished even when a worker is killed on its last trial.
    """
    quiet_logs()
    study = open_study(ctx)
    parent = study.user_attrs.get(PARENT_ATTR)
    if parent is None:
        raise RuntimeError(f"study {ctx.study} has no MLflow parent run: start it with "
                           "`mlfst tune`, not --worker")
    objective, after = Objective(ctx, parent, worker), AfterTrial(ctx, worker)
    waiting = False
    while not after.gave_up:
        reap_dead(study, ctx)
        if finished(study) >= ctx.n_trials:
            break
        if claimed(study) >= ctx.n_trials:
            if not waiting:
                print(f"[tune] worker {worker}: the last trials run in other workers; waiting "
                      "for them to finish (or fail and be retried)", flush=True)
            waiting = True
            time.sleep(float(ctx.tune["heartbeat_s"]))
            continue
        waiting = False
        reseed(study, ctx, worker)
        study.optimize(objective, n_trials=1, callbacks=[after], catch=(Exception,),
                       gc_after_trial=True)
    return int(after.gave_up)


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
    """Start ctx.workers worker processes and wait; Ctrl-C is passed on to each of them."""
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
