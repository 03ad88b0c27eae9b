"""`mlfst export`: the trained model for other runtimes, with what it needs to run alone.

Whatever the format, the network goes with its metadata (`model_meta`: the scaler, the composed
config, ws / hs / hz / target / threshold, the anticipation horizons and the conformal regions):
a JSON sidecar beside an .onnx file, an extra file inside the MLflow model (`monitor.serving`).
`mlfst monitor` runs from either without the checkpoint.
"""

from __future__ import annotations

import logging
import tempfile
import warnings
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mlfst import STATES, atomic
from mlfst.data.windows import Scaling
from mlfst.model.module import MLFSTModule, load_model
from mlfst.paths import resolve
from mlfst.regions import Regions

log = logging.getLogger(__name__)

META_FILE = "mlfst_model.json"      # the metadata's name inside the served MLflow model
META_FORMAT = "mlfst-model/2"
DEFAULT_REGISTERED_MODEL = "mlfst"
ONNX_OPSET = 17
ONNX_INPUT, ONNX_OUTPUT = "x", "y"


@dataclass(frozen=True)
class ModelMeta:
    """What running the network on new telemetry needs besides its weights."""

    ws: int
    hs: int
    hz: float
    target: str
    threshold: float
    n_features: int
    scaling: Scaling
    config: dict[str, Any]
    anticipate_s: tuple[float, ...] = ()
    regions: Regions | None = None      # None: trained before calibration, no radius
    still: dict[str, Any] | None = None  # windows.still: None, no still-window fallback

    @property
    def output_width(self) -> int:
        """Columns of the exported network's output (`ExportedMLFST`)."""
        n = len(STATES)
        return n + 3 * self.hs + n * len(self.anticipate_s) + self.hs

    @classmethod
    def from_module(cls, module: MLFSTModule) -> ModelMeta:
        hp = module.hparams
        if hp.get("scaling") is None or hp.get("config") is None:
            raise ValueError("the model carries no scaling or config (train it with the "
                             "pipeline, which stores both in the checkpoint)")
        return cls(ws=int(hp.ws), hs=int(hp.hs), hz=float(hp.hz), target=str(hp.target),
                   threshold=float(hp.threshold), n_features=int(hp.n_features),
                   scaling=Scaling.from_dict(hp.scaling), config=_plain(hp.config),
                   anticipate_s=tuple(float(a) for a in hp.get("anticipate_s", ())),
                   regions=module.regions,
                   still=_plain(hp.still) if hp.get("still") else None)

    def to_dict(self) -> dict[str, Any]:
        return {"format": META_FORMAT, "ws": self.ws, "hs": self.hs, "hz": self.hz,
                "target": self.target, "threshold": self.threshold,
                "n_features": self.n_features, "states": list(STATES),
                "scaling": self.scaling.to_dict(), "config": self.config,
                "anticipate_s": list(self.anticipate_s),
                "regions": self.regions.to_dict() if self.regions is not None else None,
                "still": self.still}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> ModelMeta:
        if d.get("format") != META_FORMAT:
            raise ValueError(f"model metadata format {d.get('format')!r}, expected {META_FORMAT}")
        return cls(ws=int(d["ws"]), hs=int(d["hs"]), hz=float(d["hz"]), target=str(d["target"]),
                   threshold=float(d["threshold"]), n_features=int(d["n_features"]),
                   scaling=Scaling.from_dict(d["scaling"]), config=dict(d["config"]),
                   anticipate_s=tuple(float(a) for a in d.get("anticipate_s", ())),
                   regions=Regions.from_dict(d["regions"]) if d.get("regions") else None,
                   still=dict(d["still"]) if d.get("still") else None)


def _plain(obj: Any) -> Any:
    """Config values as JSON types (checkpoints may hold numpy scalars or tuples)."""
    if isinstance(obj, Mapping):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def in_eval_mode(net: torch.nn.Module) -> torch.nn.Module:
    """`net.eval()`, where the module allows it."""
    try:
        return net.eval()
    except NotImplementedError:
        return net  # a torch.export program (MLflow's pt2 format) was traced in eval mode


@contextmanager
def _quiet_root_logger() -> Iterator[None]:
    """onnxruntime's quantiser warns on the root logger about a pre-processing step that only
    matters for convolutional models."""
    root, level = logging.getLogger(), logging.getLogger().level
    root.setLevel(logging.ERROR)
    try:
        yield
    finally:
        root.setLevel(level)


def sidecar_path(onnx_path: str | Path) -> Path:
    """model.onnx -> model.json: the metadata beside an exported file."""
    return Path(onnx_path).with_suffix(".json")


def export_onnx(module: MLFSTModule, out: str | Path, quantize: bool = False) -> tuple[Path, Path]:
    """A trained module as ONNX plus its JSON sidecar (see `export_net_onnx`)."""
    return export_net_onnx(module.exportable(), ModelMeta.from_module(module), out, quantize)


def export_net_onnx(net: torch.nn.Module, meta: ModelMeta, out: str | Path,
                    quantize: bool = False) -> tuple[Path, Path]:
    """The exportable network (`MLFSTModule.exportable()`) as ONNX with a dynamic batch axis,
    and `model_meta` as the JSON sidecar beside it.

    torch 2.13's default (dynamo) exporter needs onnxscript; the TorchScript-based exporter
    (`dynamo=False`) maps nn.LSTM to the ONNX LSTM operator and needs nothing more.
    `quantize` stores the weights as int8 (onnxruntime dynamic quantisation): faster on CPUs with
    VNNI, at an accuracy cost (the sidecar says it is quantised).
    """
    out = Path(out)
    net = in_eval_mode(net)
    example = torch.zeros(2, meta.ws, meta.n_features)

    def write(path: Path) -> None:
        with warnings.catch_warnings():
            # the TorchScript exporter is deprecated and warns about LSTM batch sizes
            warnings.simplefilter("ignore")
            torch.onnx.export(net, (example,), str(path), dynamo=False,
                              input_names=[ONNX_INPUT], output_names=[ONNX_OUTPUT],
                              dynamic_axes={ONNX_INPUT: {0: "batch"}, ONNX_OUTPUT: {0: "batch"}},
                              opset_version=ONNX_OPSET)

    if quantize:
        from onnxruntime.quantization import QuantType, quantize_dynamic

        with tempfile.TemporaryDirectory() as tmp, _quiet_root_logger():
            plain = Path(tmp) / "model.onnx"
            write(plain)
            atomic.write_with(out, lambda p: quantize_dynamic(plain, p,
                                                              weight_type=QuantType.QInt8))
    else:
        atomic.write_with(out, write)
    side = sidecar_path(out)
    atomic.write_json(side, {**meta.to_dict(), "backend": "onnxruntime", "quantized": quantize,
                             "opset": ONNX_OPSET, "input": ONNX_INPUT, "output": ONNX_OUTPUT})
    return out, side


def registered_model_name(module: MLFSTModule) -> str | None:
    """`evaluate.registered_model` of the model's config ("mlfst" when unset, none when empty)."""
    cfg = module.hparams.get("config") or {}
    name = (cfg.get("evaluate") or {}).get("registered_model", DEFAULT_REGISTERED_MODEL)
    return str(name) if name else None


def run_export(model: str | None, fmt: str, out: str | Path, quantize: bool = False,
               ) -> tuple[Path, Path]:
    """`mlfst export`: a checkpoint (default the pipeline's) to `out`."""
    if fmt != "onnx":
        raise ValueError(f"export format must be onnx, got {fmt!r}")
    module = load_model(model or resolve("models/model.ckpt"))
    return export_onnx(module, out, quantize=quantize)
