"""mlfst.tune: Optuna studies on synthetic flights, with a temporary storage and MLflow store."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import optuna
import pytest
from mlflow.tracking import MlflowClient
from optuna.storages.journal import JournalFileBackend, JournalStorage
from optuna.trial import TrialState

from mlfst import tune
from mlfst.config import as_dict, compose_config
from mlfst.paths import repo_root
from mlfst.tune import cache
from mlfst.tune.context import compose, require_inputs
from mlfst.tune.space import SearchParam, baseline_point, config_values, parse_space
from mlfst.tune.storage import FINISHED, is_journal
from mlfst.tune.summary import ENDED_UNRECORDED, close_dead_runs

MLFLOW_PARENT = "mlflow.parentRunId"
# A tiny model and short trials; two window sizes, one below HS and one not.
TINY = ["model.hidden=16", "model.head_hidden=8", "model.state_hidden=8", "train.max_epochs=2",
        "train.batch_size=64", "train.num_threads=1", "tune.trial.train.max_epochs=2",
        "tune.trial.windows.stride_train=8", "tune.trial.windows.stride_val=4",
        "tune.space.ws.choices=[10,30]", "tune.sampler.n_startup_trials=2",
        "tune.pruner.n_startup_trials=1", "tune.heartbeat_s=2", "tune.grace_s=30"]


@pytest.fixture(scope="module")
def root(tune_root: Path) -> Path:
    return tune_root


def settings(n: int, study: str, storage: str | None = None, workers: int = 1,
             extra: tuple[str, ...] = ()) -> tune.Settings:
    return tune.Settings(n_trials=n, study=study, workers=workers, storage=storage,
                         overrides=(*TINY, *extra))


def journal(path: Path) -> JournalStorage:
    return JournalStorage(JournalFileBackend(str(path)))


def load(study: str, storage: str) -> optuna.Study:
    return optuna.load_study(study_name=study, storage=journal(Path(storage))
                             if is_journal(storage) else storage)


def children(parent: str) -> list:
    client = MlflowClient(f"sqlite:///{repo_root() / 'mlflow.db'}")
    exp = client.get_experiment_by_name("mlfst-tune")
    return client.search_runs([exp.experiment_id],
                              filter_string=f"tags.mlflow.parentRunId = '{parent}'")


def progress(study: str, storage: str) -> tuple[int, list[int]]:
    """(finished, numbers running with an MLflow run); (0, []) before the study exists."""
    if is_journal(storage) and not Path(storage).exists():
        return 0, []
    try:
        trials = load(study, storage).get_trials(deepcopy=False)
    except KeyError:
        return 0, []
    finished = sum(t.state in FINISHED for t in trials)
    return finished, [t.number for t in trials
                      if t.state == TrialState.RUNNING and "mlflow_run_id" in t.user_attrs]


def finished_numbers(study: optuna.Study) -> list[int]:
    return sorted(t.number for t in study.get_trials(states=FINISHED))


BASE = {"train": {"w_traj": 1.0, "w_cls": 3.0, "lr": 1e-3},
        "windows": {"ws": 30, "hs": 30}, "model": {"traj_head": "time_distributed"}}


def test_the_default_space_parses_and_holds_the_base_config() -> None:
    space = parse_space(as_dict(compose_config(["+tune=default"]))["tune"]["space"])
    assert [p.name for p in space] == ["loss_ratio", "ws", "lr"]
    assert space[0].keys == ("train.w_traj", "train.w_cls")
    assert baseline_point(space, as_dict(compose_config())) == {
        "loss_ratio": 1.0, "ws": 30, "lr": 1e-3}


def test_a_ratio_keeps_the_base_sum_and_a_short_window_takes_the_flat_head() -> None:
    space = [SearchParam.from_spec("r", {"ratio": ["train.w_traj", "train.w_cls"],
                                         "type": "float", "low": 0.1, "high": 10}),
             SearchParam.from_spec("ws", {"key": "windows.ws", "type": "categorical",
                                          "choices": [10, 30]})]
    assert baseline_point(space, BASE) == {"r": pytest.approx(1 / 3), "ws": 30}
    values = config_values(space, {"r": 4.0, "ws": 10}, BASE)
    assert values == {"train.w_traj": pytest.approx(3.2), "train.w_cls": pytest.approx(0.8),
                      "windows.ws": 10, "model.traj_head": "flat"}
    assert "model.traj_head" not in config_values(space, {"r": 4.0, "ws": 30}, BASE)
    # Outside the space: no baseline trial.
    assert baseline_point(space, {**BASE, "windows": {"ws": 20, "hs": 30}}) is None


@pytest.mark.parametrize("spec, message", [
    ({"key": "train.weighting", "type": "categorical", "choices": [1], "requires": "x"},
     "unknown field"),
    ({"key": "train.lr", "ratio": ["a", "b"], "type": "float", "low": 0, "high": 1}, "either"),
    ({"ratio": ["a", "b", "c"], "type": "float", "low": 0, "high": 1}, "two config keys"),
    ({"key": "train.lr", "type": "uniform", "low": 0, "high": 1}, "type must be"),
])
def test_a_bad_space_entry_names_itself(spec: dict, message: str) -> None:
    with pytest.raises(ValueError, match=rf"tune\.space\.bad.*{message}"):
        SearchParam.from_spec("bad", spec)


def test_trial_values_are_merged_typed_and_must_be_config_keys() -> None:
    cfg = compose([], {"train.lr": 0.002, "windows.ws": 10, "model.hidden": 32},
                  {"train": {"limit_train_batches": 0.5}})
    assert (cfg["train"]["lr"], cfg["windows"]["ws"], cfg["model"]["hidden"]) == (
        0.002, 10, 32)
    assert cfg["train"]["limit_train_batches"] == 0.5
    assert cfg["split"]["seed"] == cfg["seed"]  # interpolations resolved after the merge
    with pytest.raises(Exception, match="weighting"):
        compose([], {"train.weighting": "fixed"})


def test_missing_inputs_say_run_split(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MLFST_ROOT", str(tmp_path))
    repo_root.cache_clear()
    try:
        with pytest.raises(ValueError, match="dvc repro split"):
            require_inputs()
    finally:
        monkeypatch.undo()
        repo_root.cache_clear()


def test_every_failed_trial_s_run_says_failed(tmp_path: Path) -> None:
    """A worker killed mid-trial leaves its run RUNNING; one killed between ending its run and
    the study storing the result leaves it FINISHED and "complete", and the study runs the trial
    again. The summary's close_dead_runs makes both runs say what the study says: failed."""
    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    experiment = client.create_experiment("close-dead-runs")
    study = optuna.create_study(storage=f"sqlite:///{tmp_path / 'optuna.db'}")

    def trial(state: TrialState, status: str, trial_state: str) -> str:
        rid = client.create_run(experiment, tags={"trial_state": trial_state}).info.run_id
        if status != "RUNNING":
            client.set_terminated(rid, status)
        t = study.ask()
        t.set_user_attr("mlflow_run_id", rid)
        study.tell(t, 1.0 if state == TrialState.COMPLETE else None, state=state)
        return rid

    mid_trial = trial(TrialState.FAIL, "RUNNING", "running")
    after_its_run = trial(TrialState.FAIL, "FINISHED", "complete")
    raised = trial(TrialState.FAIL, "FAILED", "failed")
    complete = trial(TrialState.COMPLETE, "FINISHED", "complete")
    raised_end = client.get_run(raised).info.end_time

    close_dead_runs(study, client)

    for rid in (mid_trial, after_its_run, raised):
        run = client.get_run(rid)
        assert (run.info.status, run.data.tags["trial_state"]) == ("FAILED", "failed")
    assert client.get_run(after_its_run).data.tags["error"] == ENDED_UNRECORDED
    assert "error" not in client.get_run(mid_trial).data.tags
    assert client.get_run(raised).info.end_time == raised_end  # left as its worker closed it
    run = client.get_run(complete)
    assert (run.info.status, run.data.tags["trial_state"]) == ("FINISHED", "complete")


