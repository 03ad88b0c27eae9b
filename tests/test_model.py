"""The MLF-ST networks (the paper's and the default window model), one training step, the
default model's invariance to where and which way a drone flies, and a checkpoint that reloads
to the same model."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import pytorch_lightning as pl
import torch
from pytorch_lightning.callbacks import ModelCheckpoint

from mlfst import STATES
from mlfst import kinematics as kin
from mlfst.config import as_dict, compose_config
from mlfst.data.batches import WindowBatches, batch_loader
from mlfst.data.labels import label_steps
from mlfst.data.prepare import prepare_folder
from mlfst.data.windows import build_windows, fit_scaling, gather_inputs, to_displacement
from mlfst.model.module import MLFSTModule, load_model
from mlfst.model.networks import PaperMLFST, WindowMLFST, build_net
from synthetic import random_world, rotate_world, translate_world, world_arrays

WS, HS, HZ, F = 10, 10, 10.0, 6
TINY = {"lstm1": 16, "lstm2": 8, "head_hidden": 8}  # the paper's network, small
TINY_PAPER = {"arch": "paper", **TINY}
TINY_WINDOW = {"arch": "window", "hidden": 16, "layers": 1, "head_hidden": 8, "state_hidden": 8}


@pytest.fixture(autouse=True)
def _few_threads():
    threads = torch.get_num_threads()
    torch.set_num_threads(2)
    torch.manual_seed(0)
    yield
    torch.set_num_threads(threads)


def tiny_module(**kwargs) -> MLFSTModule:
    args = {"n_features": F, "ws": WS, "hs": HS, "hz": HZ, "net": TINY_WINDOW,
            "target_mean": [0.5] * (3 * HS), "target_scale": [2.0] * (3 * HS), **kwargs}
    return MLFSTModule(**args)


def tiny_batch(n: int = 8, n_ahead: int = 0) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(1)
    return {"x": torch.randn(n, WS, F, generator=g),
            "y_m": torch.randn(n, HS, 3, generator=g),
            "state": (torch.rand(n, len(STATES), generator=g) > 0.5).float(),
            "ahead": (torch.rand(n, n_ahead, len(STATES), generator=g) > 0.5).float()}


def spread_nll(distance: torch.Tensor, spread: torch.Tensor) -> torch.Tensor:
    return (distance / spread + torch.log(spread)).mean()


# The paper's network


def test_time_distributed_head_shapes():
    net = PaperMLFST(F, ws=WS, hs=4, **TINY)
    logits, traj, _, _ = net(torch.randn(3, WS, F))
    assert logits.shape == (3, len(STATES))
    assert traj.shape == (3, 4, 3)


def test_flat_head_shapes_with_horizon_longer_than_window():
    net = PaperMLFST(F, ws=5, hs=12, traj_head="flat", **TINY)
    logits, traj, _, _ = net(torch.randn(3, 5, F))
    assert logits.shape == (3, len(STATES))
    assert traj.shape == (3, 12, 3)


def test_time_distributed_needs_hs_at_most_ws():
    with pytest.raises(ValueError, match="hs <= ws"):
        PaperMLFST(F, ws=5, hs=6, traj_head="time_distributed", **TINY)


def test_unknown_trajectory_head_is_rejected():
    with pytest.raises(ValueError, match="traj_head"):
        PaperMLFST(F, ws=WS, hs=HS, traj_head="attention", **TINY)


def test_time_distributed_head_is_causal_over_the_window():
    # The paper head's defect, documented: each predicted step comes from one trunk step, so
    # changing only the window's last input leaves every prediction but the last alone (with
    # WS = HS, the t+0.1 s prediction never sees the last input step).
    net = PaperMLFST(F, ws=WS, hs=HS, **TINY).eval()
    x = torch.randn(2, WS, F)
    y = x.clone()
    y[:, -1] += 5.0
    a = net(x)[1]
    b = net(y)[1]
    torch.testing.assert_close(a[:, :-1], b[:, :-1])
    assert not torch.allclose(a[:, -1], b[:, -1])


# The default network: the whole window into direct heads


def default_net_cfg() -> dict:
    return dict(as_dict(compose_config(conf_dir=Path(__file__).resolve().parents[1] / "conf"))
                ["model"])


def test_the_default_model_is_the_window_model():
    net = build_net(F, WS, HS, default_net_cfg())
    assert isinstance(net, WindowMLFST)
    paper = as_dict(compose_config(["model=paper"],
                                   conf_dir=Path(__file__).resolve().parents[1] / "conf"))
    assert isinstance(build_net(F, WS, HS, paper["model"]), PaperMLFST)


@pytest.mark.parametrize(("ws", "hs"), [(5, 12), (12, 5), (10, 10)])
def test_window_model_shapes_for_any_window_and_horizon(ws, hs):
    net = build_net(F, ws, hs, TINY_WINDOW)
    logits, traj, _, _ = net(torch.randn(3, ws, F))
    assert logits.shape == (3, len(STATES))
    assert traj.shape == (3, hs, 3)


def test_build_net_refuses_unknown_architectures_and_empty_trunks():
    with pytest.raises(ValueError, match=r"model\.arch"):
        build_net(F, WS, HS, {"arch": "transformer"})
    with pytest.raises(ValueError, match=r"model\.arch"):
        build_net(F, WS, HS, {"hidden": 16})
    with pytest.raises(ValueError, match="layers"):
        build_net(F, WS, HS, {**TINY_WINDOW, "layers": 0})


def test_default_model_sees_the_last_input_step_at_every_horizon():
    # the fix of the paper head's defect: t+0.1 s (and every other step) depends on the window's
    # last input step
    net = build_net(F, WS, HS, default_net_cfg()).eval()
    x = torch.randn(2, WS, F)
    y = x.clone()
    y[:, -1] += 1.0
    with torch.no_grad():
        (sa, a, *_), (sb, b, *_) = net(x), net(y)
    assert (a - b)[:, 0].abs().min() > 1e-5  # every axis of the first future step moves
    assert ((a - b).abs().amax(dim=-1) > 1e-5).all()  # and every future step
    assert not torch.allclose(sa, sb)


WORLD_TRACKS = 12


def world_cfg(cfg, **windows) -> dict:
    cfg["windows"].update(ws=WS, hs=HS, anticipate_s=[HS / HZ], **windows)
    return cfg


def full_path(module: MLFSTModule, scaling, arrays) -> np.ndarray:
    """ENU displacements (n, HS, 3) predicted for the windows of `arrays`: window features,
    scaling, the network, and back from the target space."""
    ends = arrays["ends"]
    x = torch.from_numpy(gather_inputs(arrays, ends, WS, scaling))
    with torch.no_grad():
        traj = module.forecast(x).traj_m
    return to_displacement(traj.numpy().astype(np.float64), arrays, ends, HZ,
                           module.hparams.target, scaling.frame)


def world_module(cfg, world) -> tuple[MLFSTModule, object]:
    """An untrained module of `cfg`'s model, with a scaler fitted on the world's windows."""
    w = cfg["windows"]
    arrays = world_arrays(world, kin.channels_for(w["features"], w["frame"]), WS)
    scaling = fit_scaling(arrays, arrays["ends"], w, HZ)
    torch.manual_seed(0)
    return MLFSTModule.from_config(cfg, scaling).eval(), scaling


def test_default_model_turns_its_prediction_with_the_world(cfg):
    world = random_world(WORLD_TRACKS, WS + HS, seed=11)
    cfg = world_cfg(cfg)
    module, scaling = world_module(cfg, world)
    assert isinstance(module.net, WindowMLFST) and scaling.frame == "heading"
    channels = scaling.channels
    pred = full_path(module, scaling, world_arrays(world, channels, WS))
    assert np.abs(pred).max() > 0.1
    rng = np.random.default_rng(12)
    for theta in (rng.uniform(-np.pi, np.pi, WORLD_TRACKS), np.full(WORLD_TRACKS, np.pi / 2)):
        turned = full_path(module, scaling, world_arrays(rotate_world(world, theta), channels,
                                                         WS))
        np.testing.assert_allclose(turned, kin.rotate_xy(pred, theta), atol=1e-4)
        assert np.abs(turned - pred).max() > 0.1  # the world did turn
    # moving the world changes nothing
    offset = rng.uniform(-3000, 3000, (WORLD_TRACKS, 3))
    moved = full_path(module, scaling, world_arrays(translate_world(world, offset), channels, WS))
    np.testing.assert_allclose(moved, pred, atol=1e-4)


def test_an_enu_model_does_not_turn_with_the_world(cfg):
    # the counterpart, so that the test above can fail: with the paper's ENU features and frame
    # the prediction of a turned world is not the turned prediction
    features = ["rel_e", "rel_n", "rel_u", "ve", "vn", "vu", "wind_angle_sin", "wind_angle_cos",
                "orientation_z", "orientation_w"]
    world = random_world(WORLD_TRACKS, WS + HS, seed=11)
    cfg = world_cfg(cfg, features=features, frame="enu", augment={"mirror": 0.0})
    module, scaling = world_module(cfg, world)
    pred = full_path(module, scaling, world_arrays(world, scaling.channels, WS))
    theta = np.full(WORLD_TRACKS, 0.8)
    turned = full_path(module, scaling, world_arrays(rotate_world(world, theta),
                                                     scaling.channels, WS))
    assert np.abs(turned - kin.rotate_xy(pred, theta)).max() > 1e-2


# The Lightning module

# Calling training_step without a Trainer: Lightning warns that self.log has nowhere to go.
no_trainer = pytest.mark.filterwarnings("ignore:You are trying to `self.log\\(\\)`")


@no_trainer
def test_training_step_returns_the_weighted_euclidean_loss_in_metres():
    module = tiny_module(w_traj=2.0, w_cls=0.5)
    assert module.hparams.traj_loss == "euclidean"
    batch = tiny_batch()
    loss = module.training_step(batch, 0)
    assert loss.ndim == 0
    assert torch.isfinite(loss)
    logits, traj, _, spread = module.net(batch["x"])
    metres = traj * 2.0 + 0.5
    distance = torch.sqrt(((metres - batch["y_m"]) ** 2).sum(dim=-1))
    expected = (2.0 * distance.mean()
                + 0.5 * torch.nn.functional.binary_cross_entropy_with_logits(logits,
                                                                             batch["state"])
                + spread_nll(distance, spread))
    torch.testing.assert_close(loss, expected)


@no_trainer
def test_the_anticipation_and_spread_losses_are_weighted_in():
    module = tiny_module(w_traj=0.0, w_cls=0.0, w_ahead=0.7, w_spread=0.3,
                         anticipate_s=[0.5, 1.0])
    assert module.ahead_steps == [5, 10]
    batch = tiny_batch(n_ahead=2)
    loss = module.training_step(batch, 0)
    _, traj, ahead, spread = module.net(batch["x"])
    assert ahead.shape == (8, 2, len(STATES)) and spread.shape == (8, HS)
    assert (spread > 0).all()
    distance = torch.linalg.vector_norm(traj * 2.0 + 0.5 - batch["y_m"], dim=-1)
    expected = (0.7 * torch.nn.functional.binary_cross_entropy_with_logits(ahead, batch["ahead"])
                + 0.3 * spread_nll(distance, spread))
    torch.testing.assert_close(loss, expected)


def test_the_spread_head_does_not_train_the_trunk():
    module = tiny_module(w_traj=0.0, w_cls=0.0, w_ahead=0.0, w_spread=1.0)
    module.training_step(tiny_batch(), 0)
    module.zero_grad()
    loss = module._losses(tiny_batch())["loss"]
    loss.backward()
    trunk = [p.grad for p in module.net.trunk.parameters()]
    assert all(g is None or torch.count_nonzero(g) == 0 for g in trunk)
    assert any(p.grad is not None and torch.count_nonzero(p.grad) > 0
               for p in module.net.forecast.spread.parameters())


def test_anticipation_beyond_the_predicted_steps_is_refused():
    with pytest.raises(ValueError, match="anticipate_s"):
        tiny_module(anticipate_s=[2.0])


@no_trainer
def test_training_step_with_the_papers_mse_loss():
    module = tiny_module(w_traj=2.0, w_cls=0.5, traj_loss="mse", net=TINY_PAPER)
    batch = tiny_batch()
    loss = module.training_step(batch, 0)
    logits, traj, _, spread = module.net(batch["x"])
    target = (batch["y_m"] - 0.5) / 2.0
    distance = torch.linalg.vector_norm(traj * 2.0 + 0.5 - batch["y_m"], dim=-1)
    expected = (2.0 * torch.nn.functional.mse_loss(traj, target)
                + 0.5 * torch.nn.functional.binary_cross_entropy_with_logits(logits,
                                                                             batch["state"])
                + spread_nll(distance, spread))
    torch.testing.assert_close(loss, expected)


def test_module_refuses_unknown_losses_and_schedules():
    with pytest.raises(ValueError, match="traj_loss"):
        tiny_module(traj_loss="huber2")
    with pytest.raises(ValueError, match="lr_schedule"):
        tiny_module(lr_schedule="cosine")


@no_trainer
@pytest.mark.parametrize(("net", "names"), [
    (TINY_PAPER, ("net.state_head.2.weight", "net.traj_head.1.weight", "net.lstm1.weight_ih_l0")),
    (TINY_WINDOW, ("net.state_head.2.weight", "net.traj_head.2.weight", "net.trunk.1.weight")),
])
def test_training_step_gives_gradients_to_both_heads(net, names):
    module = tiny_module(net=net)
    module.training_step(tiny_batch(), 0).backward()
    for name in names:
        grad = dict(module.named_parameters())[name].grad
        assert grad is not None and torch.isfinite(grad).all() and grad.abs().sum() > 0, name


def test_from_config_builds_the_configured_module(cfg):
    from mlfst.data.windows import Scaling

    features = list(cfg["windows"]["features"])
    hs = int(cfg["windows"]["hs"])
    scaling = Scaling(features, kin.channels_for(features, "heading"), "heading",
                      [0.0] * len(features), [1.0] * len(features), [0.1] * 3 * hs,
                      [2.0] * 3 * hs)
    module = MLFSTModule.from_config(cfg, scaling)
    hp = module.hparams
    assert isinstance(module.net, WindowMLFST)
    assert (hp.n_features, hp.ws, hp.hs, hp.target) == (len(features), cfg["windows"]["ws"], hs,
                                                        cfg["windows"]["target"])
    assert hp.net == cfg["model"] and hp.scaling == scaling.to_dict()
    assert hp.traj_loss == cfg["train"]["traj_loss"] and hp.lr == cfg["train"]["lr"]
    torch.testing.assert_close(module.t_scale, torch.full((hs, 3), 2.0))
    paper = as_dict(compose_config(["model=paper"],
                                   conf_dir=Path(__file__).resolve().parents[1] / "conf"))
    assert isinstance(MLFSTModule.from_config(paper, scaling).net, PaperMLFST)


def test_forecast_undoes_the_target_scaling():
    module = tiny_module().eval()
    x = tiny_batch()["x"]
    f = module.forecast(x)
    prob, metres = f.probs, f.traj_m
    scaled = module.net(x)[1]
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


@pytest.mark.parametrize("net", [TINY_WINDOW, TINY_PAPER], ids=["window", "paper"])
def test_checkpoint_round_trip(cfg, windows, tmp_path: Path, net):
    per_split, scaling = windows
    cfg["windows"].update(ws=WS, hs=HS, anticipate_s=[HS / HZ])
    cfg["model"] = dict(net)
    module = MLFSTModule.from_config(cfg, scaling)
    target = cfg["windows"]["target"]
    train = WindowBatches(per_split["train"], scaling, ws=WS, hs=HS, hz=HZ, target=target,
                          mirror=0.5, ahead_steps=module.ahead_steps)
    val = WindowBatches(per_split["val"], scaling, ws=WS, hs=HS, hz=HZ, target=target,
                        ahead_steps=module.ahead_steps)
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

    assert hp["net"] == net and hp["target"] == target
    reloaded = load_model(path)
    assert type(reloaded.net) is type(module.net)
    assert not reloaded.training
    module.eval()
    x = val[np.arange(min(len(val), 16))]["x"]
    with torch.no_grad():
        before, after = module.forecast(x), reloaded.forecast(x)
    torch.testing.assert_close(before.probs, after.probs, rtol=0, atol=0)
    torch.testing.assert_close(before.traj_m, after.traj_m, rtol=0, atol=0)
    torch.testing.assert_close(reloaded.t_mean.flatten(),
                               torch.tensor(scaling.target_mean, dtype=torch.float32))
