"""Where the project's files live: found from the repository, never taken as the current directory.

Run from any subdirectory of the project, the paths are the same: the root is $MLFST_ROOT, else
$DVC_ROOT (set by `dvc repro`), else the nearest directory at or above the current one that holds
both dvc.yaml and conf/.
"""

from __future__ import annotations

import os
from functools import cache
from pathlib import Path


@cache
def repo_root() -> Path:
    for var in ("MLFST_ROOT", "DVC_ROOT"):
        if os.environ.get(var):
            return Path(os.environ[var]).resolve()
    here = Path.cwd().resolve()
    for parent in [here, *here.parents]:
        if (parent / "dvc.yaml").is_file() and (parent / "conf").is_dir():
            return parent
    raise RuntimeError(
        f"cannot find the MLF-ST project root from {here}: run inside the project (a directory "
        "with dvc.yaml and conf/), or set MLFST_ROOT"
    )


def resolve(path: str | Path) -> Path:
    """A path from the config, relative to the project root unless absolute."""
    p = Path(path)
    return p if p.is_absolute() else repo_root() / p
