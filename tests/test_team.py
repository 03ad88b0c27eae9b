"""A team's setup, real components: PostgreSQL 15, `mlflow server --app-name basic-auth` on it,
and `mlfst tune` worker processes (as on two machines) sharing a PostgreSQL Optuna storage."""

from __future__ import annotations

import base64
import os
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import mlflow
import optuna
import pytest
import requests
from mlflow.tracking import MlflowClient
from optuna.trial import TrialState

from mlfst import tracking
from mlfst.paths import repo_root
from mlfst.tune.storage import FINISHED

pytestmark = pytest.mark.slow

TUNER, TUNER_PASSWORD = "tuner", "tuner-pw-123456"
# The tiny model of test_tune.py, trials of a few seconds, and heartbeats fast enough that a
# killed worker's trial is found dead in seconds.
TINY = ["model.hidden=16", "model.head_hidden=8", "model.state_hidden=8",
        "train.batch_size=64", "train.num_threads=1", "tune.trial.train.max_epochs=2",
        "tune.trial.windows.stride_train=2", "tune.trial.windows.stride_val=4",
        "tune.space.ws.choices=[10,30]", "tune.sampler.n_startup_trials=2",
        "tune.pruner.n_startup_trials=1", "tune.heartbeat_s=1", "tune.grace_s=6"]


def get(url: str, user: str | None = None, password: str | None = None) -> int:
    req = urllib.request.Request(url)
    if user is not None:
        token = base64.b64encode(f"{user}:{password}".encode()).decode()
        req.add_header("Authorization", f"Basic {token}")
    try:
        with urllib.request.urlopen(req, timeout=30) as r:
            return int(r.status)
    except urllib.error.HTTPError as exc:
        return int(exc.code)


