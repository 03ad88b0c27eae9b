"""The Lightning module that trains the MLF-ST networks, and `load_model` for its checkpoints.

Both networks of `mlfst.model.networks` (`paper`, the paper's; `window`, this project's default)
share the module, its losses and its checkpoints.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytorch_lightning as pl
import torch
from sklearn.metrics import f1_score
from torch import nn

from mlfst.kinematics import horizon_steps
from mlfst.model.networks import build_net

TRAJ_LOSSES = ("euclidean", "mse")


class MLFSTModule(pl.LightningModule):
    """Multi-task loss w_traj * trajectory loss + w_cls * BCE, Adam, metrics in metres per epoch.

    The trajectory loss is `euclidean` (the mean distance in metres between predicted and true
    positions: what the evaluation measures) or `mse` (the paper's, on the standardised target).
    Every hyperparameter is a plain value (numbers, strings, lists, dicts), so a checkpoint loads
    with torch.load(weights_only=True) and carries what inference needs: the input and target
    scaling.
    """

    def __init__(self, n_features: int, ws: int, hs: int, hz: float,
                 target_mean: Sequence[float], target_scale: Sequence[float],
                 net: Mapping[str, Any], lr: float = 1e-3, w_traj: float = 1.0,
                 w_cls: float = 1.0, traj_loss: str = "euclidean", lr_schedule: str = "constant",
                 threshold: float = 0.5, target: str = "cv_residual",
                 scaling: dict[str, Any] | None = None,
                 config: dict[str, Any] | None = None) -> None:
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
        self.net = build_net(n_features, ws, hs, net)
        self.register_buffer("t_mean", torch.tensor(target_mean, dtype=torch.float32).view(hs, 3))
        self.register_buffer("t_scale",
                             torch.tensor(target_scale, dtype=torch.float32).view(hs, 3))
        self.bce = nn.BCEWithLogitsLoss()
        self._val: list[tuple[np.ndarray, ...]] = []

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any], scaling: Any) -> MLFSTModule:
        """The module that `cfg` (params.yaml) describes, for inputs scaled by `scaling`."""
        t, w = cfg["train"], cfg["windows"]
        return cls(
            n_features=len(scaling.features), ws=int(w["ws"]), hs=int(w["hs"]),
            hz=float(cfg["data"]["resample_hz"]), target_mean=scaling.target_mean,
            target_scale=scaling.target_scale, net=dict(cfg["model"]), lr=float(t["lr"]),
            w_traj=float(t["w_traj"]), w_cls=float(t["w_cls"]),
            traj_loss=str(t.get("traj_loss", "euclidean")),
            lr_schedule=str(t.get("lr_schedule", "constant")),
            threshold=float(cfg["evaluate"]["threshold"]), target=str(w["target"]),
            scaling=scaling.to_dict(), config=dict(cfg),
        )

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.net(x)

    def predict_metres(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """State probabilities (B, 5) and the trajectory in the target space, metres (B, HS, 3).

        `mlfst.windows.to_displacement` turns the trajectory into ENU displacements from t.
        """
        logits, traj = self.net(x)
        return torch.sigmoid(logits), traj * self.t_scale + self.t_mean

    def _losses(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        logits, traj = self.net(batch["x"])
        traj_m = traj * self.t_scale + self.t_mean
        if self.hparams.traj_loss == "euclidean":
            loss_traj = torch.linalg.vector_norm(traj_m - batch["y_m"], dim=-1).mean()
        else:
            loss_traj = ((traj - (batch["y_m"] - self.t_mean) / self.t_scale) ** 2).mean()
        loss_cls = self.bce(logits, batch["state"])
        loss = self.hparams.w_traj * loss_traj + self.hparams.w_cls * loss_cls
        return {"loss": loss, "loss_traj": loss_traj, "loss_cls": loss_cls, "logits": logits,
                "traj_m": traj_m}

    def training_step(self, batch: dict[str, torch.Tensor], _: int) -> torch.Tensor:
        out = self._losses(batch)
        for k in ("loss", "loss_traj", "loss_cls"):
            self.log(f"train/{k}", out[k], on_step=False, on_epoch=True, prog_bar=k == "loss",
                     batch_size=len(batch["x"]))
        return out["loss"]

    def validation_step(self, batch: dict[str, torch.Tensor], _: int) -> None:
        out = self._losses(batch)
        for k in ("loss", "loss_traj", "loss_cls"):
            self.log(f"val/{k}", out[k], on_step=False, on_epoch=True, prog_bar=k == "loss",
                     batch_size=len(batch["x"]))
        err = torch.linalg.vector_norm(out["traj_m"] - batch["y_m"], dim=-1)
        # float(): under bf16-mixed precision the outputs are bfloat16, which numpy lacks
        self._val.append((err.float().cpu().numpy(),
                          torch.sigmoid(out["logits"]).float().cpu().numpy(),
                          batch["state"].cpu().numpy()))

    def on_validation_epoch_end(self) -> None:
        if not self._val:
            return
        err = np.concatenate([v[0] for v in self._val])
        prob = np.concatenate([v[1] for v in self._val])
        true = np.concatenate([v[2] for v in self._val])
        self._val.clear()
        hz, hs = self.hparams.hz, self.hparams.hs
        self.log("val/ade_m", float(err.mean()))
        whole_seconds = range(1, int(hs / hz) + 1)
        for h, k in horizon_steps(whole_seconds, hz, hs).items():
            self.log(f"val/fde_{h}_m", float(err[:, k].mean()), prog_bar=h == "3s")
        pred = (prob >= self.hparams.threshold).astype(int)
        self.log("val/f1_macro", float(f1_score(true, pred, average="macro", zero_division=0)),
                 prog_bar=True)

    def exportable(self) -> ExportedMLFST:
        return ExportedMLFST(self.net, self.t_mean, self.t_scale).eval()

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

    x (B, WS, F) scaled inputs -> (B, 5 + 3*HS): state probabilities, then the predicted
    trajectory in metres in the target space (`windows.to_displacement` turns it into ENU
    displacements), step by step, x y z.
    """

    def __init__(self, net: nn.Module, t_mean: torch.Tensor, t_scale: torch.Tensor) -> None:
        super().__init__()
        self.net = net
        self.register_buffer("t_mean", t_mean.clone())
        self.register_buffer("t_scale", t_scale.clone())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        logits, traj = self.net(x)
        metres = traj * self.t_scale + self.t_mean
        return torch.cat([torch.sigmoid(logits), metres.flatten(1)], dim=1)


def load_model(path: str | Path) -> MLFSTModule:
    """A trained checkpoint; plain hyperparameters only, so weights_only loading works."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"no model at {path}: run `make repro` (or pass --model)")
    module = MLFSTModule.load_from_checkpoint(path, map_location="cpu", weights_only=True)
    return module.eval()
