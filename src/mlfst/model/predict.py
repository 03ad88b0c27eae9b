"""The model on a split's windows, in ENU metres: `forecast_windows`; and the conformal
calibration of its regions on validation flights: `calibrate_regions`."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from mlfst import STATES, atomic
from mlfst.data.windows import Scaling, future_displacement, gather_inputs, to_displacement
from mlfst.model.module import MLFSTModule
from mlfst.regions import Regions


@dataclass(frozen=True)
class WindowForecast:
    """The model's outputs for n windows."""

    probs: np.ndarray        # (n, 5) the states at t
    disp: np.ndarray         # (n, HS, 3) predicted ENU displacements from t, metres
    ahead: np.ndarray        # (n, A, 5) the states at each anticipation horizon
    spread: np.ndarray       # (n, HS) metres

    def radius(self, regions: Regions, level: float) -> np.ndarray:
        """(n, HS) the region's radius in metres at `level`."""
        return regions.radius(self.spread, level)


def forecast_windows(module: MLFSTModule, arrays: Mapping[str, np.ndarray], ends: np.ndarray,
                     scaling: Scaling, batch_size: int = 2048, progress: bool = True,
                     ) -> WindowForecast:
    """The model on the windows ending at `ends` of a split's step arrays."""
    hp = module.hparams
    ends = np.asarray(ends)
    parts: list[tuple[np.ndarray, ...]] = []
    with torch.no_grad():
        for a in tqdm(range(0, len(ends), batch_size), desc="predict", unit="batch",
                      disable=not progress):
            e = ends[a:a + batch_size]
            f = module.forecast(torch.from_numpy(gather_inputs(arrays, e, hp.ws, scaling)))
            disp = to_displacement(f.traj_m.numpy().astype(np.float64), arrays, e, hp.hz,
                                   hp.target, scaling.frame)
            parts.append((f.probs.numpy(), disp, f.ahead.numpy(),
                          f.spread.numpy().astype(np.float64)))
    if not parts:
        n_ahead = len(module.ahead_steps)
        return WindowForecast(np.zeros((0, len(STATES))), np.zeros((0, hp.hs, 3)),
                              np.zeros((0, n_ahead, len(STATES))), np.zeros((0, hp.hs)))
    return WindowForecast(*(np.concatenate([p[i] for p in parts]) for i in range(4)))


def calibrate_regions(module: MLFSTModule, val: Mapping[str, np.ndarray],
                      progress: bool = False) -> Regions:
    """Split-conformal regions from the model's errors on validation windows (flights that
    neither trained the weights nor chose the test)."""
    ends = np.asarray(val["ends"])
    f = forecast_windows(module, val, ends, Scaling.from_dict(module.hparams.scaling),
                         progress=progress)
    errors = np.linalg.norm(f.disp - future_displacement(val, ends, module.hparams.hs), axis=-1)
    return Regions.calibrate(errors, f.spread)


def write_calibrated(checkpoint: Path, regions: Regions, out: Path) -> None:
    """`checkpoint` with `regions` among its hyperparameters, written to `out`."""
    ckpt = torch.load(checkpoint, map_location="cpu", weights_only=True)
    ckpt["hyper_parameters"]["regions"] = regions.to_dict()
    atomic.write_with(out, lambda p: torch.save(ckpt, p))
