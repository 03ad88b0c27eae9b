"""MLflow tracking: the project's own store (sqlite:///mlflow.db at the repository root;
`paths.store_root`: the parent workspace's for a DVC experiment), or the
team's server named by MLFLOW_TRACKING_URI (and MLFLOW_REGISTRY_URI), with its credentials in
MLFLOW_TRACKING_USERNAME / MLFLOW_TRACKING_PASSWORD, which MLflow's client reads itself."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import threading
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import mlflow
import yaml
from mlflow.exceptions import MlflowException
from mlflow.tracking import MlflowClient

from mlfst.config import as_dict, flatten, load_params
from mlfst.paths import repo_root, store_root

ENV_VARS = ("MLFLOW_TRACKING_URI", "MLFLOW_REGISTRY_URI")
EXPERIMENT_TAGS = {"mlflow.experimentKind": "custom_model_development"}


def tracking_uri() -> str:
    """MLFLOW_TRACKING_URI when set (a team's server), else the project's sqlite file."""
    # timeout: a writer waits up to 60 s for another process's lock on mlflow.db (a concurrent
    # train, evaluate or tune) instead of failing after sqlite's default 5 s.
    # store_root: a DVC experiment's runs go to its parent workspace's store, not its copy's
    return (os.environ.get("MLFLOW_TRACKING_URI")
            or f"sqlite:///{store_root() / 'mlflow.db'}?timeout=60")


def registry_uri() -> str:
    """MLFLOW_REGISTRY_URI when set, else the tracking store (MLflow's own default)."""
    return os.environ.get("MLFLOW_REGISTRY_URI") or tracking_uri()


def is_server(uri: str) -> bool:
    return uri.startswith(("http://", "https://"))


def client() -> MlflowClient:
    return MlflowClient(tracking_uri(), registry_uri())


def set_uris(tracking: str, registry: str) -> None:
    """mlflow.set_tracking_uri, set_registry_uri, leaving os.environ as the user set it.

    MLflow's setter also exports MLFLOW_TRACKING_URI; left there, it would read back as the
    user's choice (tracking_uri()) after the project root changed, or in a subprocess.
    """
    before = {k: os.environ.get(k) for k in ENV_VARS}
    mlflow.set_tracking_uri(tracking)
    mlflow.set_registry_uri(registry)
    for k, v in before.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


def use_store() -> None:
    """Point the fluent API (mlflow.start_run, log_model, register) at the project's store."""
    set_uris(tracking_uri(), registry_uri())


def artifact_root() -> str:
    return (store_root() / "mlartifacts").as_uri()


def experiment_id(name: str) -> str:
    """The experiment's id, created (once, even by workers racing) when it is missing.

    On a server the server picks the artefact location (its proxied --artifacts-destination),
    so artefacts go through it; a local store keeps them beside mlflow.db in mlartifacts/.
    The experimentKind tag makes MLflow's UI open the experiment on its runs, not GenAI views.
    """
    c = client()
    exp = c.get_experiment_by_name(name)
    if exp is None:
        location = None if is_server(tracking_uri()) else f"{artifact_root()}/{name}"
        try:
            return c.create_experiment(name, artifact_location=location, tags=EXPERIMENT_TAGS)
        except MlflowException as exc:
            exp = c.get_experiment_by_name(name)  # another process created it meanwhile
            if exp is None:
                raise exc
    for k, v in EXPERIMENT_TAGS.items():
        if exp.tags.get(k) != v:  # an experiment made before the tag was set
            c.set_experiment_tag(exp.experiment_id, k, v)
    return exp.experiment_id


def git_commit() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], cwd=repo_root(), capture_output=True,
                              text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def data_version() -> str:
    """The md5 of data/raw recorded in data.dvc."""
    dvc_file = repo_root() / "data.dvc"
    if not dvc_file.exists():
        return "unknown"
    outs = yaml.safe_load(dvc_file.read_text()).get("outs", [{}])
    return str(outs[0].get("md5", "unknown"))


# DVC sets DVC_EXP_NAME for the stages of `dvc exp run` (queued or not)
DVC_EXP_TAG = "dvc.exp_name"


def run_tags(stage: str) -> dict[str, str]:
    tags = {"stage": stage, "git_commit": git_commit(), "data_md5": data_version(),
            "mlflow.source.git.commit": git_commit()}
    if os.environ.get("DVC_EXP_NAME"):
        tags[DVC_EXP_TAG] = os.environ["DVC_EXP_NAME"]
    return tags


def of_another_experiment(run_id: str) -> bool:
    """Whether the run was opened by another DVC experiment than this process's (one that
    changed only evaluate parameters reuses its baseline's model, and so its train run)."""
    exp = os.environ.get("DVC_EXP_NAME")
    return bool(exp) and client().get_run(run_id).data.tags.get(
        DVC_EXP_TAG) != exp


def log_data_quality(path: Path | None = None) -> None:
    """What prepare skipped or dropped and why (reports/data_quality.json), on the active run."""
    path = path or repo_root() / "reports" / "data_quality.json"
    if not path.exists():
        return
    quality = json.loads(path.read_text())
    skipped = quality.get("skipped", [])
    mlflow.log_artifact(str(path))
    mlflow.log_metric("data/skipped_flights", len(skipped))
    mlflow.log_metric("data/dropped_rows", len(quality.get("dropped_rows", [])))
    if skipped:
        mlflow.set_tag("data.skipped_flights", "; ".join(
            f"{d['file']}: {d['reason']}" for d in skipped)[:5000])


def _sigterm_to_exit(signum: int, frame: Any) -> None:
    raise SystemExit(f"terminated by signal {signal.Signals(signum).name}")


@contextmanager
def mlflow_run(stage: str, *, experiment: str, run_name: str | None = None,
               run_id: str | None = None,
               config: Mapping[str, Any] | None = None) -> Iterator[mlflow.ActiveRun]:
    """An MLflow run (new, or `run_id` resumed) that ends FAILED with the error on an exception.

    `experiment` is the caller's `mlflow.experiments.<kind>` (conf/config.yaml): the one place
    the experiments are named; a resumed run stays in its own.

    `run_id` of another DVC experiment (`of_another_experiment`) is not resumed: the run is a new
    one with this workspace's params, tagged `mlfst.trained_in_run`.

    SIGTERM (kill, a timeout) becomes a SystemExit inside the run, so it ends FAILED too rather
    than RUNNING; only SIGKILL still leaves a run RUNNING.
    """
    use_store()
    exp_id = experiment_id(experiment)
    trained_in = None
    if run_id is not None and of_another_experiment(run_id):
        # its own run, linked to the one that trained the model, which stays as it was
        trained_in, run_id = run_id, None
        config = config if config is not None else as_dict(load_params())
    run = mlflow.start_run(run_id=run_id, experiment_id=None if run_id else exp_id,
                           run_name=run_name)
    previous = None
    if (threading.current_thread() is threading.main_thread()
            and signal.getsignal(signal.SIGTERM) is signal.SIG_DFL):
        previous = signal.signal(signal.SIGTERM, _sigterm_to_exit)
    try:
        if run_id is None:
            mlflow.set_tags(run_tags(stage))
        if trained_in is not None:
            mlflow.set_tag("mlfst.trained_in_run", trained_in)
        if config is not None:
            mlflow.log_params({k: str(v)[:6000] for k, v in flatten(dict(config)).items()})
            mlflow.log_text(yaml.safe_dump(dict(config), sort_keys=False), "config.yaml")
        yield run
    except BaseException as exc:
        mlflow.set_tag("error", f"{type(exc).__name__}: {exc}"[:5000])
        mlflow.end_run(status="FAILED")
        raise
    else:
        mlflow.end_run(status="FINISHED")
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
