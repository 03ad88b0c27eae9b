"""One tiny end-to-end run of the real stages: real DVC, real MLflow store, in a temp project;
then, on the same project, `mlfst evaluate --flights`, the studies (`mlfst repro --studies`)
and two queued DVC experiments run at once (real DVC queue with its celery workers), each in its
own copy of the project.

One tiny project serves every test here, so that `dvc repro` of it runs once per test session.
Its tiny settings are the project's own conf/ (an experiment overlay made the default), because
`dvc exp run -S` composes params.yaml from conf/ itself.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
import yaml
from mlflow.tracking import MlflowClient

sys.path.insert(0, str(Path(__file__).parent))
from helpers import run_in
from mlfst.evaluation.report.files import headline_metrics
from synthetic import write_dataset

ROOT = Path(__file__).resolve().parents[1]
TINY = """# @package _global_
model: {hidden: 16, layers: 1, head_hidden: 8, state_hidden: 8}
train: {max_epochs: 2, batch_size: 64, patience: 1, num_threads: 1}
windows: {stride_train: 4, stride_val: 4}
evaluate:
  bootstrap: 50
  baselines: {max_windows: 500, forest_trees: 10, boosting: {max_iter: 10}}
  protocols: {hover_hold: {hold_s: 30}}
  # the synthetic flights are all planned at 25 m: leave out a speed instead
  leave_out: {pipeline: speed=10, studies: [speed=8]}
studies: {seeds: [1]}
"""
# the queued experiments: one changes only evaluate parameters, one retrains
EXPS = {"evalonly": "evaluate.bootstrap=60", "shorter": "train.max_epochs=1"}


def _run(cmd: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    return run_in(cmd, cwd, timeout=1500)


@pytest.fixture(scope="module")
def tiny_project(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A fresh project (conf/ with the tiny overlay as default, dvc.yaml, studies/dvc.yaml,
    synthetic data/raw added to DVC) after `dvc repro`, committed: the experiments' baseline."""
    root = tmp_path_factory.mktemp("project")
    shutil.copytree(ROOT / "conf", root / "conf")
    (root / "conf/experiment/tiny.yaml").write_text(TINY)
    config = root / "conf/config.yaml"
    config.write_text(config.read_text().replace("- experiment: null", "- experiment: tiny"))
    for f in ("dvc.yaml", ".gitignore"):
        shutil.copy(ROOT / f, root / f)
    (root / "studies").mkdir()
    shutil.copy(ROOT / "studies" / "dvc.yaml", root / "studies" / "dvc.yaml")
    # stage deps; the code that runs is the installed package
    shutil.copytree(ROOT / "src", root / "src", ignore=shutil.ignore_patterns("__pycache__"))
    write_dataset(root / "data" / "raw", n_flights=7, gap_flight=2, ground_tests=1)
    for cmd in (["git", "init", "-q"], ["dvc", "init", "-q"],
                ["dvc", "config", "hydra.enabled", "true"],
                # params.yaml first: studies/dvc.yaml reads it (vars), for `dvc add` too
                ["mlfst", "params"], ["dvc", "add", "-q", "data/raw"], ["mlfst", "repro"],
                ["git", "add", "-A"],
                ["git", "-c", "user.name=t", "-c", "user.email=t@example.org", "commit", "-qm",
                 "baseline"]):
        _run(cmd, root)
    return root


@pytest.mark.slow
def test_repro_runs_every_stage_and_writes_the_declared_outputs(tiny_project: Path) -> None:
    for out in ("data/prepared/steps.parquet", "data/labelled/steps.parquet",
                "data/splits/splits.json", "data/windows/train/steps.npy", "models/model.ckpt",
                "reports/metrics.json", "reports/results.json", "reports/leave_out/results.json",
                "reports/report.md", "reports/labels.json",
                "reports/figures/error_cdf.png", "reports/plots/error_quantiles.csv"):
        assert (tiny_project / out).exists(), out
    status = run_in(["dvc", "status", "dvc.yaml"], tiny_project).stdout
    assert "changed" not in status, status