def test_the_store_follows_mlflows_variables(tmp_path: Path,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    """mlflow.db at the root by default; MLFLOW_TRACKING_URI and MLFLOW_REGISTRY_URI when set,
    for the stages (use_store) and the monitor's model loading alike."""
    from mlfst.monitor.backends import _mlflow_store

    monkeypatch.setenv("MLFST_ROOT", str(tmp_path))
    repo_root.cache_clear()
    try:
        assert tracking.tracking_uri() == f"sqlite:///{tmp_path / 'mlflow.db'}?timeout=60"
        assert tracking.registry_uri() == tracking.tracking_uri()
        monkeypatch.setenv("MLFLOW_TRACKING_URI", "http://127.0.0.1:9")
        assert tracking.registry_uri() == tracking.tracking_uri() == "http://127.0.0.1:9"
        monkeypatch.setenv("MLFLOW_REGISTRY_URI", f"sqlite:///{tmp_path / 'registry.db'}")
        with _mlflow_store(None):
            assert mlflow.get_tracking_uri() == "http://127.0.0.1:9"
            assert mlflow.get_registry_uri() == f"sqlite:///{tmp_path / 'registry.db'}"
    finally:
        repo_root.cache_clear()


def test_the_server_refuses_a_request_without_credentials(mlflow_server) -> None:
    import services

    url = f"{mlflow_server.url}/api/2.0/mlflow/experiments/search?max_results=1"
    assert get(url) == 401
    assert get(url, services.ADMIN, "wrong password") == 401
    assert get(url, services.ADMIN, services.ADMIN_PASSWORD) == 200


def test_runs_and_artefacts_go_to_the_server(mlflow_server, tmp_path: Path,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    """With MLFLOW_TRACKING_URI set, a stage's run is on the server, its artefacts in the
    server's --artifacts-destination, and nothing is written to the project's own store."""
    monkeypatch.setenv("MLFST_ROOT", str(tmp_path))
    repo_root.cache_clear()
    for k, v in mlflow_server.env().items():
        monkeypatch.setenv(k, v)
    try:
        with tracking.mlflow_run("train", experiment="team-check", config={"a": {"b": 1}}) as run:
            mlflow.log_metric("m", 1.5)
        rid = run.info.run_id
    finally:
        repo_root.cache_clear()
    client = MlflowClient(mlflow_server.url)  # with the credentials still set
    exp = client.get_experiment_by_name("team-check")
    assert exp.artifact_location.startswith("mlflow-artifacts:")
    assert exp.tags["mlflow.experimentKind"] == "custom_model_development"
    got = client.get_run(rid)
    assert got.info.status == "FINISHED" and got.data.metrics["m"] == 1.5
    assert got.data.params["a.b"] == "1"
    stored = list(mlflow_server.artifacts.rglob(f"{rid}/artifacts/config.yaml"))
    assert len(stored) == 1 and "b: 1" in stored[0].read_text()
    assert not (tmp_path / "mlflow.db").exists() and not (tmp_path / "mlartifacts").exists()


def add_user(server, user: str, password: str) -> None:
    import services

    r = requests.post(f"{server.url}/api/2.0/mlflow/users/create", timeout=30,
                      json={"username": user, "password": password},
                      auth=(services.ADMIN, services.ADMIN_PASSWORD))
    assert r.status_code == 200, r.text


def tune_worker(root: Path, env: dict[str, str], storage: str, n: int, log: Path,
                ) -> subprocess.Popen:
    """`mlfst tune` as a machine of the team runs it: the same storage and study name."""
    cmd = [sys.executable, "-m", "mlfst.cli", "tune", "--n-trials", str(n), "--study", "team",
           "--storage", storage, "--", *TINY]
    with open(log, "w") as out:
        return subprocess.Popen(cmd, env={**os.environ, **env, "MLFST_ROOT": str(root)},
                                stdout=out, stderr=subprocess.STDOUT)


def wait_for(cond, timeout_s: float, what: str, logs: list[Path]):  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if (got := cond()) is not None:
            return got
        time.sleep(0.2)
    tails = "\n".join(f"--- {p.name}\n{p.read_text()[-3000:]}" for p in logs)
    pytest.fail(f"timed out after {timeout_s} s waiting for {what}\n{tails}")


def test_two_machines_share_a_study_and_survive_kill_9(
        tune_root: Path, postgres, mlflow_server, tmp_path: Path,
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Two `mlfst tune` processes (two machines) on a PostgreSQL storage and the server, as a
    non-admin user: one MLflow parent run, exactly N finished trials. One is killed (-9)
    mid-trial: the other fails that trial by its stale heartbeat and runs it again."""
    n = 4
    storage = postgres.create_database("optuna_team")
    add_user(mlflow_server, TUNER, TUNER_PASSWORD)
    env = mlflow_server.env(TUNER, TUNER_PASSWORD)
    logs = [tmp_path / "a.log", tmp_path / "b.log"]
    a, b = (tune_worker(tune_root, env, storage, n, log) for log in logs)
    try:
        def a_training():  # type: ignore[no-untyped-def]
            try:
                trials = optuna.load_study(study_name="team", storage=storage).get_trials()
            except KeyError:
                return None
            return next((t for t in trials if t.state == TrialState.RUNNING
                         and t.user_attrs.get("worker", {}).get("pid") == a.pid
                         and "mlflow_run_id" in t.user_attrs), None)

        killed = wait_for(a_training, 240, "worker a to train a trial", logs)
        # at once: a trial of a few seconds may otherwise end, and be stored, before the kill
        a.send_signal(signal.SIGKILL)
        a.wait()
        assert b.wait(timeout=300) == 0, logs[1].read_text()[-3000:]
    finally:
        for p in (a, b):
            if p.poll() is None:
                p.kill()
                p.wait()

    study = optuna.load_study(study_name="team", storage=storage)
    trials = study.get_trials()
    done = sorted(t.number for t in trials if t.state in FINISHED)
    assert len(done) == n, [(t.number, t.state) for t in trials]
    assert not [t for t in trials if t.state == TrialState.RUNNING]
    assert trials[killed.number].state == TrialState.FAIL
    # Replaced: a retry of the killed trial, with its parameters, finished.
    retry = [t for t in trials if t.system_attrs.get("failed_trial") == killed.number]
    assert len(retry) == 1 and retry[0].state in FINISHED and retry[0].params == killed.params

    for k, v in mlflow_server.env().items():
        monkeypatch.setenv(k, v)
    client = MlflowClient(mlflow_server.url)
    exp = client.get_experiment_by_name("mlfst-tune")
    assert exp.artifact_location.startswith("mlflow-artifacts:")
    runs = client.search_runs([exp.experiment_id], filter_string="tags.`optuna.study` = 'team'")
    parents = [r for r in runs if r.data.tags["stage"] == "tune"]
    assert len(parents) == 1, [r.info.run_name for r in parents]
    parent = parents[0]
    assert parent.info.status == "FINISHED"
    assert study.user_attrs["mlflow_parent_run_id"] == parent.info.run_id
    nested = [r for r in runs if r.data.tags.get("mlflow.parentRunId") == parent.info.run_id]
    assert len(nested) == len(runs) - 1  # every trial's run is nested under that parent
    ok = sorted(int(r.data.tags["optuna.trial"]) for r in nested
                if r.data.tags["trial_state"] in ("complete", "pruned"))
    assert ok == done
    killed_run = client.get_run(killed.user_attrs["mlflow_run_id"])
    assert killed_run.info.status == "FAILED"  # closed by the surviving worker's summary
    # Trial artefacts went through the server, and nothing into the project's own store.
    assert list(mlflow_server.artifacts.rglob("config.yaml"))
    assert not (tune_root / "mlflow.db").exists()
