"""The model on a split's windows, in ENU metres: `forecast_windows`; and the conformal
calibration of its regions on the calibration flights: `calibrate_regions`."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from mlfst import STATES, atomic
from mlfst.data.windows import (
    Scaling,
    future_displacement,
    gather_inputs,
    input_index,
    to_displacement,
)
from mlfst.kinematics import with_still_fallback
from mlfst.model.module import MLFSTModule
from mlfst.regions import Groups, Regions, change_score, horizontal_speed

DEFAULT_GROUPS = Groups()


@dataclass(frozen=True)
class WindowForecast:
    """The model's outputs for n windows."""

    probs: np.ndarray        # (n, 5) the states at t
    disp: np.ndarray         # (n, HS, 3) predicted ENU displacements from t, metres
    ahead: np.ndarray        # (n, A, 5) the states at each anticipation horizon
    spread: np.ndarray       # (n, HS) metres
    speed: np.ndarray        # (n,) horizontal speed at t, m/s: with the change, a region's cell

    @property
    def change(self) -> np.ndarray:
        """(n,) `regions.change_score`: how much the model expects the state to change."""
        return change_score(self.probs, self.ahead)

    def cells(self, regions: Regions) -> np.ndarray:
        return regions.cells(self.speed, self.change)

    def radius(self, regions: Regions, level: float) -> np.ndarray:
        """(n, HS) the region's radius in metres at `level`, its cell's."""
        return regions.radius(self.spread, level, self.cells(regions))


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
            probs, ahead = f.probs.numpy(), f.ahead.numpy()
            disp = with_still_fallback(disp, arrays["pos"][input_index(e, hp.ws)],
                                       change_score(probs, ahead), range(1, hp.hs + 1), hp.hz,
                                       hp.get("still"))
            parts.append((probs, disp, ahead,
                          f.spread.numpy().astype(np.float64),
                          horizontal_speed(np.asarray(arrays["vel"][e]))))
    if not parts:
        n_ahead = len(module.ahead_steps)
        return WindowForecast(np.zeros((0, len(STATES))), np.zeros((0, hp.hs, 3)),
                              np.zeros((0, n_ahead, len(STATES))), np.zeros((0, hp.hs)),
                              np.zeros(0))
    return WindowForecast(*(np.concatenate([p[i] for p in parts]) for i in range(5)))


def calibrate_regions(module: MLFSTModule, calib: Mapping[str, np.ndarray],
                      progress: bool = False, groups: Groups | None = DEFAULT_GROUPS) -> Regions:
    """Split-conformal regions from the model's errors on calibration windows (flights that
    neither trained the weights nor chose the checkpoint), per cell of `groups` (None: the
    marginal only)."""
    ends = np.asarray(calib["ends"])
    f = forecast_windows(module, calib, ends, Scaling.from_dict(module.hparams.scaling),
                         progress=progress)
    errors = np.linalg.norm(f.disp - future_displacement(calib, ends, module.hparams.hs),
                            axis=-1)
    cells = groups.of(f.speed, f.change) if groups is not None else None
    return Regions.calibrate(errors, f.spread, cells=cells, groups=groups)


def write_calibrated(checkpoint: Path, regions: Regions, out: Path) -> None:
    """`checkpoint` with `regions` among its hyperparameters, written to `out`."""
    ckpt = torch.load(checkpoint, map_location="cpu", weights_only=True)
    ckpt["hyper_parameters"]["regions"] = regions.to_dict()
    atomic.write_with(out, lambda p: torch.save(ckpt, p))