@pytest.mark.slow
def test_metrics_cover_model_and_baselines_in_metres(tiny_project: Path) -> None:
    metrics = json.loads((tiny_project / "reports/results.json").read_text())
    assert set(metrics["trajectory"]) == {"model", "hold", "constant_velocity",
                                          "finite_difference", "constant_acceleration",
                                          "kalman", "ridge", "knn", "boosting"}
    assert set(metrics["state_baselines"]) == {"causal_rule", "forest"}
    # every headline figure has its flight-bootstrap interval, around the estimate
    model = metrics["intervals"]["trajectory"]["predictors"]["model"]["3s"]["mean"]
    assert model["low"] - 1e-9 <= model["estimate"] <= model["high"] + 1e-9
    assert model["estimate"] == pytest.approx(metrics["trajectory"]["model"]["all"]["3d"]["3s"]
                                              ["mean"])
    assert set(metrics["intervals"]["trajectory"]["model_minus"]) == set(
        metrics["trajectory"]) - {"model"}
    assert {"state at t", "airborne at t", "planned speed"} <= set(
        metrics["breakdowns"]["model"])
    for subset in ("all", "airborne"):
        for kind in ("3d", "horizontal"):
            assert set(metrics["trajectory"]["model"][subset][kind]) == {"1s", "2s", "3s"}
    assert 0.0 <= metrics["states"]["macro"]["f1"] <= 1.0
    # the ground-test flight (no GPS fix) is not on route R1 and never reaches the windows
    splits = json.loads((tiny_project / "data/splits/splits.json").read_text())
    assert all(8 not in flights for flights in splits.values())
    # params record what ran: the tiny model, not the default
    params = yaml.safe_load((tiny_project / "params.yaml").read_text())
    assert params["model"]["hidden"] == 16


@pytest.mark.slow
def test_dvc_metrics_are_the_scalar_headline_of_the_results(tiny_project: Path) -> None:
    results = json.loads((tiny_project / "reports/results.json").read_text())
    metrics = json.loads((tiny_project / "reports/metrics.json").read_text())
    assert metrics == headline_metrics(results)
    assert metrics["test/fde_3s_m"] == results["trajectory"]["model"]["all"]["3d"]["3s"]["mean"]
    assert metrics["test/fde_1s_airborne_m"] == \
        results["trajectory"]["model"]["airborne"]["3d"]["1s"]["mean"]
    best = results["best_baseline"]["3s"]
    assert metrics["best_baseline_3s/name"] == best
    assert metrics["best_baseline_3s/fde_m"] == \
        results["trajectory"][best]["all"]["3d"]["3s"]["mean"]
    for protocol in ("joined_midair", "hover_hold", "another_pack", "low_takeoff", "leave_out"):
        fde = results["protocols"][protocol]["fde_m"]
        assert metrics[f"{protocol}/fde_3s_m"] == fde["model"]["all"]["3s"]
        assert metrics[f"{protocol}/cv_fde_3s_m"] == fde["constant_velocity"]["all"]["3s"]
    assert all(isinstance(v, float) for k, v in metrics.items() if not k.endswith("/name"))
    assert len(metrics) <= 25  # the headline, and each protocol's 3-s error of model and cv
    # what DVC shows: the stages' small metric files (and the studies' one), not the results
    shown = json.loads(run_in(["dvc", "metrics", "show", "--json"], tiny_project).stdout)
    files = set(shown[""]["data"]) - {"reports/studies/metrics.json"}
    assert files == {"reports/metrics.json", "reports/prepare.json", "reports/labels.json"}, files


@pytest.mark.slow
def test_metrics_score_the_regions_and_the_anticipation(tiny_project: Path) -> None:
    metrics = json.loads((tiny_project / "reports/results.json").read_text())
    regions = metrics["regions"]
    assert regions["level"] == 0.9
    assert set(regions["predictors"]) == {"model", "model_constant", "model_online",
                                          "constant_velocity"}
    for sub in ("all", "airborne", "TURN"):
        cell = regions["predictors"]["model"][sub]["3s"]
        assert 0.0 <= cell["coverage"]["estimate"] <= 1.0 and cell["radius_m"]["estimate"] > 0
    # the constant-radius regions have one radius for every window
    cv = regions["predictors"]["constant_velocity"]
    assert cv["all"]["1s"]["radius_m"]["low"] == pytest.approx(cv["all"]["1s"]["radius_m"]
                                                               ["high"])
    ant = metrics["anticipation"]
    assert ant["horizons_s"] == [1.0, 2.0, 3.0]
    assert set(ant["predictors"]) == {"model", "persistence", "causal_rule", "forest"}
    assert set(ant["predictors"]["model"]["all"]) == {"1s", "2s", "3s"}
    assert set(ant["onsets"]["states"]) == {"TURN", "ASCEND", "DESCEND"}
    assert ant["label_lookahead_s"]["TURN"] == pytest.approx(0.5)
    # the protocols carry the regions too
    assert "regions" in metrics["protocols"]["joined_midair"]
    assert "regions" in metrics["protocols"]["leave_out"]


