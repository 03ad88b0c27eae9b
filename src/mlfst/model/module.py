"""The Lightning module that trains the MLF-ST networks, and `load_model` for its checkpoints.

Both networks of `mlfst.model.networks` (`paper`, the paper's; `window`, this project's default)
share the module, its losses and its checkpoints.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import pytorch_lightning as pl
import torch
from torch import nn
from torchmetrics import MeanMetric
from torchmetrics.classification import MultilabelF1Score

from mlfst import STATES
from mlfst.kinematics import anticipation_steps, horizon_steps
from mlfst.model.networks import build_net
from mlfst.regions import Regions

TRAJ_LOSSES = ("euclidean", "mse")


class Forecast(NamedTuple):
    """What the model says of a batch of windows, in probabilities and metres."""

    probs: torch.Tensor      # (B, 5) the states at t
    traj_m: torch.Tensor     # (B, HS, 3) the trajectory in the target space
    ahead: torch.Tensor      # (B, A, 5) the states at each anticipation horizon
    spread: torch.Tensor     # (B, HS) metres: the scale of the conformal regions


class MLFSTModule(pl.LightningModule):
    """Multi-task loss w_traj * trajectory loss + w_cls * BCE (states at t) + w_ahead * BCE
    (states `anticipate_s` ahead) + w_spread * the spread's NLL; Adam; metrics in metres.

    The trajectory loss is `euclidean` (the mean distance in metres between predicted and true
    positions: what the evaluation measures) or `mse` (the paper's, on the standardised target).
    Every hyperparameter is a plain value (numbers, strings, lists, dicts), so a checkpoint loads
    with torch.load(weights_only=True) and carries what inference needs: the input and target
    scaling, and the conformal `regions` that the train stage calibrates after fitting.
    """

    def __init__(self, n_features: int, ws: int, hs: int, hz: float,
                 target_mean: Sequence[float], target_scale: Sequence[float],
                 net: Mapping[str, Any], lr: float = 1e-3, w_traj: float = 1.0,
                 w_cls: float = 1.0, traj_loss: str = "euclidean", lr_schedule: str = "constant",
                 threshold: float = 0.5, target: str = "cv_residual",
                 scaling: dict[str, Any] | None = None,
                 config: dict[str, Any] | None = None,
                 anticipate_s: Sequence[float] = (), w_ahead: float = 1.0,
                 w_spread: float = 1.0, regions: dict[str, Any] | None = None,
                 still: dict[str, Any] | None = None) -> None:
        super().__init__()
        if traj_loss not in TRAJ_LOSSES:
            raise ValueError(f"train.traj_loss must be one of {', '.join(TRAJ_LOSSES)}, "
                             f"got {traj_loss!r}")
        if lr_schedule not in ("constant", "one_cycle"):
            raise ValueError("train.lr_schedule must be constant or one_cycle, "
                             f"got {lr_schedule!r}")
        # `scaling` and `config` ride in the checkpoint so it alone can run on new flights;
        # MLflow gets the config as params from the train stage, not these long lists.
        self.save_hyperparameters(logger=False)
        self.ahead_steps = anticipation_steps(anticipate_s, hz, hs)
        self.net = build_net(n_features, ws, hs, net, anticipate=len(self.ahead_steps))
        self.register_buffer("t_mean", torch.tensor(target_mean, dtype=torch.float32).view(hs, 3))
        self.register_buffer("t_scale",
                             torch.tensor(target_scale, dtype=torch.float32).view(hs, 3))
        self.bce = nn.BCEWithLogitsLoss()
        # Epoch figures as torchmetrics: their sums are reduced over DDP ranks, so every rank
        # logs the figures of the whole epoch or validation set (their states are not saved).
        # Not self.log(sync_dist=True) for the losses: over gloo, Lightning averages the
        # windows counted per rank in integers, which truncates the mean's denominator.
        self._horizons = horizon_steps(range(1, int(hs / hz) + 1), hz, hs)
        self.losses = nn.ModuleDict({f"{split}_{k}": MeanMetric() for split in ("train", "val")
                                     for k in self.LOSSES})
        self.val_ade = MeanMetric()
        self.val_fde = nn.ModuleDict({h: MeanMetric() for h in self._horizons})
        self.val_f1 = MultilabelF1Score(num_labels=len(STATES), threshold=threshold,
                                        average="macro", zero_division=0)

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any], scaling: Any) -> MLFSTModule:
        """The module that `cfg` (params.yaml) describes, for inputs scaled by `scaling`."""
        t, w = cfg["train"], cfg["windows"]
        return cls(
            n_features=len(scaling.features), ws=int(w["ws"]), hs=int(w["hs"]),
            hz=float(cfg["data"]["resample_hz"]), target_mean=scaling.target_mean,
            target_scale=scaling.target_scale, net=dict(cfg["model"]), lr=float(t["lr"]),
            w_traj=float(t["w_traj"]), w_cls=float(t["w_cls"]),
            traj_loss=str(t["traj_loss"]),
            lr_schedule=str(t["lr_schedule"]),
            threshold=float(cfg["evaluate"]["threshold"]), target=str(w["target"]),
            scaling=scaling.to_dict(), config=dict(cfg),
            anticipate_s=[float(a) for a in w["anticipate_s"]],
            w_ahead=float(t["w_ahead"]), w_spread=float(t["w_spread"]),
            still=dict(w["still"]) if w.get("still") else None,
        )

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, ...]:
        return self.net(x)

    @property
    def regions(self) -> Regions | None:
        """The conformal regions calibrated on validation flights (None before calibration)."""
        d = self.hparams.get("regions")
        return Regions.from_dict(d) if d else None

    def forecast(self, x: torch.Tensor) -> Forecast:
        """Everything the network predicts for scaled windows x (B, WS, F).

        `mlfst.windows.to_displacement` turns the trajectory into ENU displacements from t.
        """
        logits, traj, ahead, spread = self.net(x)
        return Forecast(torch.sigmoid(logits), traj * self.t_scale + self.t_mean,
                        torch.sigmoid(ahead), spread)

    LOSSES = ("loss", "loss_traj", "loss_cls", "loss_ahead", "loss_spread")

    def _losses(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        logits, traj, ahead, spread = self.net(batch["x"])
        traj_m = traj * self.t_scale + self.t_mean
        err = torch.linalg.vector_norm(traj_m - batch["y_m"], dim=-1)
        if self.hparams.traj_loss == "euclidean":
            loss_traj = err.mean()
        else:
            loss_traj = ((traj - (batch["y_m"] - self.t_mean) / self.t_scale) ** 2).mean()
        loss_cls = self.bce(logits, batch["state"])
        loss_ahead = (self.bce(ahead, batch["ahead"]) if self.ahead_steps
                      else torch.zeros((), device=traj.device))
        # exponential NLL of the error with mean `spread`: minimised by spread = E[error | x]
        loss_spread = (err.detach().float() / spread + torch.log(spread)).mean()
        hp = self.hparams
        loss = (hp.w_traj * loss_traj + hp.w_cls * loss_cls + hp.w_ahead * loss_ahead
                + hp.w_spread * loss_spread)
        return {"loss": loss, "loss_traj": loss_traj, "loss_cls": loss_cls,
                "loss_ahead": loss_ahead, "loss_spread": loss_spread, "logits": logits,
                "traj_m": traj_m, "err": err}

    def _log_losses(self, split: str, out: dict[str, torch.Tensor], windows: int,
                    first: bool) -> None:
        """The epoch's mean losses per window, over every rank's batches. Every batch updates
        the metrics; they are logged on the epoch's `first` batch only, since Lightning computes
        and resets a logged metric object at the epoch's end, whatever batch logged it: a log
        call costs about a millisecond, and five per training batch were a tenth of training."""
        for k in self.LOSSES:
            metric = self.losses[f"{split}_{k}"]
            metric.update(out[k].detach().float(), windows)
            if first:
                self.log(f"{split}/{k}", metric, on_step=False, on_epoch=True,
                         prog_bar=k == "loss")

    def training_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> torch.Tensor:
        out = self._losses(batch)
        self._log_losses("train", out, len(batch["x"]), first=batch_idx == 0)
        return out["loss"]

    def validation_step(self, batch: dict[str, torch.Tensor], batch_idx: int) -> None:
        out = self._losses(batch)
        self._log_losses("val", out, len(batch["x"]), first=batch_idx == 0)
        # float(): under bf16-mixed precision the outputs are bfloat16
        err = out["err"].float()
        self.val_ade.update(err)
        for h, k in self._horizons.items():
            self.val_fde[h].update(err[:, k])
        self.val_f1.update(torch.sigmoid(out["logits"]).float(), batch["state"].int())
        self.log("val/ade_m", self.val_ade, on_step=False, on_epoch=True)
        for h, metric in self.val_fde.items():
            self.log(f"val/fde_{h}_m", metric, on_step=False, on_epoch=True, prog_bar=h == "3s")
        self.log("val/f1_macro", self.val_f1, on_step=False, on_epoch=True, prog_bar=True)

    def exportable(self) -> ExportedMLFST:
        return ExportedMLFST(self.net, self.t_mean, self.t_scale).eval()

    def with_regions(self, regions: Regions) -> MLFSTModule:
        """This module carrying `regions` (saved with its checkpoint's hyperparameters)."""
        self.hparams["regions"] = regions.to_dict()
        return self

    def configure_optimizers(self) -> Any:
        opt = torch.optim.Adam(self.parameters(), lr=self.hparams.lr)
        if self.hparams.lr_schedule == "constant":
            return opt
        # one cycle over the whole run: warm up to 2 x lr, then anneal
        sched = torch.optim.lr_scheduler.OneCycleLR(
            opt, max_lr=2 * self.hparams.lr,
            total_steps=max(1, int(self.trainer.estimated_stepping_batches)))
        return {"optimizer": opt, "lr_scheduler": {"scheduler": sched, "interval": "step"}}


class ExportedMLFST(nn.Module):
    """The network with its target scaling, for MLflow and other runtimes.

    x (B, WS, F) scaled inputs -> (B, 5 + 3*HS + 5*A + HS), in blocks: the state
    probabilities at t; the predicted trajectory in metres in the target space
    (`windows.to_displacement` turns it into ENU displacements), step by step, x y z; the state
    probabilities at each of the A anticipation horizons, horizon by horizon; the spread in
    metres per future step (times `Regions.factor(level)`: the region's radius).
    """

    def __init__(self, net: nn.Module, t_mean: torch.Tensor, t_scale: torch.Tensor) -> None:
        super().__init__()
        self.net = net
        self.register_buffer("t_mean", t_mean.clone())
        self.register_buffer("t_scale", t_scale.clone())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        logits, traj, ahead, spread = self.net(x)
        metres = traj * self.t_scale + self.t_mean
        return torch.cat([torch.sigmoid(logits), metres.flatten(1),
                          torch.sigmoid(ahead).flatten(1), spread], dim=1)


def load_model(path: str | Path) -> MLFSTModule:
    """A trained checkpoint; plain hyperparameters only, so weights_only loading works."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no model at {path}: run `make repro` (or pass --model)")
    module = MLFSTModule.load_from_checkpoint(path, map_location="cpu", weights_only=True)
    return module.eval()
