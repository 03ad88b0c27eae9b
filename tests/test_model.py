"""The MLF-ST network, one training step, and a checkpoint that reloads to the same model."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import pytorch_lightning as pl
import torch
from pytorch_lightning.callbacks import ModelCheckpoint

from mlfst import STATES
from mlfst.data import WindowBatches, batch_loader
from mlfst.labels import label_steps
from mlfst.model import MLFST, MLFSTModule
from mlfst.prepare import prepare_folder
from mlfst.windows import build_windows

WS, HS, HZ, F = 10, 10, 10.0, 6
TINY = {"lstm1": 16, "lstm2": 8, "head_hidden": 8}


@pytest.fixture(autouse=True)
def _few_threads():
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    torch.manual_seed(0)
    yield
    torch.set_num_threads(threads)


def tiny_module(**kwargs) -> MLFSTModule:
    args = {"n_features": F, "ws": WS, "hs": HS, "hz": HZ,
            "target_mean": [0.5] * (3 * HS), "target_scale": [2.0] * (3 * HS), **TINY, **kwargs}
    return MLFSTModule(**args)


def tiny_batch(n: int = 8) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(1)
    return {"x": torch.randn(n, WS, F, generator=g),
            "y_m": torch.randn(n, HS, 3, generator=g),
            "state": (torch.rand(n, len(STATES), generator=g) > 0.5).float()}


# The network


def test_time_distributed_head_shapes():
    net = MLFST(F, ws=WS, hs=4, **TINY)
    logits, traj = net(torch.randn(3, WS, F))
    assert logits.shape == (3, len(STATES))
    assert traj.shape == (3, 4, 3)


def test_flat_head_shapes_with_horizon_longer_than_window():
    net = MLFST(F, ws=5, hs=12, traj_head="flat", **TINY)
    logits, traj = net(torch.randn(3, 5, F))
    assert logits.shape == (3, len(STATES))
    assert traj.shape == (3, 12, 3)


def test_time_distributed_needs_hs_at_most_ws():
    with pytest.raises(ValueError, match="hs <= ws"):
        MLFST(F, ws=5, hs=6, traj_head="time_distributed", **TINY)


def test_unknown_trajectory_head_is_rejected():
    with pytest.raises(ValueError, match="traj_head"):
        MLFST(F, ws=WS, hs=HS, traj_head="attention", **TINY)


def test_time_distributed_head_is_causal_over_the_window():
    # Each predicted step comes from one trunk step: changing only the window's last input
    # leaves the predictions read from the earlier trunk steps alone.
    net = MLFST(F, ws=WS, hs=HS, **TINY).eval()
    x = torch.randn(2, WS, F)
    y = x.clone()
    y[:, -1] += 5.0
    _, a = net(x)
    _, b = net(y)
    torch.testing.assert_close(a[:, :-1], b[:, :-1])
    assert not torch.allclose(a[:, -1], b[:, -1])


# The Lightning module

# Calling training_step without a Trainer: Lightning warns that self.log has nowhere to go.
no_trainer = pytest.mark.filterwarnings("ignore:You are trying to `self.log\\(\\)`")


@no_trainer
def test_training_step_returns_the_weighted_finite_loss():
    module = tiny_module(w_traj=2.0, w_cls=0.5)
    batch = tiny_batch()
    loss = module.training_step(batch, 0)
    assert loss.ndim == 0
    assert torch.isfinite(loss)
    logits, traj = module.net(batch["x"])
    target = (batch["y_m"] - 0.5) / 2.0
    expected = (2.0 * torch.nn.functional.mse_loss(traj, target)
                + 0.5 * torch.nn.functional.binary_cross_entropy_with_logits(logits,
                                                                             batch["state"]))
    torch.testing.assert_close(loss, expected)


@no_trainer
def test_training_step_gives_gradients_to_both_heads():
    module = tiny_module()
    module.training_step(tiny_batch(), 0).backward()
    for name in ("net.state_head.2.weight", "net.traj_head.1.weight", "net.lstm1.weight_ih_l0"):
        grad = dict(module.named_parameters())[name].grad
        assert grad is not None and torch.isfinite(grad).all() and grad.abs().sum() > 0, name


def test_predict_metres_undoes_the_target_scaling():
    module = tiny_module().eval()
    x = tiny_batch()["x"]
    prob, metres = module.predict_metres(x)
    _, scaled = module.net(x)
    torch.testing.assert_close(metres, scaled * 2.0 + 0.5)
    assert ((prob >= 0) & (prob <= 1)).all()


# Fit one epoch, checkpoint, reload


@pytest.fixture
def windows(cfg, synthetic_raw):
    steps, _ = prepare_folder(synthetic_raw, cfg["data"], routes=["R1"], progress=False)
    labelled = label_steps(steps, HZ, cfg["labels"])
    win = {**cfg["windows"], "ws": WS, "hs": HS, "stride_train": 8, "stride_val": 8,
           "stride_test": 8}
    return build_windows(labelled, {"train": [1, 2], "val": [3], "test": [4]}, win, HZ)


def test_checkpoint_round_trip(cfg, windows, tmp_path: Path):
    per_split, scaling = windows
    cfg["windows"].update(ws=WS, hs=HS)
    module = tiny_module(n_features=len(scaling.features), target_mean=scaling.target_mean,
                         target_scale=scaling.target_scale, scaling=scaling.to_dict(),
                         config=cfg)
    train = WindowBatches(per_split["train"], scaling, ws=WS, hs=HS, hz=HZ)
    val = WindowBatches(per_split["val"], scaling, ws=WS, hs=HS, hz=HZ)
    ckpt = ModelCheckpoint(dirpath=tmp_path / "models", filename="tiny")
    trainer = pl.Trainer(max_epochs=1, logger=False, callbacks=[ckpt], accelerator="cpu",
                         enable_checkpointing=True, enable_progress_bar=False,
                         enable_model_summary=False, num_sanity_val_steps=0,
                         limit_train_batches=4, limit_val_batches=2)
    trainer.fit(module, batch_loader(train, 32, shuffle=True, seed=0),
                batch_loader(val, 64, shuffle=False))
    path = Path(ckpt.best_model_path)
    assert path == tmp_path / "models" / "tiny.ckpt" and path.exists()
    assert np.isfinite(float(trainer.callback_metrics["val/loss"]))

    raw = torch.load(path, weights_only=True, map_location="cpu")
    hp = raw["hyper_parameters"]
    assert hp["ws"] == WS and hp["hs"] == HS and hp["scaling"] == scaling.to_dict()
    assert hp["config"]["windows"]["features"] == cfg["windows"]["features"]

    reloaded = MLFSTModule.load_from_checkpoint(path, weights_only=True, map_location="cpu")
    module.eval()
    reloaded.eval()
    x = val[np.arange(min(len(val), 16))]["x"]
    with torch.no_grad():
        before, after = module.predict_metres(x), reloaded.predict_metres(x)
    torch.testing.assert_close(before[0], after[0], rtol=0, atol=0)
    torch.testing.assert_close(before[1], after[1], rtol=0, atol=0)
    torch.testing.assert_close(reloaded.t_mean.flatten(),
                               torch.tensor(scaling.target_mean, dtype=torch.float32))