@pytest.mark.slow
def test_dvc_plots_are_the_plot_data_and_the_reports_figures(tiny_project: Path) -> None:
    shown = json.loads(run_in(["dvc", "plots", "show", "--json", "--split"], tiny_project).stdout)
    kinds = {path: {p["type"] for p in plots} for path, plots in shown["data"].items()}
    for fig in ("error_cdf", "intervals", "confusion"):
        assert kinds[f"reports/figures/{fig}.png"] == {"image"}, kinds
    assert {"vega"} <= kinds["reports/plots/error_quantiles.csv"], kinds


@pytest.mark.slow
def test_train_and_evaluate_are_one_mlflow_run_with_params_metrics_and_model(
        tiny_project: Path) -> None:
    client = MlflowClient(f"sqlite:///{tiny_project / 'mlflow.db'}")
    exp = client.get_experiment_by_name("mlfst")
    assert exp is not None
    assert exp.artifact_location.startswith((tiny_project / "mlartifacts").as_uri())
    (run,) = client.search_runs([exp.experiment_id])
    assert run.info.status == "FINISHED"
    assert run.data.params["model.hidden"] == "16"
    assert run.data.tags["data_md5"]
    assert {"val/loss", "val/fde_3s_m", "test/fde_3s_m", "test/f1_macro",
            "test_constant_velocity/fde_3s_m"} <= set(run.data.metrics)
    history = client.get_metric_history(run.info.run_id, "val/loss")
    assert len(history) == 2  # one point per epoch
    artifacts = {a.path for a in client.list_artifacts(run.info.run_id)}
    assert {"config.yaml", "reports", "figures"} <= artifacts
    models = client.search_logged_models([exp.experiment_id])
    assert models and models[0].source_run_id == run.info.run_id
    # the first registered model is the champion, with the figure it was chosen on
    champion = client.get_model_version_by_alias("mlfst", "champion")
    assert champion.run_id == run.info.run_id
    assert champion.tags["mlfst.score_metric"] == "test/fde_3s_m"
    assert float(champion.tags["mlfst.score"]) == pytest.approx(run.data.metrics["test/fde_3s_m"])


@pytest.mark.slow
def test_mlfst_evaluate_on_a_folder_of_new_flights_prints_the_table(
        tiny_project: Path, tmp_path: Path) -> None:
    flights = write_dataset(tmp_path / "mine", n_flights=3, first_id=100)
    (flights / "parameters.csv").unlink()  # optional for a user's own flights
    # flight 102 flown 3 degrees further north than the site (data.site)
    elsewhere = flights / "flights" / "102.csv"
    df = pd.read_csv(elsewhere)
    df["position_y"] += 3.0
    df.to_csv(elsewhere, index=False)
    proc = run_in(["mlfst", "evaluate", "--flights", str(flights)], tiny_project)
    out = proc.stdout
    assert "constant velocity" in out and "MLF-ST" in out and "macro F1" in out
    assert "flight 102" in proc.stderr and "outside the site" in proc.stderr
    assert "--any-site" in proc.stderr and " 2 flights;" in out
    anywhere = run_in(["mlfst", "evaluate", "--flights", str(flights), "--any-site",
                     "--no-mlflow"], tiny_project)
    assert "outside the site" not in anywhere.stderr and " 3 flights;" in anywhere.stdout
    client = MlflowClient(f"sqlite:///{tiny_project / 'mlflow.db'}")
    exp = client.get_experiment_by_name("mlfst-evaluate")
    assert exp is not None and len(client.search_runs([exp.experiment_id])) == 1


@pytest.mark.slow
def test_evaluate_flights_names_the_pipelines_own_training_flights(tiny_project: Path) -> None:
    splits = json.loads((tiny_project / "data/splits/splits.json").read_text())
    proc = run_in(["mlfst", "evaluate", "--flights", str(tiny_project / "data/raw"), "--no-mlflow"],
                tiny_project)
    log = proc.stdout + proc.stderr
    for flight in splits["train"]:
        assert f"is training flight {flight} of the pipeline" in log
    for flight in splits["test"]:
        assert f"is training flight {flight} " not in log
    assert "Airborne windows only" in proc.stdout


