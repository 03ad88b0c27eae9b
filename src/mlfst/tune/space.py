"""The search space of conf/tune (`tune.space`), parsed once into `SearchParam`s.

Each entry is one Optuna parameter. It sets either one config value (`key: windows.ws`) or the
balance of two (`ratio: [train.w_traj, train.w_cls]`: the sampled value is their ratio, and
their sum stays the base config's, so only the balance changes). A `null` entry is left out.
Pure: no I/O, no config composition.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import optuna

KINDS = ("float", "int", "categorical")
FIELDS = {"key", "ratio", "type", "low", "high", "log", "step", "choices"}
# When the trial's window is shorter than its horizon, the paper's head (which needs hs <= ws)
# becomes the flat head.
PAPER_HEAD, FLAT_HEAD = "time_distributed", "flat"


def get_key(cfg: Mapping[str, Any], dotted: str) -> Any:
    node: Any = cfg
    for part in dotted.split("."):
        node = node[part]
    return node


@dataclass(frozen=True)
class SearchParam:
    """One parameter: its Optuna distribution and the config key(s) it sets."""

    name: str
    keys: tuple[str, ...]          # (key,), or (numerator, denominator) of a ratio
    kind: str
    low: float | None = None
    high: float | None = None
    log: bool = False
    step: int = 1
    choices: tuple[Any, ...] = ()

    @property
    def is_ratio(self) -> bool:
        return len(self.keys) == 2

    @classmethod
    def from_spec(cls, name: str, spec: Mapping[str, Any]) -> SearchParam:
        where = f"tune.space.{name}"
        unknown = sorted(set(spec) - FIELDS)
        if unknown:
            raise ValueError(f"{where}: unknown field(s) {', '.join(unknown)}; "
                             f"expected {', '.join(sorted(FIELDS))}")
        if ("key" in spec) == ("ratio" in spec):
            raise ValueError(f"{where}: give either key (one config value) or ratio "
                             "([numerator, denominator])")
        keys = (str(spec["key"]),) if "key" in spec else tuple(str(k) for k in spec["ratio"])
        if len(keys) not in (1, 2):
            raise ValueError(f"{where}.ratio: two config keys, got {list(keys)}")
        kind = spec.get("type")
        if kind not in KINDS:
            raise ValueError(f"{where}.type must be one of {', '.join(KINDS)}, got {kind}")
        if kind == "categorical":
            return cls(name, keys, kind, choices=tuple(spec["choices"]))
        return cls(name, keys, kind, low=float(spec["low"]), high=float(spec["high"]),
                   log=bool(spec.get("log", False)), step=int(spec.get("step", 1)))

    def sample(self, trial: optuna.Trial) -> Any:
        if self.kind == "float":
            return trial.suggest_float(self.name, self.low, self.high, log=self.log)
        if self.kind == "int":
            return trial.suggest_int(self.name, int(self.low), int(self.high), step=self.step,
                                     log=self.log)
        return trial.suggest_categorical(self.name, list(self.choices))

    def contains(self, value: Any) -> bool:
        if self.kind == "categorical":
            return value in self.choices
        return self.low <= float(value) <= self.high

    def base_value(self, base: Mapping[str, Any]) -> Any:
        """The base config's value of this parameter."""
        if self.is_ratio:
            num, den = self.keys
            return float(get_key(base, num)) / float(get_key(base, den))
        return get_key(base, self.keys[0])

    def config_values(self, value: Any, base: Mapping[str, Any]) -> dict[str, Any]:
        """{dotted key: value} that this parameter's value sets."""
        if not self.is_ratio:
            return {self.keys[0]: value}
        num, den = self.keys
        total = float(get_key(base, num)) + float(get_key(base, den))
        return {num: total * value / (1 + value), den: total / (1 + value)}


def parse_space(space: Mapping[str, Any]) -> list[SearchParam]:
    return [SearchParam.from_spec(name, spec) for name, spec in space.items() if spec]


def config_values(params: Sequence[SearchParam], chosen: Mapping[str, Any],
                  base: Mapping[str, Any]) -> dict[str, Any]:
    """{dotted key: value} a trial sets, from its parameter values {name: value}."""
    values: dict[str, Any] = {}
    for p in params:
        if p.name in chosen:
            values.update(p.config_values(chosen[p.name], base))
    ws = int(values.get("windows.ws", base["windows"]["ws"]))
    hs = int(values.get("windows.hs", base["windows"]["hs"]))
    head = values.get("model.traj_head", base["model"].get("traj_head"))
    if ws < hs and head == PAPER_HEAD:
        values["model.traj_head"] = FLAT_HEAD
    return values


def suggest(trial: optuna.Trial, params: Sequence[SearchParam], base: Mapping[str, Any],
            ) -> dict[str, Any]:
    """The trial's config values {dotted key: value}, sampled from the search space."""
    return config_values(params, {p.name: p.sample(trial) for p in params}, base)


def baseline_point(params: Sequence[SearchParam], base: Mapping[str, Any],
                   ) -> dict[str, Any] | None:
    """The base config as a point of the search space; None when it lies outside the space."""
    point = {p.name: p.base_value(base) for p in params}
    return point if all(p.contains(point[p.name]) for p in params) else None
