"""What every tune process composes the same way: settings, the study's context, trial configs.

Configs are composed with Hydra's compose API: the user's overrides as Hydra overrides, a
trial's values merged in as typed values (never written out as override strings first).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hydra import compose as hydra_compose
from hydra import initialize_config_dir
from omegaconf import OmegaConf, open_dict

from mlfst import tracking
from mlfst.config import as_dict
from mlfst.data.schema import DataError
from mlfst.kinematics import horizon_steps
from mlfst.paths import repo_root, resolve
from mlfst.tune.space import SearchParam, parse_space

INPUTS = ("data/labelled/steps.parquet", "data/splits/splits.json")


@dataclass(frozen=True)
class Settings:
    """One `mlfst tune` invocation: CLI values, None where conf/tune decides."""

    n_trials: int | None = None
    study: str | None = None
    workers: int | None = None
    storage: str | None = None
    overrides: tuple[str, ...] = ()


@dataclass
class Context:
    """Everything a worker needs, composed from conf/ the same way in every process."""

    study: str
    n_trials: int
    workers: int
    storage: str                  # a database URL, or a journal file's absolute path
    tune: dict[str, Any]
    space: list[SearchParam]
    base_overrides: list[str]     # the user's overrides of the pipeline config
    base: dict[str, Any]          # the pipeline config they compose to
    experiment_id: str
    run_tags: dict[str, str] = field(default_factory=dict)

    @property
    def horizon_s(self) -> int:
        return int(self.tune["objective"]["horizon_s"])


def split_overrides(overrides: Sequence[str]) -> tuple[str, list[str], list[str]]:
    """(tune group, tune.* overrides, pipeline overrides)."""
    group, tune_ov, base = "default", [], []
    for o in overrides:
        key, _, value = o.lstrip("+~").partition("=")
        if key == "tune":
            group = value
        elif key.startswith("tune."):
            tune_ov.append(o)
        else:
            base.append(o)
    return group, tune_ov, base


def compose(overrides: Sequence[str] = (), values: Mapping[str, Any] | None = None,
            budget: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """conf/ composed with Hydra overrides, then typed values {dotted key: value} set on it
    (each must be a key of the config), then `budget` merged over it (it may add keys)."""
    with initialize_config_dir(config_dir=str(repo_root() / "conf"), version_base="1.3"):
        cfg = hydra_compose(config_name="config", overrides=list(overrides))
    for key, value in (values or {}).items():
        OmegaConf.update(cfg, key, value, merge=False)  # struct mode: an unknown key raises
    if budget:
        with open_dict(cfg):
            cfg.merge_with(budget)
    return as_dict(cfg)  # resolves interpolations after the values are in


def storage_url(url: str) -> str:
    """A journal file (a path, no scheme) relative to the repository root, not the current
    directory; a database URL as it is."""
    return str(repo_root() / url) if "://" not in url else url


def shown_url(url: str) -> str:
    """A database URL without its password, a journal file under the root as a relative path
    (what a committed tuned.yaml or a shared MLflow store should name)."""
    from sqlalchemy.engine import make_url

    if "://" not in url:
        path = Path(url)
        return str(path.relative_to(repo_root())) if path.is_relative_to(repo_root()) else url
    return make_url(url).render_as_string(hide_password=True)


def build_context(settings: Settings) -> Context:
    group, tune_ov, base_ov = split_overrides(settings.overrides)
    composed = compose([f"+tune={group}", *tune_ov, *base_ov])
    tune = composed.pop("tune")
    return Context(
        study=settings.study or str(tune["study"]),
        n_trials=int(settings.n_trials if settings.n_trials is not None else tune["n_trials"]),
        workers=max(1, int(settings.workers or tune["workers"])),
        storage=storage_url(settings.storage or str(tune["storage"])),
        tune=tune, space=parse_space(tune["space"]), base_overrides=base_ov,
        base=compose(base_ov),
        experiment_id=tracking.experiment_id(str(tune["mlflow_experiment"])),
        run_tags=tracking.run_tags("tune"),
    )


def require_inputs() -> None:
    for rel in INPUTS:
        if not resolve(rel).exists():
            raise DataError(resolve(rel), "missing: the tuner trains on the labelled steps and "
                                          "the flight split; run `dvc repro split` first")


def trial_config(ctx: Context, values: Mapping[str, Any]) -> dict[str, Any]:
    """The pipeline config with the trial's values, then the short-trial budget over it."""
    cfg = compose(ctx.base_overrides, values, ctx.tune.get("trial"))
    # Workers share the cores the config grants one training run.
    cfg["train"]["num_threads"] = max(1, int(cfg["train"]["num_threads"]) // ctx.workers)
    # The baseline figure is computed on all validation windows: validate on all of them.
    cfg["train"]["limit_val_batches"] = 1.0
    objective_step(ctx, cfg)  # fails before training when the horizon is not predicted
    return cfg


def objective_step(ctx: Context, cfg: Mapping[str, Any]) -> int:
    """The index, among the predicted future steps, of the objective's horizon."""
    try:
        steps = horizon_steps([ctx.horizon_s], float(cfg["data"]["resample_hz"]),
                              int(cfg["windows"]["hs"]))
    except ValueError as exc:
        raise ValueError(f"tune.objective.horizon_s: {exc}") from exc
    return next(iter(steps.values()))