@pytest.mark.slow
def test_report_reads_without_code(tiny_project: Path) -> None:
    text = (tiny_project / "reports/report.md").read_text()
    for section in ("## In short", "## Headline", "airborne, t+3 s", "## Generalisation",
                    "Joined mid-air, altitude drifting", "Leave one value out",
                    "paper Table II", "## The model against each baseline",
                    "## Horizontal and vertical", "## Where the model errs",
                    "Tables III and IV", "k nearest neighbours", "labelling rule on the window",
                    "95 %"):
        assert section in text, section
    for fig in ("error_cdf", "intervals", "confusion", "flight", "regions", "onsets"):
        assert (tiny_project / f"reports/figures/{fig}.png").stat().st_size > 10_000
        assert f"figures/{fig}.png" in text


@pytest.mark.slow
def test_studies_train_single_task_and_seed_models_and_write_their_report(
        tiny_project: Path) -> None:
    # `make studies`: the pipeline's phases (nothing left to run), then the studies two at a time
    lines = run_in(["mlfst", "repro", "--studies"], tiny_project).stdout.splitlines()
    for stage in ("leave_out@speed=8", "seed@1", "single_task@state"):
        assert any(line.startswith(f"[{stage}] ") for line in lines), stage
    for out in ("studies/single_task/trajectory/model.ckpt", "studies/single_task/state/model.ckpt",
                "studies/seeds/1/model.ckpt", "studies/seeds/1/splits.json",
                "reports/studies/report.md", "reports/studies/figures/seeds.png",
                "studies/leave_out/speed=8/results.json"):
        assert (tiny_project / out).exists(), out
    metrics = json.loads((tiny_project / "reports/studies/results.json").read_text())
    assert set(metrics["seeds"]) == {"42", "1"}
    headline = json.loads((tiny_project / "reports/studies/metrics.json").read_text())
    assert headline["seeds/model_fde_3s_mean_m"] == pytest.approx(
        metrics["seed_spread"]["model"]["3s"]["mean"])
    assert all(isinstance(v, float) for v in headline.values())
    assert set(metrics["multitask"]["trajectory"]["joint_minus_single"]) == {"1s", "2s", "3s"}
    assert set(metrics["multitask"]["regions"]["joint_minus_single"]) == {"1s", "2s", "3s"}
    assert "state_only" in metrics["multitask"]["anticipation"]["model_minus"]
    # seed 1 is another split of the same flights
    default = json.loads((tiny_project / "data/splits/splits.json").read_text())
    other = json.loads((tiny_project / "studies/seeds/1/splits.json").read_text())
    assert sorted(f for part in default.values() for f in part) == sorted(
        f for part in other.values() for f in part)
    assert default != other
    text = (tiny_project / "reports/studies/report.md").read_text()
    assert "Does one shared model do both tasks" in text and "Spread over split seeds" in text
    client = MlflowClient(f"sqlite:///{tiny_project / 'mlflow.db'}")
    exp = client.get_experiment_by_name("mlfst-studies")
    assert exp is not None
    studies = sorted(r.data.tags.get("study") for r in client.search_runs([exp.experiment_id]))
    assert studies == ["report", "seeds", "single-task", "single-task"]
    # the studies are not part of the default pipeline
    assert "single_task" not in run_in(["dvc", "repro", "--dry"], tiny_project).stdout


# Two queued DVC experiments on the same project, last: their runs join its MLflow store
# (the single-run check above counts the runs).
def _outputs(root: Path) -> dict[str, str]:
    """md5 of every file of the workspace's data, models, checkpoints and reports."""
    out = {}
    for top in ("data", "models", "models_leave_out", "checkpoints", "reports", "params.yaml"):
        for f in sorted([root / top] if (root / top).is_file() else (root / top).rglob("*")):
            if f.is_file():
                out[str(f.relative_to(root))] = hashlib.md5(f.read_bytes()).hexdigest()
    return out


@pytest.mark.slow
def test_two_queued_experiments_run_at_once_in_their_own_workspaces(tiny_project: Path) -> None:
    project = tiny_project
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
