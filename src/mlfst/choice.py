"""Which model reads a set of flights: the default, or the portable one when a log lacks what the
default reads.

The default model reads the battery's change and the anemometer's wind; an autopilot log often
has neither (no battery monitor, no anemometer: its reader fills zeros and says so). Zeros there
are not what the default learnt, so when no `--model` is given and a flight lacks a channel the
default model's inputs need, `evaluate --flights`, `monitor` and `live` take the portable model
(position, velocity, attitude, body rates and accelerations only: the portable-train stage's,
or `experiment=portable`) from PORTABLE_MODEL, and say so once. An explicit `--model` is always
used, with a warning naming what it reads that the flights lack. Without a portable model the
default is used, with that warning and how to train one.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path

from mlfst.paths import resolve

log = logging.getLogger(__name__)

DEFAULT_MODEL = "models/model.ckpt"
PORTABLE_MODEL = "models_portable/model.ckpt"   # the portable-train stage's
# channel group (as the log readers name it) -> the model features that read it
FEATURE_GROUPS: dict[str, frozenset[str]] = {
    "battery": frozenset({"battery_current_rel", "battery_voltage_rel", "battery_current",
                          "battery_voltage"}),
    "wind": frozenset({"wind_x", "wind_y", "wind_speed"}),
}


def portable_features(features: Sequence[str]) -> list[str]:
    """The features without those that read the battery or the wind: what the portable model
    reads (the portable-train stage, `experiment=portable`)."""
    drop = frozenset().union(*FEATURE_GROUPS.values())
    return [f for f in features if f not in drop]


def needs(features: Sequence[str]) -> set[str]:
    """The channel groups a model's features read."""
    return {g for g, names in FEATURE_GROUPS.items() if names & set(features)}


def model_features(path: str | Path) -> list[str]:
    """A checkpoint's input features, without building the model."""
    import torch

    ckpt = torch.load(str(path), map_location="cpu", weights_only=True)
    return list(ckpt["hyper_parameters"]["config"]["windows"]["features"])


def lacking(missing: Mapping[str, Iterable[str]], features: Sequence[str]) -> dict[str, list[str]]:
    """file -> the channel groups it lacks that the features read."""
    want = needs(features)
    out = {f: sorted(want & set(groups)) for f, groups in missing.items()}
    return {f: g for f, g in out.items() if g}


def choose_model(model: str | None, missing: Mapping[str, Iterable[str]],
                 say: logging.Logger | None = None) -> str | None:
    """The model to use for flights whose missing channel groups are `missing` (file -> groups):
    `model` when given, else the default, or PORTABLE_MODEL when a flight lacks what the
    default reads (module docstring). None means the default of the caller."""
    say = say or log
    lacks = {f: sorted(g) for f, g in missing.items() if g}
    if not lacks:
        return model
    path = model or str(resolve(DEFAULT_MODEL))
    checkpoint = Path(path).is_file() and path.endswith(".ckpt")
    # the default configuration reads battery and wind when its checkpoint is not there to ask
    features = model_features(path) if checkpoint else sorted(
        f for names in FEATURE_GROUPS.values() for f in names)
    short = lacking(lacks, features)
    if not short or (model is not None and not checkpoint):
        return model   # a run id, an .onnx, a registry URI: the caller's to load
    files = ", ".join(f"{Path(f).name} ({', '.join(g)})" for f, g in list(short.items())[:3])
    more = f" and {len(short) - 3} more" if len(short) > 3 else ""
    portable = resolve(PORTABLE_MODEL) if model is None else None
    if portable is not None and portable.is_file() and not lacking(lacks,
                                                                    model_features(portable)):
        say.warning("flight(s) without a channel the default model reads: %s%s; using the "
                    "portable model %s (no battery, no wind inputs; --model picks another)",
                    files, more, PORTABLE_MODEL)
        return str(portable)
    hint = "" if model is not None else (f"; no portable model at {PORTABLE_MODEL} (`dvc "
                                         "repro portable-train` trains one)")
    say.warning("flight(s) without a channel %s reads: %s%s; it reads them as 0, which it never "
                "saw in training, so its figures may be off%s", Path(path).name, files, more,
                hint)
    return model
