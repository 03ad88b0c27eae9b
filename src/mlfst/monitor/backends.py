"""The monitor's model backends: a network that maps scaled windows to state probabilities and
trajectories, on torch (fp32 or bf16) or onnxruntime, loaded from the pipeline's checkpoint, an
exported .onnx with its JSON sidecar, or an MLflow model (`load_predictor`)."""

from __future__ import annotations

import itertools
import json
import re
import tempfile
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mlfst.model.export import ModelMeta, in_eval_mode, sidecar_path


@dataclass(frozen=True)
class Predictor:
    """A network mapping scaled windows (B, WS, F) float32 to (B, 5 + 3*HS), with its metadata."""

    run: Callable[[np.ndarray], np.ndarray]
    meta: ModelMeta
    backend: str
    source: str
    # what a thread other than the loading one calls before it runs the network: torch's
    # thread count is per OS thread (a new one would use every core, not `--threads`)
    enter_thread: Callable[[], None] = lambda: None
    # a real network (a pure function of its input rows): the monitor may run a push's
    # windows in chunks on a worker thread (`backends.ForwardPipe`), after checking it gives the
    # same bits
    chunkable: bool = False


def torch_predictor(net: Any, meta: ModelMeta, source: str, threads: int | None = None,
                    bf16: bool = False) -> Predictor:
    """The network on torch; `bf16` runs it under bfloat16 autocast (AMX / AVX-512 BF16 CPUs
    run the LSTMs 2-3x faster; probabilities move by up to ~0.01, positions by centimetres)."""
    import torch

    if threads:
        torch.set_num_threads(threads)
    net = in_eval_mode(net)

    def run(x: np.ndarray) -> np.ndarray:
        with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            return net(torch.from_numpy(x)).float().numpy()

    def enter_thread() -> None:
        if threads:
            torch.set_num_threads(threads)

    return Predictor(run, meta, "torch-bf16" if bf16 else "torch", source, enter_thread,
                     chunkable=True)


def onnx_predictor(path: str | Path, threads: int | None = None,
                   meta: ModelMeta | None = None) -> Predictor:
    """An .onnx file run by onnxruntime; the metadata from its JSON sidecar unless given."""
    import onnxruntime as ort

    path = Path(path)
    if meta is None:
        side = sidecar_path(path)
        if not side.exists():
            raise FileNotFoundError(f"{side} is missing: export with `mlfst export --format onnx`"
                                    ", which writes the model and its metadata side by side")
        meta = ModelMeta.from_dict(json.loads(side.read_text()))
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads or 0
    opts.inter_op_num_threads = 1
    session = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
    name = session.get_inputs()[0].name

    def run(x: np.ndarray) -> np.ndarray:
        return session.run(None, {name: x})[0]

    return Predictor(run, meta, "onnxruntime", str(path), chunkable=True)


@contextmanager
def _mlflow_store(uri: str | None) -> Iterator[None]:
    """The project's MLflow store (MLFLOW_TRACKING_URI / MLFLOW_REGISTRY_URI, else mlflow.db), or
    `uri` for both, for tracking and registry; restored afterwards."""
    import mlflow

    from mlfst import tracking

    before = mlflow.get_tracking_uri(), mlflow.get_registry_uri()
    tracking.set_uris(uri or tracking.tracking_uri(), uri or tracking.registry_uri())
    try:
        yield
    finally:
        tracking.set_uris(*before)


def mlflow_uri(source: str) -> str | None:
    """models:/NAME/VERSION and runs:/ID/model as given; a bare run id as runs:/ID/model."""
    if source.startswith(("models:/", "runs:/")):
        return source
    if re.fullmatch(r"[0-9a-f]{32}", source) and not Path(source).exists():
        return f"runs:/{source}/model"
    return None


def load_mlflow_model(uri: str, tracking_uri: str | None = None) -> tuple[Any, ModelMeta]:
    """The network and metadata of a served model (`serving.MonitorModel`) in MLflow."""
    import mlflow

    with _mlflow_store(tracking_uri):
        model = mlflow.pyfunc.load_model(uri)
    try:
        served = model.unwrap_python_model()
    except mlflow.exceptions.MlflowException:
        served = None
    # what a served model carries once loaded (not an isinstance check: serving imports this
    # module, and importing it back would make a circle)
    if not (isinstance(getattr(served, "meta", None), ModelMeta) and hasattr(served, "net")):
        raise ValueError(f"{uri} is not an mlfst monitor model: log it with the evaluate stage "
                         "of this version (monitor.serving.log_model)")
    return served.net, served.meta


