"""Configuration: `conf/` composed by Hydra is the single source; DVC stages read params.yaml."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml
from hydra import compose, initialize_config_dir
from omegaconf import DictConfig, OmegaConf

from mlfst.paths import repo_root


def compose_config(overrides: Sequence[str] = (), conf_dir: Path | None = None) -> DictConfig:
    """Compose conf/config.yaml with Hydra overrides (e.g. "experiment=paper", "train.lr=1e-3")."""
    conf_dir = (conf_dir or repo_root() / "conf").resolve()
    with initialize_config_dir(config_dir=str(conf_dir), version_base="1.3"):
        cfg = compose(config_name="config", overrides=list(overrides))
    OmegaConf.resolve(cfg)
    return cfg


def to_params_yaml(cfg: DictConfig) -> str:
    """params.yaml as DVC's Hydra integration writes it (`dvc exp run -S`): OmegaConf's YAML,
    no header, so that a composition by either is the same file. Generated from conf/ by
    `mlfst params` (make params): not to be edited by hand."""
    return OmegaConf.to_yaml(cfg, resolve=True)


def load_params(path: Path | None = None) -> DictConfig:
    """The configuration the DVC stages run with."""
    path = path or repo_root() / "params.yaml"
    if not path.exists():
        raise FileNotFoundError(f"{path} is missing: run `make params` (mlfst params) first")
    return OmegaConf.create(yaml.safe_load(path.read_text()))


def as_dict(cfg: DictConfig) -> dict[str, Any]:
    return OmegaConf.to_container(cfg, resolve=True)  # type: ignore[return-value]


def flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested config as dotted keys, for MLflow params."""
    out: dict[str, Any] = {}
    for key, value in d.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten(value, f"{name}."))
        else:
            out[name] = value
    return out
