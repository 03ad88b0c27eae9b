"""The MLF-ST network (paper, section III) and the Lightning module that trains it."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pytorch_lightning as pl
import torch
from sklearn.metrics import f1_score
from torch import nn

from mlfst import STATES


class MLFST(nn.Module):
    """Shared trunk LSTM(256) -> ReLU -> LSTM(128) -> ReLU over the window, two heads.

    State head: BatchNorm -> Linear(64) (no activation) -> Linear(5), logits (sigmoid outside).
    Trajectory head, `time_distributed` (the paper's): Linear(64) -> Linear(3) applied to each of
    the trunk's last HS outputs; `flat`: Linear(64) -> Linear(3*HS) on the last output, for HS > WS.
    """

    def __init__(self, n_features: int, ws: int, hs: int, n_states: int = len(STATES),
                 lstm1: int = 256, lstm2: int = 128, head_hidden: int = 64,
                 traj_head: str = "time_distributed", dropout: float = 0.0) -> None:
        super().__init__()
        if traj_head == "time_distributed" and hs > ws:
            raise ValueError(f"traj_head=time_distributed needs hs <= ws (got hs={hs}, ws={ws}); "
                             "use model.traj_head=flat")
        if traj_head not in ("time_distributed", "flat"):
            raise ValueError(f"model.traj_head must be time_distributed or flat, got {traj_head}")
        self.ws, self.hs, self.traj_head_kind = ws, hs, traj_head
        self.lstm1 = nn.LSTM(n_features, lstm1, batch_first=True)
        self.lstm2 = nn.LSTM(lstm1, lstm2, batch_first=True)
        self.drop = nn.Dropout(dropout)
        self.state_head = nn.Sequential(
            nn.BatchNorm1d(lstm2), nn.Linear(lstm2, head_hidden), nn.Linear(head_hidden, n_states)
        )
        out = 3 if traj_head == "time_distributed" else 3 * hs
        self.traj_head = nn.Sequential(nn.Linear(lstm2, head_hidden), nn.Linear(head_hidden, out))

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """x (B, WS, F) -> state logits (B, 5), scaled trajectory (B, HS, 3)."""
        h, _ = self.lstm1(x)
        h, _ = self.lstm2(torch.relu(h))
        h = self.drop(torch.relu(h))
        state_logits = self.state_head(h[:, -1])
        if self.traj_head_kind == "time_distributed":
            traj = self.traj_head(h[:, -self.hs:])
        else:
            traj = self.traj_head(h[:, -1]).view(-1, self.hs, 3)
        return state_logits, traj


class MLFSTModule(pl.LightningModule):
    """Multi-task loss w_traj * MSE + w_cls * BCE, Adam, metrics in metres per epoch.

    Every hyperparameter is a plain value (numbers, strings, lists), so a checkpoint loads with
    torch.load(weights_only=True) and carries what inference needs: the target scaling.
    """

    def __init__(self, n_features: int, ws: int, hs: int, hz: float,
                 target_mean: Sequence[float], target_scale: Sequence[float],
                 lstm1: int = 256, lstm2: int = 128, head_hidden: int = 64,
                 traj_head: str = "time_distributed", dropout: float = 0.0,
                 lr: float = 1e-3, w_traj: float = 1.0, w_cls: float = 1.0,
                 threshold: float = 0.5, target: str = "displacement",
                 scaling: dict[str, Any] | None = None,
                 config: dict[str, Any] | None = None) -> None:
        super().__init__()
        # `scaling` and `config` ride in the checkpoint so it alone can run on new flights;
        # MLflow gets the config as params from the train stage, not these long lists.
        self.save_hyperparameters(logger=False)
        self.net = MLFST(n_features, ws, hs, len(STATES), lstm1, lstm2, head_hidden, traj_head,
                         dropout)
        self.register_buffer("t_mean", torch.tensor(target_mean, dtype=torch.float32).view(hs, 3))
        self.register_buffer("t_scale", torch.tensor(target_scale, dtype=torch.float32).view(hs,
                                                                                             3))
        self.mse, self.bce = nn.MSELoss(), nn.BCEWithLogitsLoss()
        self._val: list[tuple[np.ndarray, ...]] = []

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.net(x)

    def predict_metres(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """State probabilities (B, 5) and the trajectory in the target space, metres (B, HS, 3).

        `mlfst.windows.to_displacement` turns the trajectory into displacements from t.
        """
        logits, traj = self.net(x)
        return torch.sigmoid(logits), traj * self.t_scale + self.t_mean

    def _losses(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        logits, traj = self.net(batch["x"])
        target = (batch["y_m"] - self.t_mean) / self.t_scale
        loss_traj = self.mse(traj, target)
        loss_cls = self.bce(logits, batch["state"])
        loss = self.hparams.w_traj * loss_traj + self.hparams.w_cls * loss_cls
        return {"loss": loss, "loss_traj": loss_traj, "loss_cls": loss_cls, "logits": logits,
                "traj_m": traj * self.t_scale + self.t_mean}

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
        self._val.append((err.cpu().numpy(), torch.sigmoid(out["logits"]).cpu().numpy(),
                          batch["state"].cpu().numpy()))

    def on_validation_epoch_end(self) -> None:
        if not self._val:
            return
        err = np.concatenate([v[0] for v in self._val])
        prob = np.concatenate([v[1] for v in self._val])
        true = np.concatenate([v[2] for v in self._val])
        self._val.clear()
        hz = self.hparams.hz
        self.log("val/ade_m", float(err.mean()))
        for s in range(1, int(self.hparams.hs / hz) + 1):
            self.log(f"val/fde_{s}s_m", float(err[:, int(round(s * hz)) - 1].mean()),
                     prog_bar=s == 3)
        pred = (prob >= self.hparams.threshold).astype(int)
        self.log("val/f1_macro", float(f1_score(true, pred, average="macro", zero_division=0)),
                 prog_bar=True)

    def exportable(self) -> ExportedMLFST:
        return ExportedMLFST(self.net, self.t_mean, self.t_scale).eval()

    def configure_optimizers(self) -> torch.optim.Optimizer:
        return torch.optim.Adam(self.parameters(), lr=self.hparams.lr)


class ExportedMLFST(nn.Module):
    """The network with its target scaling, for MLflow and other runtimes.

    x (B, WS, F) scaled inputs -> (B, 5 + 3*HS): state probabilities, then the predicted
    displacements in metres (or ENU positions for target=absolute), step by step, x y z.
    """

    def __init__(self, net: MLFST, t_mean: torch.Tensor, t_scale: torch.Tensor) -> None:
        super().__init__()
        self.net = net
        self.register_buffer("t_mean", t_mean.clone())
        self.register_buffer("t_scale", t_scale.clone())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        logits, traj = self.net(x)
        metres = traj * self.t_scale + self.t_mean
        return torch.cat([torch.sigmoid(logits), metres.flatten(1)], dim=1)