def load_predictor(source: str | None = None, backend: str = "auto", threads: int | None = None,
                   tracking_uri: str | None = None, bf16: bool = False) -> Predictor:
    """The model from the pipeline (default), a checkpoint, an .onnx, or MLflow.

    backend "auto" runs .onnx files with onnxruntime and the rest with torch; "onnxruntime"
    with a torch source exports it to a temporary ONNX file first. `bf16`: torch only.
    """
    if bf16 and (backend == "onnxruntime" or (source or "").endswith(".onnx")):
        raise ValueError("bf16 is for the torch backend; onnxruntime runs fp32 or int8 models "
                         "(`mlfst export --quantize`)")
    from mlfst.paths import resolve

    if backend not in ("auto", "torch", "onnxruntime"):
        raise ValueError(f"backend must be auto, torch or onnxruntime, got {backend!r}")
    source = source or str(resolve("models/model.ckpt"))
    if source.endswith(".onnx"):
        if backend == "torch":
            raise ValueError("an .onnx model runs on the onnxruntime backend only")
        return onnx_predictor(source, threads)
    uri = mlflow_uri(source)
    if uri is not None:
        if backend == "onnxruntime":
            # MLflow holds a torch.export program, which only the dynamo exporter (onnxscript)
            # turns into ONNX
            raise ValueError("an MLflow model runs on the torch backend; for onnxruntime, "
                             "`mlfst export --format onnx --model CHECKPOINT` and monitor the "
                             ".onnx")
        net, meta = load_mlflow_model(uri, tracking_uri)
    else:
        from mlfst.model.module import load_model

        module = load_model(source)
        net, meta = module.exportable(), ModelMeta.from_module(module)
    if backend != "onnxruntime":
        return torch_predictor(net, meta, source, threads, bf16)
    from mlfst.model.export import export_net_onnx

    with tempfile.TemporaryDirectory() as tmp:
        path, _ = export_net_onnx(net, meta, Path(tmp) / "model.onnx")
        predictor = onnx_predictor(path, threads, meta)
    return Predictor(predictor.run, meta, predictor.backend, source, predictor.enter_thread,
                     predictor.chunkable)


# The pipelined push (`ForwardPipe`).
#
# One push's forward pass overlapped with the monitor's own work, on a second thread.
#
# A push of many windows (a fleet's tick) is cut into chunks of `CHUNK` windows (`chunks`). Every
# chunk's inputs are handed to one worker thread as soon as they are built; it runs the network on
# them in turn (torch and onnxruntime release the GIL while they compute, so it runs on the other
# core) while the monitor's thread builds the next chunk's inputs and turns the finished chunks
# into records and JSON lines, in order. Nothing waits for a later push: a push's lines are all
# made before it returns, so a live stream gets no added latency. The worker runs the network at
# the predictor's own thread count (`Predictor.enter_thread`, `--threads`).
#
# `mlfst monitor` and `mlfst live` run it (`stream.open_monitor`); a bare `Monitor` (the served
# model, tests) only when asked (`chunk`). It needs the second core: with both taken by other
# processes it costs a few ms of CPU a tick for nothing (BENCHMARKS.md, "Live monitor").
#
# Byte for byte: a window's outputs must not depend on the chunk it is run in. Math libraries
# make no such promise in general (a row's sums may be blocked differently at another batch
# size), but MKL's on x86 gives it for chunks that start at a multiple of 32 rows. That is not
# assumed: the first push big enough to be cut checks it (`same_in_chunks`: random windows, whole
# against in chunks through the worker, bit for bit, at that push's size and two others), and a
# monitor whose network fails the check runs every push whole, as before.

CHUNK = 256   # windows per forward pass: a multiple of 32, and 4 chunks a 1000-drone tick


def chunks(n: int, size: int = CHUNK) -> list[tuple[int, int]]:
    """(start, end) of the chunks of n windows: each starts at a multiple of `size`, the last
    takes the rest (so none is under half a chunk unless n is)."""
    k = max(1, round(n / size))
    return list(itertools.pairwise([*(i * size for i in range(k)), n]))


class ForwardPipe:
    """The worker thread that runs a monitor's network on chunks, made at its first use."""

    def __init__(self, predictor: Predictor, size: int | None = CHUNK) -> None:
        self.predictor, self.size = predictor, size or CHUNK
        self._pool: ThreadPoolExecutor | None = None
        # None: not checked yet; off (size None) and test networks (`Predictor.chunkable`
        # False) run every push whole
        self._same: bool | None = None if size and predictor.chunkable else False

    def cuts(self, n: int) -> list[tuple[int, int]] | None:
        """The chunks to run n windows in, or None to run them whole."""
        parts = chunks(n, self.size)
        if len(parts) < 2:
            return None
        if self._same is None:
            self._same = same_in_chunks(self, n)
        return parts if self._same else None

    def submit(self, x: np.ndarray) -> Future[np.ndarray]:
        """The network's outputs for x, computed on the worker thread (in submission order)."""
        if self._pool is None:
            self._pool = ThreadPoolExecutor(1, thread_name_prefix="mlfst-forward",
                                            initializer=self.predictor.enter_thread)
        return self._pool.submit(self.predictor.run, x)


def same_in_chunks(pipe: ForwardPipe, n: int, seed: int = 0) -> bool:
    """Whether the network gives every window the same outputs, bit for bit, run whole on this
    thread and in the pipe's chunks on the worker, for random windows at n and two other batch
    sizes."""
    meta, size = pipe.predictor.meta, pipe.size
    rng = np.random.default_rng(seed)
    for n_windows in sorted({n, 2 * size - size // 2, 5 * size - size // 2 - 1}):
        x = rng.standard_normal((n_windows, meta.ws, meta.n_features)).astype(np.float32)
        whole = np.asarray(pipe.predictor.run(x))
        parts = [pipe.submit(x[a:b]) for a, b in chunks(n_windows, size)]
        if not np.array_equal(np.concatenate([np.asarray(f.result()) for f in parts]), whole):
            return False
    return True
