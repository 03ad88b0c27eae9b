"""Does this workspace reproduce the committed figures? `mlfst repro-check` after `make repro`.

`dvc repro` rewrites dvc.lock with the hashes of what it made; the committed dvc.lock (git's
HEAD) holds the hashes of what the committed figures came from. Each stage's metrics files
(reports/metrics.json: the headline; reports/prepare.json, ...) are compared byte for byte: equal
hashes mean the run reproduced every printed digit. Models are not compared: a checkpoint holds
the path it was saved under, which differs between clones.
"""

from __future__ import annotations

import hashlib
import subprocess
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import yaml


def output_hashes(lock: Mapping[str, Any]) -> dict[str, str]:
    """{path: md5} of every output a dvc.lock records."""
    return {str(item["path"]): str(item["md5"])
            for stage in (lock.get("stages") or {}).values()
            for item in stage.get("outs") or [] if "md5" in item}


def file_md5(path: Path) -> str:
    return hashlib.md5(path.read_bytes()).hexdigest()


def reproduces(root: Path, rev: str = "HEAD") -> list[str]:
    """What keeps the workspace's metrics from being those of the committed run (none: all
    reproduced)."""
    dvc_yaml = yaml.safe_load((root / "dvc.yaml").read_text())
    return compare(output_hashes(committed_lock(root, rev)), root, metrics_paths(dvc_yaml))


def compare(recorded: Mapping[str, str], root: Path, paths: list[str]) -> list[str]:
    """Lines naming each of `paths` whose workspace file differs from its recorded hash."""
    problems = []
    for path in paths:
        if path not in recorded:
            problems.append(f"{path}: not in the committed dvc.lock")
        elif not (root / path).is_file():
            problems.append(f"{path}: missing (run `make repro` first)")
        elif file_md5(root / path) != recorded[path]:
            problems.append(f"{path}: differs from the committed run ({recorded[path]})")
    return problems


def committed_lock(root: Path, rev: str = "HEAD") -> dict[str, Any]:
    text = subprocess.run(["git", "show", f"{rev}:dvc.lock"], cwd=root, check=True,
                          capture_output=True, text=True).stdout
    return yaml.safe_load(text)


def metrics_paths(dvc_yaml: Mapping[str, Any]) -> list[str]:
    """The metrics files dvc.yaml declares, in stage order."""
    paths: list[str] = []
    for stage in (dvc_yaml.get("stages") or {}).values():
        for item in stage.get("metrics") or []:
            paths.append(next(iter(item)) if isinstance(item, dict) else str(item))
    return paths
