"""Faults: a stage killed mid-write leaves the previous output whole, a failing run ends FAILED."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
from collections.abc import Iterator
from pathlib import Path

import mlflow
import pandas as pd
import pytest
import yaml
from mlflow.tracking import MlflowClient

from mlfst import tracking
from mlfst.paths import repo_root
from synthetic import write_dataset

SRC = Path(__file__).resolve().parents[1] / "src"


def start(script: str, env: dict[str, str] | None = None) -> subprocess.Popen[str]:
    """A Python child that prints 'ready' once it is where the test wants to kill it."""
    return subprocess.Popen([sys.executable, "-c", textwrap.dedent(script)], text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env={**os.environ, "PYTHONPATH": str(SRC), **(env or {})})


def wait_ready(child: subprocess.Popen[str]) -> None:
    assert child.stdout is not None
    for line in child.stdout:  # the stage prints its banner first
        if line.strip() == "ready":
            return
    child.kill()
    pytest.fail(f"child ended before it got ready: {child.communicate()[1][-2000:]}")


def kill(child: subprocess.Popen[str], sig: int) -> None:
    child.send_signal(sig)
    child.communicate(timeout=60)


# Atomic writes under SIGKILL

SLOW_WRITER = """
    import sys, time
    from mlfst import atomic

    def writer(path):
        with open(path, "wb") as f:
            for _ in range(8):
                f.write(b"x" * (1 << 20))  # 8 MiB of a new version, flushed as it goes
                f.flush()
            print("ready", flush=True)
            time.sleep(60)                  # killed here, mid-write

    atomic.write_with(sys.argv[1] if len(sys.argv) > 1 else {target!r}, writer)
"""


@pytest.mark.parametrize("previous", [b"the complete previous version\n", None])
def test_write_killed_midway_leaves_the_previous_file_or_none(tmp_path, previous):
    target = tmp_path / "out" / "steps.parquet"
    if previous is not None:
        target.parent.mkdir()
        target.write_bytes(previous)
    child = start(SLOW_WRITER.format(target=str(target)))
    wait_ready(child)
    partial = list(target.parent.glob(".steps.parquet.*.tmp"))
    assert len(partial) == 1 and partial[0].stat().st_size == 8 << 20  # really mid-write
    kill(child, signal.SIGKILL)
    assert child.returncode == -signal.SIGKILL
    if previous is None:
        assert not target.exists()
    else:
        assert target.read_bytes() == previous
    # only the temporary file is left over, never a partial file under the final name
    assert sorted(p.name for p in target.parent.iterdir()) == sorted(
        [partial[0].name] + ([target.name] if previous is not None else []))


@pytest.mark.slow
def test_prepare_stage_killed_while_writing_keeps_the_last_steps(cfg, tmp_path):
    """The real stage: its parquet write made slow, then SIGKILL; the old output still reads."""
    root = tmp_path / "project"
    write_dataset(root / "data" / "raw", n_flights=2)
    cfg["data"]["raw_dir"] = "data/raw"
    (root / "params.yaml").write_text(yaml.safe_dump(cfg))
    out = root / "data" / "prepared" / "steps.parquet"
    out.parent.mkdir(parents=True)
    before = pd.DataFrame({"flight": [7, 7], "t": [0.0, 0.1]})
    before.to_parquet(out)
    child = start("""
        import time
        import pandas as pd
        from mlfst.cli import main

        real = pd.DataFrame.to_parquet

        def slow(self, path, **kw):
            real(self.head(len(self) // 2), path, **kw)  # half of the new table is on disk
            print("ready", flush=True)
            time.sleep(60)

        pd.DataFrame.to_parquet = slow
        main(["prepare"])
    """, env={"MLFST_ROOT": str(root)})
    wait_ready(child)
    kill(child, signal.SIGKILL)
    pd.testing.assert_frame_equal(pd.read_parquet(out), before)
    assert not (root / "reports" / "prepare.json").exists()  # written after the steps


# MLflow runs end FAILED, never RUNNING


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("mlflow_root")


@pytest.fixture
def project(store: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """MLFST_ROOT at a temporary project, so runs go to its own mlflow.db."""
    previous_uri = mlflow.get_tracking_uri()
    monkeypatch.setenv("MLFST_ROOT", str(store))
    repo_root.cache_clear()
    yield store
    monkeypatch.delenv("MLFST_ROOT")
    repo_root.cache_clear()
    mlflow.set_tracking_uri(previous_uri)


def test_tracking_uri_waits_for_a_locked_store(project):
    assert tracking.tracking_uri() == f"sqlite:///{project / 'mlflow.db'}?timeout=60"


def test_an_exception_in_a_run_marks_it_failed_with_the_message(project):
    with pytest.raises(ValueError), tracking.mlflow_run("test", experiment="mlfst",
                                                        run_name="boom") as active:
        run_id = active.info.run_id
        raise ValueError("flight 12: the model exploded")
    run = MlflowClient(tracking.tracking_uri()).get_run(run_id)
    assert run.info.status == "FAILED"
    assert run.data.tags["error"] == "ValueError: flight 12: the model exploded"
    assert mlflow.active_run() is None


@pytest.mark.slow
def test_sigterm_in_a_run_marks_it_failed(project):
    child = start("""
        import time
        from mlfst import tracking

        with tracking.mlflow_run("test", experiment="mlfst", run_name="terminated") as active:
            print("ready", flush=True)
            print(active.info.run_id, flush=True)
            time.sleep(60)
    """, env={"MLFST_ROOT": str(project)})
    wait_ready(child)
    run_id = child.stdout.readline().strip() if child.stdout else ""
    kill(child, signal.SIGTERM)
    run = MlflowClient(tracking.tracking_uri()).get_run(run_id)
    assert run.info.status == "FAILED"
    assert run.data.tags["error"] == "SystemExit: terminated by signal SIGTERM"


def test_the_skipped_flights_are_on_the_run(project):
    report = project / "reports" / "data_quality.json"
    report.parent.mkdir(exist_ok=True)
    skipped = [{"flight": 3, "file": "data/raw/flights/3.csv", "reason": "no GPS fix"}]
    report.write_text(json.dumps({"skipped": skipped}))
    with tracking.mlflow_run("test", experiment="mlfst") as active:
        tracking.log_data_quality()
    client = MlflowClient(tracking.tracking_uri())
    run = client.get_run(active.info.run_id)
    assert run.info.status == "FINISHED"
    assert run.data.metrics["data/skipped_flights"] == 1
    assert run.data.tags["data.skipped_flights"] == "data/raw/flights/3.csv: no GPS fix"
    assert "data_quality.json" in [a.path for a in client.list_artifacts(active.info.run_id)]
