"""The study's MLflow parent run, its summary, and the tuned config.

The best trial becomes a Hydra overlay (conf/experiment/tuned.yaml by default): where its config
differs from conf/'s defaults, with a header that says where it came from.
"""

from __future__ import annotations

import contextlib
import logging
import tempfile
import time
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import optuna
import yaml
from mlflow.entities import Metric, Param
from mlflow.exceptions import MlflowException
from mlflow.tracking import MlflowClient
from optuna.trial import FrozenTrial, TrialState

from mlfst import atomic
from mlfst.paths import repo_root, resolve
from mlfst.tune.context import Context, compose, shown_url
from mlfst.tune.objective import OBJECTIVE_TEXT
from mlfst.tune.retry import with_retry
from mlfst.tune.space import config_values
from mlfst.tune.storage import wait_user_attr

log = logging.getLogger(__name__)
PARENT_ATTR = "mlflow_parent_run_id"
PARENT_WAIT_S = 60.0


def parent_run(ctx: Context, study: optuna.Study, client: MlflowClient,
               created: bool = True) -> str:
    """The study's MLflow parent run, kept as a user attribute of the study, so that every
    machine on the same storage finds it; reopened on a rerun.

    Only the process that created the study creates it: one that found the study waits for the
    creator to record it (a creator that died first leaves that to the next to arrive).
    """
    rid = study.user_attrs.get(PARENT_ATTR)
    if rid is None and not created:
        rid = wait_user_attr(study, PARENT_ATTR, PARENT_WAIT_S)
    if rid:
        with contextlib.suppress(MlflowException):
            if client.get_run(rid).info.lifecycle_stage == "active":
                with_retry(client.update_run, rid, status="RUNNING")
                return rid
    tags = {**ctx.run_tags, "stage": "tune", "optuna.study": ctx.study,
            "optuna.storage": shown_url(ctx.storage)}
    run = with_retry(client.create_run, ctx.experiment_id, run_name=f"study {ctx.study}",
                     tags=tags)
    rid = run.info.run_id
    params = {"study": ctx.study, "storage": shown_url(ctx.storage), "direction": "minimize",
              "objective": OBJECTIVE_TEXT, "base_overrides": " ".join(ctx.base_overrides)}
    with_retry(client.log_batch, rid, params=[Param(k, v[:6000]) for k, v in params.items()])
    study.set_user_attr(PARENT_ATTR, rid)
    return rid


ENDED_UNRECORDED = ("the study holds this trial as failed although its run had ended: the "
                    "worker died before the study stored the result, or the study refused "
                    "the value")


def close_dead_runs(study: optuna.Study, client: MlflowClient) -> None:
    """Every failed trial's MLflow run says it failed, as the study does: one left running by a
    worker that died mid-trial, and one the worker ended (complete) just before it died, so
    that the study never stored the result and runs the trial again."""
    for t in study.get_trials(deepcopy=False, states=(TrialState.FAIL,)):
        rid = t.user_attrs.get("mlflow_run_id")
        with contextlib.suppress(MlflowException):
            run = client.get_run(rid) if rid else None
            if run is None or run.info.status == "FAILED":
                continue
            if run.info.status != "RUNNING" and "error" not in run.data.tags:
                with_retry(client.set_tag, rid, "error", ENDED_UNRECORDED)
            with_retry(client.set_tag, rid, "trial_state", "failed")
            with_retry(client.set_terminated, rid, "FAILED")


def overlay(cfg: Mapping[str, Any], default: Mapping[str, Any]) -> dict[str, Any]:
    """The leaves of cfg that differ from default, nested."""
    out: dict[str, Any] = {}
    for k, v in cfg.items():
        d = default.get(k)
        if isinstance(v, Mapping) and isinstance(d, Mapping):
            sub = overlay(v, d)
            if sub:
                out[k] = sub
        elif k not in default or v != d:
            out[k] = v
    return out


def tuned_text(ctx: Context, best: FrozenTrial, counts: Mapping[str, int],
               body: Mapping[str, Any], baseline: FrozenTrial | None = None) -> str:
    a, h = best.user_attrs, ctx.horizon_s
    params = ", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                       for k, v in best.params.items())
    header = [
        "# @package _global_",
        f"# Written by `mlfst tune`: the best trial of Optuna study '{ctx.study}' in",
        f"# {shown_url(ctx.storage)}",
        f"# Trial {best.number}, best of {counts['finished']} finished ({counts['complete']} "
        f"complete, {counts['pruned']} pruned), objective {best.value:.4f}",
        f"# = val FDE@{h}s / constant velocity's ({a.get(f'fde_{h}s_rel_cv', float('nan')):.3f})"
        f" + (1 - val macro F1 {a.get('val_f1_macro', float('nan')):.3f}), on short trials.",
        f"# Parameters: {params}.",
        *([f"# The untuned conf/ defaults scored {baseline.value:.4f} on the same budget "
           f"(trial {baseline.number})."] if baseline is not None else []),
        f"# Base overrides: {' '.join(ctx.base_overrides) or '(none)'}.",
        "# Below: where that trial's config differs from conf/'s defaults (the short-trial",
        "# budget tune.trial is not part of it). Reproduce: make repro EXPERIMENT=tuned",
    ]
    return "\n".join(header) + "\n" + yaml.safe_dump(dict(body), sort_keys=False)


