"""mlfst repro-check: the workspace's metrics against the committed dvc.lock's hashes."""

from __future__ import annotations

import hashlib
import subprocess
from pathlib import Path

import yaml

from mlfst.lockcheck import compare, metrics_paths, output_hashes, reproduces

DVC_YAML = {"stages": {"prepare": {"cmd": "x", "metrics": ["reports/prepare.json"]},
                       "evaluate": {"cmd": "y", "outs": ["reports/results.json"],
                                    "metrics": [{"reports/metrics.json": {"cache": True}}]}}}


def _lock(files: dict[str, bytes]) -> dict:
    return {"schema": "2.0", "stages": {"s": {"cmd": "x", "outs": [
        {"path": p, "hash": "md5", "md5": hashlib.md5(b).hexdigest(), "size": len(b)}
        for p, b in files.items()]}}}


def _git_project(tmp_path: Path, files: dict[str, bytes]) -> Path:
    (tmp_path / "dvc.yaml").write_text(yaml.safe_dump(DVC_YAML))
    (tmp_path / "dvc.lock").write_text(yaml.safe_dump(_lock(files)))
    run = {"cwd": tmp_path, "check": True, "capture_output": True}
    subprocess.run(["git", "init", "-q"], **run)
    subprocess.run(["git", "add", "dvc.yaml", "dvc.lock"], **run)
    subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "run"],
                   **run)
    for p, b in files.items():
        (tmp_path / p).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / p).write_bytes(b)
    return tmp_path


def test_metrics_paths_reads_both_forms_of_dvc_yaml() -> None:
    assert metrics_paths(DVC_YAML) == ["reports/prepare.json", "reports/metrics.json"]


def test_output_hashes_and_compare(tmp_path: Path) -> None:
    files = {"reports/prepare.json": b'{"a": 1}', "reports/metrics.json": b'{"fde": 0.791}'}
    recorded = output_hashes(_lock(files))
    assert set(recorded) == set(files)
    (tmp_path / "reports").mkdir()
    (tmp_path / "reports/prepare.json").write_bytes(files["reports/prepare.json"])
    (tmp_path / "reports/metrics.json").write_bytes(b'{"fde": 0.792}')
    problems = compare(recorded, tmp_path, [*files, "reports/other.json"])
    assert len(problems) == 2
    assert problems[0].startswith("reports/metrics.json: differs")
    assert "not in the committed dvc.lock" in problems[1]


def test_reproduces_against_the_committed_lock(tmp_path: Path) -> None:
    files = {"reports/prepare.json": b'{"a": 1}', "reports/metrics.json": b'{"fde": 0.791}'}
    root = _git_project(tmp_path, files)
    assert reproduces(root) == []
    # a rerun rewrites dvc.lock: what counts is the committed one
    (root / "dvc.lock").write_text("stages: {}\n")
    (root / "reports/metrics.json").write_bytes(b'{"fde": 0.790}')
    assert reproduces(root) == [f"reports/metrics.json: differs from the committed run "
                                f"({hashlib.md5(files['reports/metrics.json']).hexdigest()})"]
    (root / "reports/prepare.json").unlink()
    assert "reports/prepare.json: missing (run `make repro` first)" in reproduces(root)
