"""Data-parallel training (`trainer.strategy=ddp`): every process trains, rank zero alone tracks.

Lightning's ddp strategy starts the other ranks of a node by running the same command again
(`mlfst train`, `mlfst lco-train`, ...) with LOCAL_RANK set; with `trainer.num_nodes` > 1 the
command is started on every node by hand, with NODE_RANK. Such a process must not open an
MLflow run, write models/ or reports/, or evaluate: `mlfst` hands every process of a rank other
than zero to `mlfst.model.train.rank_worker`, which only trains. This module holds only the rank
environment: which rank a process is, and the job rank zero hands the others through the
environment (`JOB_ENV`, set just before `Trainer.fit` starts the other ranks, which inherit it);
a process without it (another node, or a launcher such as torchrun that starts every rank
itself) trains what the train stage trains.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

JOB_ENV = "MLFST_DDP_JOB"


def is_rank_zero() -> bool:
    """Whether this process is global rank zero (or not distributed), from the variables that
    Lightning, torchrun and SLURM set; known before any Trainer exists."""
    env = os.environ
    for var in ("RANK", "SLURM_PROCID"):
        if var in env:
            return int(env[var]) == 0
    return int(env.get("NODE_RANK", 0)) == 0 and int(env.get("LOCAL_RANK", 0)) == 0


@contextmanager
def job_for_ranks(cfg: Mapping[str, Any], windows_dir: Path, ckpt_dir: Path) -> Iterator[None]:
    """What the other ranks train (`train.rank_worker`), in the environment they inherit, while
    rank zero fits."""
    job = {"cfg": dict(cfg), "windows_dir": str(windows_dir), "ckpt_dir": str(ckpt_dir)}
    os.environ[JOB_ENV] = json.dumps(job)
    try:
        yield
    finally:
        os.environ.pop(JOB_ENV, None)



def job_from_rank_zero() -> tuple[dict[str, Any], Path, Path] | None:
    """The job `job_for_ranks` handed this process (config, windows folder, checkpoint folder),
    or None where no rank zero of this node set it (another node, or a launcher)."""
    if JOB_ENV not in os.environ:
        return None
    job = json.loads(os.environ[JOB_ENV])
    return job["cfg"], Path(job["windows_dir"]), Path(job["ckpt_dir"])
