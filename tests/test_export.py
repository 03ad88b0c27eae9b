"""`mlfst export --format onnx` and the MLflow model: the monitor runs from either alone, and
onnxruntime agrees with torch within 1e-4 on the same windows."""

from __future__ import annotations

import json
from pathlib import Path

import mlflow
import numpy as np
import pytest
import torch
from mlflow.tracking import MlflowClient

from mlfst.cli import main
from mlfst.model.export import (
    META_FORMAT,
    export_onnx,
    registered_model_name,
    sidecar_path,
)
from mlfst.model.module import load_model
from mlfst.monitor.backends import load_predictor
from mlfst.monitor.fleet import Monitor
from mlfst.monitor.serving import log_model
from test_monitor import flight_csv, replay


@pytest.fixture(scope="module")
def onnx_path(ckpt: Path, tmp_path_factory) -> Path:
    path, _ = export_onnx(load_model(ckpt), tmp_path_factory.mktemp("onnx") / "model.onnx")
    return path


def windows(n: int, ws: int, f: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).standard_normal((n, ws, f)).astype(np.float32)


def test_export_writes_onnx_and_its_sidecar(onnx_path: Path, ckpt: Path):
    side = json.loads(sidecar_path(onnx_path).read_text())
    module = load_model(ckpt)
    assert side["format"] == META_FORMAT and side["backend"] == "onnxruntime"
    assert side["ws"] == module.hparams.ws and side["hs"] == module.hparams.hs
    assert side["scaling"] == module.hparams.scaling
    assert side["config"]["data"]["max_gap_s"] == module.hparams.config["data"]["max_gap_s"]


def test_onnxruntime_agrees_with_torch_on_the_same_windows(onnx_path: Path, ckpt: Path):
    torch_p = load_predictor(str(ckpt), threads=1)
    onnx_p = load_predictor(str(onnx_path), threads=1)
    assert (torch_p.backend, onnx_p.backend) == ("torch", "onnxruntime")
    meta = torch_p.meta
    for n in (1, 7, 300):  # the batch axis is dynamic
        x = windows(n, meta.ws, meta.n_features, seed=n)
        np.testing.assert_allclose(onnx_p.run(x), torch_p.run(x), rtol=0, atol=1e-4)


def test_monitor_gives_the_same_records_on_both_backends(onnx_path: Path, ckpt: Path,
                                                         tmp_path: Path):
    text = flight_csv(tmp_path / "1.csv", seed=31).read_text()
    a, _ = replay(Monitor(load_predictor(str(ckpt), threads=1)), text)
    b, _ = replay(Monitor(load_predictor(str(onnx_path), threads=1)), text)
    assert [r["t"] for r in a] == [r["t"] for r in b]
    pa = np.array([list(r["states"].values()) for r in a])
    pb = np.array([list(r["states"].values()) for r in b])
    np.testing.assert_allclose(pa, pb, atol=2e-4)  # the records round to 1e-4
    ea = np.array([[[p["lat"], p["lon"], p["alt"]] for p in r["pred"]] for r in a])
    eb = np.array([[[p["lat"], p["lon"], p["alt"]] for p in r["pred"]] for r in b])
    np.testing.assert_allclose(ea, eb, atol=2e-3)  # degrees to 1e-8, metres to 1e-3
    # a checkpoint on the onnxruntime backend is exported on the fly
    c, _ = replay(Monitor(load_predictor(str(ckpt), backend="onnxruntime", threads=1)), text)
    assert [list(r["states"].values()) for r in c] == [list(r["states"].values()) for r in b]


def test_quantised_export_runs_and_stays_close(ckpt: Path, tmp_path: Path):
    path, side = export_onnx(load_model(ckpt), tmp_path / "q.onnx", quantize=True)
    assert json.loads(side.read_text())["quantized"] is True
    q, full = load_predictor(str(path), threads=1), load_predictor(str(ckpt), threads=1)
    x = windows(64, q.meta.ws, q.meta.n_features)
    np.testing.assert_allclose(q.run(x)[:, :5], full.run(x)[:, :5], atol=0.05)


def test_bf16_torch_stays_close_to_fp32(ckpt: Path):
    bf16, full = (load_predictor(str(ckpt), threads=1, bf16=b) for b in (True, False))
    assert bf16.backend == "torch-bf16"
    x = windows(64, full.meta.ws, full.meta.n_features)
    np.testing.assert_allclose(bf16.run(x)[:, :5], full.run(x)[:, :5], atol=0.05)
    with pytest.raises(ValueError, match="torch backend"):
        load_predictor(str(ckpt), backend="onnxruntime", bf16=True)


def test_onnx_without_sidecar_says_how_to_make_one(onnx_path: Path, tmp_path: Path):
    lone = tmp_path / "lone.onnx"
    lone.write_bytes(onnx_path.read_bytes())
    with pytest.raises(FileNotFoundError, match="mlfst export"):
        load_predictor(str(lone))


def test_cli_export(ckpt: Path, tmp_path: Path, capsys):
    out = tmp_path / "exp" / "m.onnx"
    assert main(["export", "--format", "onnx", "--model", str(ckpt), "--out", str(out)]) == 0
    assert out.exists() and sidecar_path(out).exists()
    assert "wrote" in capsys.readouterr().out


# MLflow: the evaluate stage's logged model (the served monitor), by registered name and by run id


@pytest.fixture
def store(tmp_path: Path):
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    before = mlflow.get_tracking_uri()
    mlflow.set_tracking_uri(uri)
    exp = MlflowClient(uri).create_experiment("t", artifact_location=(tmp_path / "art").as_uri())
    yield uri, exp
    mlflow.set_tracking_uri(before)


@pytest.mark.slow
def test_registered_model_and_run_id_load_for_the_monitor(ckpt: Path, store):
    uri, exp = store
    module = load_model(ckpt)
    assert registered_model_name(module) == "mlfst"
    x = windows(8, module.hparams.ws, module.hparams.n_features)
    with mlflow.start_run(experiment_id=exp) as run:
        log_model(module, x, "mlfst")
    with torch.no_grad():
        want = module.exportable()(torch.from_numpy(x)).numpy()
    for source in ("models:/mlfst/1", run.info.run_id, f"runs:/{run.info.run_id}/model"):
        p = load_predictor(source, tracking_uri=uri, threads=1)
        assert p.meta.ws == module.hparams.ws and p.meta.scaling.to_dict() == \
            module.hparams.scaling
        np.testing.assert_allclose(p.run(x), want, atol=1e-6)
    # the monitor's batches vary in size: the logged program's batch axis is dynamic
    x3 = windows(3, module.hparams.ws, module.hparams.n_features, seed=3)
    with torch.no_grad():
        np.testing.assert_allclose(p.run(x3), module.exportable()(torch.from_numpy(x3)).numpy(),
                                   atol=1e-6)
    with pytest.raises(ValueError, match="mlfst export"):
        load_predictor("models:/mlfst/1", backend="onnxruntime", tracking_uri=uri)


def test_registered_name_follows_the_config(ckpt: Path):
    module = load_model(ckpt)
    module.hparams.config["evaluate"]["registered_model"] = "fleet"
    assert registered_model_name(module) == "fleet"
    module.hparams.config["evaluate"]["registered_model"] = ""
    assert registered_model_name(module) is None
