"""Where the project's files live: found from the repository, never taken as the current directory.

Two roots, the same outside DVC experiments:

- `repo_root()`, the workspace every stage reads and writes (data/, models/, reports/):
  $MLFST_ROOT, else the nearest directory at or above the current one that holds both dvc.yaml
  and conf/, else $DVC_ROOT. The current directory comes before $DVC_ROOT because for a queued
  or temporary experiment (`dvc exp run --queue`, `--temp`) DVC runs the stages in a copy of the
  project under .dvc/tmp/exps/ but sets DVC_ROOT to the parent workspace, on purpose.
- `store_root()`, the project whose MLflow store (mlflow.db, mlartifacts/) records the runs:
  $MLFST_ROOT, else $DVC_ROOT (the parent workspace for an experiment, whose copy is deleted
  after the run), else `repo_root()`.
"""

from __future__ import annotations

import os
from functools import cache
from pathlib import Path


def _is_project(path: Path) -> bool:
    return (path / "dvc.yaml").is_file() and (path / "conf").is_dir()


class ProjectNotFound(RuntimeError):
    """No MLF-ST project at or above the working directory, and no MLFST_ROOT."""


@cache
def repo_root() -> Path:
    if os.environ.get("MLFST_ROOT"):
        return Path(os.environ["MLFST_ROOT"]).resolve()
    here = Path.cwd().resolve()
    for parent in [here, *here.parents]:
        if _is_project(parent):
            return parent
    if os.environ.get("DVC_ROOT"):
        return Path(os.environ["DVC_ROOT"]).resolve()
    raise ProjectNotFound(
        f"cannot find the MLF-ST project root from {here}: run inside the project (a directory "
        "with dvc.yaml and conf/), or set MLFST_ROOT"
    )


def store_root() -> Path:
    # not cached: tests that point MLFST_ROOT elsewhere clear repo_root's cache only
    for var in ("MLFST_ROOT", "DVC_ROOT"):
        if os.environ.get(var):
            return Path(os.environ[var]).resolve()
    return repo_root()


def resolve(path: str | Path) -> Path:
    """A path from the config, relative to the project root unless absolute."""
    p = Path(path)
    return p if p.is_absolute() else repo_root() / p
