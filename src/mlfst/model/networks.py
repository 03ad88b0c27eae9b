"""The MLF-ST networks: two architectures behind one constructor, `build_net`.

- `paper` (`model=paper`): the paper's architecture kept exact (section III), with its
  time-distributed trajectory head;
- `mlfst` (the default): this project's variant, a shared trunk over the whole window into two
  direct heads, so that every future step is decoded from every input step.

Both carry the same two forecast heads on their trunk's last output (`ForecastHeads`): the
anticipation head (the states `anticipate` horizons ahead) and the spread head (how far off the
trajectory tends to be, per future step, for the conformal regions of `mlfst.regions`).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch
from torch import nn

from mlfst import STATES

# The networks' outputs: state logits (B, 5), the scaled trajectory (B, HS, 3), anticipation
# logits (B, A, 5) and the spread in metres (B, HS).
Outputs = tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]


class ForecastHeads(nn.Module):
    """Anticipation logits (B, A, 5) and the spread (B, HS) from trunk features (B, D).

    The spread head reads the features detached: it learns the trajectory head's typical error
    without pulling the trunk towards it. Its output is softplus + 1 mm, positive.
    """

    def __init__(self, width: int, hs: int, anticipate: int, hidden: int = 64,
                 n_states: int = len(STATES)) -> None:
        super().__init__()
        self.anticipate, self.n_states = anticipate, n_states
        self.ahead = nn.Sequential(nn.Linear(width, hidden), nn.ReLU(),
                                   nn.Linear(hidden, max(anticipate, 1) * n_states))
        self.spread = nn.Sequential(nn.Linear(width, hidden), nn.ReLU(), nn.Linear(hidden, hs))

    def forward(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        ahead = self.ahead(z)[:, :self.anticipate * self.n_states]
        spread = nn.functional.softplus(self.spread(z.detach())) + 1e-3
        return ahead.unflatten(1, (self.anticipate, self.n_states)), spread


class PaperMLFST(nn.Module):
    """The paper's network: LSTM(256) -> ReLU -> LSTM(128) -> ReLU over the window, two heads.

    State head: BatchNorm -> Linear(64) (no activation) -> Linear(5), logits (sigmoid outside).
    Trajectory head, `time_distributed` (the paper's): Linear(64) -> Linear(3) applied to each of
    the trunk's last HS outputs. The trunk is a one-way LSTM, so future step k is decoded from
    the trunk's state after input step WS - HS + k: with WS = HS the 1-s forecast has not seen
    the last 2 s of the window. `flat`: Linear(64) -> Linear(3*HS) on the last output.
    """

    def __init__(self, n_features: int, ws: int, hs: int, n_states: int = len(STATES),
                 lstm1: int = 256, lstm2: int = 128, head_hidden: int = 64,
                 traj_head: str = "time_distributed", dropout: float = 0.0,
                 anticipate: int = 0) -> None:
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
        self.forecast = ForecastHeads(lstm2, hs, anticipate, head_hidden, n_states)

    def forward(self, x: torch.Tensor) -> Outputs:
        """x (B, WS, F) -> `Outputs`; the paper's two heads are unchanged."""
        h, _ = self.lstm1(x)
        h, _ = self.lstm2(torch.relu(h))
        h = self.drop(torch.relu(h))
        state_logits = self.state_head(h[:, -1])
        if self.traj_head_kind == "time_distributed":
            traj = self.traj_head(h[:, -self.hs:])
        else:
            traj = self.traj_head(h[:, -1]).view(-1, self.hs, 3)
        return state_logits, traj, *self.forecast(h[:, -1])


class WindowMLFST(nn.Module):
    """This project's MLF-ST: one shared trunk over the whole window, two direct heads.

    Trunk: the window (WS steps x F features) flattened -> `layers` x (Linear(hidden) -> ReLU).
    State head: Linear(state_hidden) -> ReLU -> Linear(5), logits. Trajectory head:
    Linear(head_hidden) -> ReLU -> Linear(3*HS), every future step at once from the trunk's
    output, which has seen every input step (any WS, HS). On a CPU it trains over ten times
    faster than the paper's stacked LSTMs, at better accuracy (docs/DESIGN.md).
    """

    def __init__(self, n_features: int, ws: int, hs: int, n_states: int = len(STATES),
                 hidden: int = 512, layers: int = 2, head_hidden: int = 256,
                 state_hidden: int = 64, dropout: float = 0.0, anticipate: int = 0) -> None:
        super().__init__()
        if layers < 1:
            raise ValueError(f"model.layers must be at least 1, got {layers}")
        self.ws, self.hs = ws, hs
        trunk: list[nn.Module] = [nn.Flatten()]
        width = ws * n_features
        for _ in range(layers):
            trunk += [nn.Linear(width, hidden), nn.ReLU(), nn.Dropout(dropout)]
            width = hidden
        self.trunk = nn.Sequential(*trunk)
        self.state_head = nn.Sequential(nn.Linear(hidden, state_hidden), nn.ReLU(),
                                        nn.Linear(state_hidden, n_states))
        self.traj_head = nn.Sequential(nn.Linear(hidden, head_hidden), nn.ReLU(),
                                       nn.Linear(head_hidden, 3 * hs))
        self.forecast = ForecastHeads(hidden, hs, anticipate, state_hidden, n_states)

    def forward(self, x: torch.Tensor) -> Outputs:
        """x (B, WS, F) -> `Outputs`."""
        z = self.trunk(x)
        return self.state_head(z), self.traj_head(z).view(-1, self.hs, 3), *self.forecast(z)


ARCHITECTURES: dict[str, type[nn.Module]] = {"paper": PaperMLFST, "window": WindowMLFST}


def build_net(n_features: int, ws: int, hs: int, net: Mapping[str, Any],
              anticipate: int = 0) -> nn.Module:
    """The network `net["arch"]` with the rest of `net` (the `model` config) as its arguments,
    anticipating the states at `anticipate` horizons."""
    args = dict(net)
    arch = args.pop("arch", None)
    if arch not in ARCHITECTURES:
        raise ValueError(f"model.arch must be one of {', '.join(ARCHITECTURES)}, got {arch!r}")
    return ARCHITECTURES[arch](n_features, ws, hs, len(STATES), anticipate=anticipate, **args)
