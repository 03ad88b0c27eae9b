"""What the calibration flights give the evaluation, fitted once per model and applied to any
evaluated windows: the baselines' conformal regions (constant velocity's, and the model's own
errors without its spread head: what the spread head buys), and the model's anticipation series
that the onset thresholds are chosen on. Owns: `ValidationReference`, `reference_of`,
`onset_column`. The baselines' point predictors are fitted in `suite`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from mlfst.data.windows import Scaling, future_displacement
from mlfst.kinematics import constant_velocity
from mlfst.model.module import MLFSTModule
from mlfst.model.predict import forecast_windows
from mlfst.regions import Regions, unconditional


@dataclass(frozen=True)
class ValidationReference:
    """Fitted on the validation flights, applied to any evaluated windows: the baselines'
    conformal regions, and the series that onset thresholds are chosen on."""

    regions: dict[str, Regions]          # predictor -> its regions (constant radius per step)
    onset_series: tuple[np.ndarray, np.ndarray, np.ndarray] | None   # labels, ends, probs (n, 5)


def validation_reference(module: MLFSTModule, val: Mapping[str, np.ndarray],
                         onset_horizon_s: float | None, progress: bool = False,
                         ) -> ValidationReference:
    """Constant velocity's and the model's plain conformal radii (the latter without its spread:
    what the spread head buys), and the model's anticipation series for the onset thresholds."""
    hp = module.hparams
    ends = np.asarray(val["ends"])
    f = forecast_windows(module, val, ends, Scaling.from_dict(hp.scaling), progress=progress)
    true = future_displacement(val, ends, hp.hs)
    cv = constant_velocity(np.asarray(val["vel"][ends], dtype=np.float64), hp.hs, hp.hz)
    regions = {"constant_velocity": unconditional(np.linalg.norm(cv - true, axis=-1)),
               "model_constant": unconditional(np.linalg.norm(f.disp - true, axis=-1))}
    series = None
    if onset_horizon_s is not None and len(module.ahead_steps):
        j = onset_column(module, onset_horizon_s)
        series = (np.asarray(val["labels"]), ends, f.ahead[:, j])
    return ValidationReference(regions, series)


def onset_column(module: MLFSTModule, horizon_s: float) -> int:
    """Which anticipation horizon the onset alarms read."""
    ahead = [float(a) for a in module.hparams.get("anticipate_s", ())]
    if float(horizon_s) not in ahead:
        raise ValueError(f"evaluate.onsets.horizon_s {horizon_s} is not one of the model's "
                         f"anticipation horizons {ahead} (windows.anticipate_s)")
    return ahead.index(float(horizon_s))


def reference_of(module: MLFSTModule, calib: Mapping[str, np.ndarray], cfg: Mapping[str, Any],
                 ) -> ValidationReference:
    """The baselines' regions and the onset series, from a split's calibration windows."""
    onsets = cfg["evaluate"].get("onsets")
    return validation_reference(module, calib,
                                float(onsets["horizon_s"]) if onsets else None)