@pytest.mark.slow
def test_study_of_three_trials(root: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    builds: list[int] = []
    real_build = cache.build_cache
    monkeypatch.setattr(cache, "build_cache",
                        lambda cfg, out, fp: (builds.append(cfg["windows"]["ws"]),
                                              real_build(cfg, out, fp)))
    summary = tune.run_study(settings(3, "three"))

    study = load("three", str(root / "optuna-journal.log"))  # the default storage
    assert (summary["finished"], len(study.trials)) == (3, 3)
    # The first trial is the untuned config, the reference the summary reports.
    assert study.trials[0].user_attrs["baseline"] and study.trials[0].params == {
        "loss_ratio": 1.0, "ws": 30, "lr": 1e-3}
    assert summary["baseline_trial"] == 0
    # Each window size is built once, into the cache, and reused by later trials.
    used = {t.params["ws"] for t in study.trials}
    assert sorted(builds) == sorted(used)
    assert {p.name for p in (root / "data" / "tune_cache").iterdir() if p.is_dir()} == {
        f"ws{ws}_hs30_s8_v4" for ws in used}

    runs = children(summary["mlflow_parent_run_id"])
    assert sorted(int(r.data.tags["optuna.trial"]) for r in runs) == [0, 1, 2]
    client = MlflowClient(f"sqlite:///{root / 'mlflow.db'}")
    for r in runs:
        assert r.data.tags["trial_state"] in ("complete", "pruned")
        assert "tune.loss_ratio" in r.data.params and "final/objective" in r.data.metrics
        assert len(client.get_metric_history(r.info.run_id, "val/fde_3s_m")) >= 1
    parent = client.get_run(summary["mlflow_parent_run_id"])
    assert parent.info.status == "FINISHED" and MLFLOW_PARENT not in parent.data.tags
    artifacts = {a.path for a in client.list_artifacts(parent.info.run_id)}
    assert {"optimization_history.png", "study_summary.json"} <= artifacts

    # tuned.yaml is a Hydra overlay of the best trial that composes and trains.
    tuned = root / "conf" / "experiment" / "tuned.yaml"
    assert tuned.read_text().startswith("# @package _global_")
    cfg = as_dict(compose_config(["experiment=tuned"]))
    best = study.best_trial
    assert cfg["windows"]["ws"] == best.params["ws"]
    assert cfg["train"]["lr"] == pytest.approx(best.params["lr"])
    assert cfg["train"]["w_traj"] / cfg["train"]["w_cls"] == pytest.approx(
        best.params["loss_ratio"])
    assert cfg["model"]["hidden"] == 16
    from mlfst.data import windows
    from mlfst.model import train

    windows.run(cfg)
    out = train.run(cfg)
    assert out["epochs"] >= 1 and (root / "models" / "model.ckpt").exists()


@pytest.mark.slow
def test_rerun_continues_the_study(root: Path, tmp_path: Path) -> None:
    """Two trials, then the same study to four: two more, under the same parent run."""
    storage = str(tmp_path / "optuna.log")
    first = tune.run_study(settings(2, "again", storage))
    second = tune.run_study(settings(4, "again", storage))
    assert (first["finished"], second["finished"]) == (2, 4)
    assert finished_numbers(load("again", storage)) == [0, 1, 2, 3]
    assert first["mlflow_parent_run_id"] == second["mlflow_parent_run_id"]
    runs = children(second["mlflow_parent_run_id"])
    assert sorted(int(r.data.tags["optuna.trial"]) for r in runs) == [0, 1, 2, 3]
    assert tune.run_study(settings(4, "again", storage))["finished"] == 4  # nothing left to do


@pytest.mark.slow
def test_killed_study_resumes_without_duplicates(root: Path, tmp_path: Path) -> None:
    """Run, kill -9 after two trials (in the third), rerun: four finished, none lost or repeated."""
    storage = str(tmp_path / "optuna.log")
    cmd = [sys.executable, "-m", "mlfst.cli", "tune", "--n-trials", "4", "--study", "resume",
           "--storage", storage, "--", *TINY]
    proc = subprocess.Popen(cmd, env={**os.environ, "MLFST_ROOT": str(root)},
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    running: list[int] = []
    try:
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline and proc.poll() is None:
            time.sleep(0.1)
            finished, running = progress("resume", storage)
            if finished >= 2 and running:
                break
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    before = load("resume", storage)
    assert len(finished_numbers(before)) >= 2

    summary = tune.run_study(settings(4, "resume", storage))
    study = load("resume", storage)
    assert summary["finished"] == 4 and len(finished_numbers(study)) == 4
    # The trials finished before the kill are kept as they were.
    assert set(finished_numbers(before)) <= set(finished_numbers(study))
    assert not study.get_trials(states=(TrialState.RUNNING,))
    # A trial killed while running is failed (its place freed), never left running.
    assert all(study.trials[n].state in (TrialState.FAIL, *FINISHED) for n in running)
    runs = children(summary["mlflow_parent_run_id"])
    done = [r for r in runs if r.data.tags["trial_state"] in ("complete", "pruned")]
    assert sorted(int(r.data.tags["optuna.trial"]) for r in done) == finished_numbers(study)
    assert all(r.info.status != "RUNNING" for r in runs)


@pytest.mark.slow
def test_two_workers_share_one_study(root: Path, tmp_path: Path) -> None:
    storage = str(tmp_path / "optuna.log")
    # Trials of a few seconds, so that a worker that starts a little later still gets some.
    summary = tune.run_study(settings(4, "parallel", storage, workers=2,
                                      extra=("tune.trial.windows.stride_train=2",)))
    study = load("parallel", storage)
    assert summary["finished"] == 4 and len(finished_numbers(study)) == 4
    pids = {t.user_attrs["worker"]["pid"] for t in study.get_trials(states=FINISHED)}
    assert len(pids) == 2
    assert len(children(summary["mlflow_parent_run_id"])) >= 4
