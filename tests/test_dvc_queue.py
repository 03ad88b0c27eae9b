"""DVC experiments on a tiny project (real DVC queue with its celery workers, real MLflow store):
two queued experiments run at once, each in its own copy of the project.

The tiny settings are the project's own conf/ there (an experiment overlay made the default),
because `dvc exp run -S` composes params.yaml from conf/ itself.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import time
from pathlib import Path

import pytest
from mlflow.tracking import MlflowClient

from helpers import run_in
from mlfst.evaluation.evaluate import headline_metrics
from synthetic import write_dataset

ROOT = Path(__file__).resolve().parents[1]
TINY = """# @package _global_
model: {hidden: 16, layers: 1, head_hidden: 8, state_hidden: 8}
train: {max_epochs: 2, batch_size: 64, patience: 1, num_threads: 1}
windows: {stride_train: 4, stride_val: 4}
evaluate:
  bootstrap: 50
  baselines: {max_windows: 300, forest_trees: 10, boosting: {max_iter: 10}}
  protocols: {hover_hold: {hold_s: 30}}
  leave_out: {pipeline: speed=10}
"""
EXPS = {"evalonly": "evaluate.bootstrap=60", "shorter": "train.max_epochs=1"}


def _run(cmd: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    return run_in(cmd, cwd, timeout=1500, env={"OMP_NUM_THREADS": "1"})


def _outputs(root: Path) -> dict[str, str]:
    """md5 of every file of the workspace's data, models, checkpoints and reports."""
    out = {}
    for top in ("data", "models", "models_leave_out", "checkpoints", "reports", "params.yaml"):
        for f in sorted([root / top] if (root / top).is_file() else (root / top).rglob("*")):
            if f.is_file():
                out[str(f.relative_to(root))] = hashlib.md5(f.read_bytes()).hexdigest()
    return out


@pytest.fixture(scope="module")
def project(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A committed tiny project after `dvc repro`: the experiments' baseline."""
    root = tmp_path_factory.mktemp("exp") / "project"
    root.mkdir()
    shutil.copytree(ROOT / "conf", root / "conf")
    (root / "conf/experiment/tiny.yaml").write_text(TINY)
    config = root / "conf/config.yaml"
    config.write_text(config.read_text().replace("- experiment: null", "- experiment: tiny"))
    for f in ("dvc.yaml", ".gitignore"):
        shutil.copy(ROOT / f, root / f)
    shutil.copytree(ROOT / "src", root / "src", ignore=shutil.ignore_patterns("__pycache__"))
    write_dataset(root / "data" / "raw", n_flights=6, ground_tests=1)
    for cmd in (["git", "init", "-q"], ["dvc", "init", "-q"],
                ["dvc", "config", "hydra.enabled", "true"], ["dvc", "add", "-q", "data/raw"],
                ["mlfst", "params"], ["dvc", "repro"], ["git", "add", "-A"],
                ["git", "-c", "user.name=t", "-c", "user.email=t@example.org", "commit", "-qm",
                 "baseline"]):
        _run(cmd, root)
    return root


@pytest.mark.slow
def test_two_queued_experiments_run_at_once_in_their_own_workspaces(project: Path) -> None:
    before = _outputs(project)
    baseline = json.loads((project / "models/train.json").read_text())
    for name, param in EXPS.items():
        _run(["dvc", "exp", "run", "--queue", "-n", name, "-S", param], project)
    _run(["dvc", "queue", "start", "-j", "2"], project)
    deadline = time.monotonic() + 1500
    while True:
        status = _run(["dvc", "queue", "status"], project).stdout
        if "Queued" not in status and "Running" not in status:
            break
        assert time.monotonic() < deadline, status
        time.sleep(5)
    assert status.count("Success") == 2, status + "\n".join(
        _run(["dvc", "queue", "logs", n], project).stdout[-2000:] for n in EXPS)

    # the main workspace's outputs are untouched
    assert _outputs(project) == before

    shown = json.loads(_run(["dvc", "exp", "show", "--json"], project).stdout)
    (base,) = [row for row in shown if row.get("experiments")]
    exps = {e["name"]: e for e in base["experiments"]}
    assert set(exps) == set(EXPS)
    metrics = {name: exps[name]["revs"][0]["data"]["metrics"]["reports/metrics.json"]["data"]
               for name in EXPS}
    main = json.loads((project / "reports/metrics.json").read_text())
    # only evaluate parameters changed: the same model on the same windows, same point figures
    assert metrics["evalonly"]["test/fde_3s_m"] == main["test/fde_3s_m"]
    # one epoch fewer: another model
    assert metrics["shorter"]["test/fde_3s_m"] != main["test/fde_3s_m"]

    client = MlflowClient(f"sqlite:///{project / 'mlflow.db'}")
    exp_id = client.get_experiment_by_name("mlfst").experiment_id
    for name in EXPS:
        (run,) = client.search_runs([exp_id], f"tags.`dvc.exp_name` = '{name}'")
        assert run.info.status == "FINISHED"
        # the experiment's own results, as `dvc exp show` has them
        for key in ("test/fde_3s_m", "test/f1_macro"):
            assert run.data.metrics[key] == pytest.approx(metrics[name][key]), (name, key)
    trained_in = client.search_runs([exp_id], "tags.`dvc.exp_name` = 'evalonly'")[0]
    # evaluate-only: not retrained; its run points at the run that trained the model
    assert trained_in.data.tags["mlfst.trained_in_run"] == baseline["mlflow_run_id"]
    assert "val/loss" not in trained_in.data.metrics
    # the baseline's run keeps its own test figures
    history = client.get_metric_history(baseline["mlflow_run_id"], "test/fde_3s_m")
    assert [m.value for m in history] == [main["test/fde_3s_m"]]
    # the headline is a pure function of the full results, in the experiments too
    results = json.loads((project / "reports/results.json").read_text())
    assert headline_metrics(results) == main