def write_tuned(ctx: Context, best: FrozenTrial, counts: Mapping[str, int],
                baseline: FrozenTrial | None = None) -> Path:
    # A trial stored before config_values were kept: its values from its params.
    values = best.user_attrs.get("config_values") or config_values(ctx.space, best.params,
                                                                   ctx.base)
    cfg = compose(ctx.base_overrides, values)
    body = overlay(cfg, compose())
    path = resolve(str(ctx.tune["tuned_path"]))
    atomic.write_text(path, tuned_text(ctx, best, counts, body, baseline))
    if path.parent == repo_root() / "conf" / "experiment":
        composed = compose([f"experiment={path.stem}"])
        if composed != cfg:
            log.warning("%s does not compose to the best trial's config", path)
    return path


def save_plots(study: optuna.Study, out: Path) -> list[Path]:
    """Optuna's matplotlib plots as PNGs; a plot the study cannot draw yet is left out."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from optuna.visualization import matplotlib as ovm

    written = []
    for name, plot in (("optimization_history", ovm.plot_optimization_history),
                       ("param_importances", ovm.plot_param_importances),
                       ("parallel_coordinate", ovm.plot_parallel_coordinate)):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                ax = plot(study)
            fig = np.ravel(ax)[0].figure
            fig.savefig(out / f"{name}.png", dpi=110, bbox_inches="tight")
            plt.close(fig)
            written.append(out / f"{name}.png")
        except Exception as exc:
            log.warning("plot %s left out: %s", name, exc)
    return written


def state_counts(study: optuna.Study) -> dict[str, int]:
    """Trials by state; a surplus trial (a place given back) is not a failure."""
    trials = study.get_trials(deepcopy=False)
    complete = sum(t.state == TrialState.COMPLETE for t in trials)
    pruned = sum(t.state == TrialState.PRUNED for t in trials)
    failed = sum(t.state == TrialState.FAIL and not t.user_attrs.get("surplus") for t in trials)
    return {"complete": complete, "pruned": pruned, "failed": failed,
            "finished": complete + pruned}


def log_summary(client: MlflowClient, parent: str, study: optuna.Study, summary: dict[str, Any],
                ctx: Context) -> None:
    step = summary["finished"]
    now = int(time.time() * 1000)
    metrics = {k: summary[k] for k in ("complete", "pruned", "failed", "finished", "wall_s")}
    if summary.get("best_value") is not None:
        metrics["best_value"] = summary["best_value"]
    with_retry(client.log_batch, parent,
               metrics=[Metric(f"study/{k}", float(v), now, step) for k, v in metrics.items()])
    tags = {"n_trials": str(ctx.n_trials), "best_trial": str(summary.get("best_trial")),
            **{f"best.{k}": str(v) for k, v in (summary.get("best_params") or {}).items()}}
    for k, v in tags.items():
        with_retry(client.set_tag, parent, k, v)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        atomic.write_json(out / "study_summary.json", summary)
        (out / "tune.yaml").write_text(yaml.safe_dump(ctx.tune, sort_keys=False))
        trials = study.trials_dataframe(attrs=("number", "state", "value", "params",
                                               "duration", "user_attrs"))
        trials.to_csv(out / "trials.csv", index=False)
        save_plots(study, out)
        with_retry(client.log_artifacts, parent, tmp)


def summarise(ctx: Context, study: optuna.Study, client: MlflowClient, parent: str,
              wall_s: float) -> dict[str, Any]:
    close_dead_runs(study, client)
    counts = state_counts(study)
    summary: dict[str, Any] = {"study": ctx.study, "storage": shown_url(ctx.storage),
                               "n_trials": ctx.n_trials, **counts, "wall_s": round(wall_s, 1),
                               "mlflow_parent_run_id": parent, "tuned_path": None}
    baseline = next((t for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
                     if t.user_attrs.get("baseline")), None)
    if baseline is not None:
        summary.update(baseline_trial=baseline.number, baseline_value=baseline.value,
                       baseline=dict(baseline.user_attrs))
    if counts["complete"]:
        best = study.best_trial
        summary.update(best_trial=best.number, best_value=best.value, best_params=best.params,
                       best=dict(best.user_attrs),
                       tuned_path=str(write_tuned(ctx, best, counts, baseline)))
    log_summary(client, parent, study, summary, ctx)
    status = "FINISHED" if counts["finished"] >= ctx.n_trials else "KILLED"
    with_retry(client.set_terminated, parent, status)
    return summary


def print_summary(s: Mapping[str, Any]) -> None:
    print(f"[tune] study '{s['study']}': {s['finished']}/{s['n_trials']} trials finished "
          f"({s['complete']} complete, {s['pruned']} pruned, {s['failed']} failed) "
          f"in {s['wall_s']:.0f} s this run")
    if s.get("best_value") is None:
        print("[tune] no complete trial yet: nothing tuned")
        return
    b = s["best"]
    rel = next((v for k, v in b.items() if k.endswith("_rel_cv")), float("nan"))
    print(f"[tune] best: trial {s['best_trial']}, objective {s['best_value']:.4f} "
          f"(FDE {rel:.3f}x constant velocity, macro F1 {b.get('val_f1_macro', float('nan')):.3f})")
    print(f"[tune] best params: {s['best_params']}")
    if s.get("baseline_value") is not None:
        c = s["baseline"]
        rel = next((v for k, v in c.items() if k.endswith("_rel_cv")), float("nan"))
        print(f"[tune] untuned conf/ defaults: trial {s['baseline_trial']}, objective "
              f"{s['baseline_value']:.4f} (FDE {rel:.3f}x constant velocity, macro F1 "
              f"{c.get('val_f1_macro', float('nan')):.3f})")
    print(f"[tune] tuned config: {s['tuned_path']} (make repro EXPERIMENT=tuned)")
    print(f"[tune] MLflow: parent run {s['mlflow_parent_run_id']} (make ui)")
