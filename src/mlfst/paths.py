"""Where the project's files live, found from the repository, never from the current directory."""

from __future__ import annotations

import os
import subprocess
from functools import cache
from pathlib import Path


@cache
def repo_root() -> Path:
    """The project root: $MLFST_ROOT, else $DVC_ROOT (set by `dvc repro`), else the git top level,
    else the nearest parent holding dvc.yaml."""
    for var in ("MLFST_ROOT", "DVC_ROOT"):
        if os.environ.get(var):
            return Path(os.environ[var]).resolve()
    here = Path(__file__).resolve().parent
    try:
        top = subprocess.run(
            ["git", "rev-parse", "--show-toplevel"],
            cwd=here, capture_output=True, text=True, check=True,
        ).stdout.strip()
        if top and (Path(top) / "dvc.yaml").exists():
            return Path(top)
    except (OSError, subprocess.CalledProcessError):
        pass
    for parent in [Path.cwd(), *Path.cwd().parents]:
        if (parent / "dvc.yaml").exists():
            return parent
    raise RuntimeError(
        "cannot find the MLF-ST project root: set MLFST_ROOT, or run inside the repository"
    )


def resolve(path: str | Path) -> Path:
    """A path from the config, relative to the repository root unless absolute."""
    p = Path(path)
    return p if p.is_absolute() else repo_root() / p
