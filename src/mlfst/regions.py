"""Prediction regions: a ball of `radius_m` about each predicted point, calibrated by split
conformal prediction.

The model's spread head gives, per window and future step, a scale `spread` in metres (its
estimate of the mean error). The conformal score of a calibration window is error / spread; its
conformal quantile q at level 1 - alpha makes radius = q * spread a region that holds the true
position with probability at least 1 - alpha for exchangeable windows. A constant spread of 1 is
the plain (unconditional) conformal radius, which is what the baselines get.

`Regions` holds the quantile for a grid of levels (0.50, 0.51, ..., 0.99) and every future step,
so a checkpoint or an exported model serves any of these levels without the calibration data.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

LEVELS: tuple[float, ...] = tuple(round(0.50 + 0.01 * i, 2) for i in range(50))


def conformal_quantile(scores: np.ndarray, level: float) -> float:
    """The split-conformal quantile: the ceil((n + 1) * level)-th smallest of n scores.

    With n calibration scores exchangeable with a new one, score_new <= this value with
    probability at least `level`. Fewer scores than the level needs give +inf (no finite region
    is guaranteed).
    """
    s = np.sort(np.asarray(scores, dtype=np.float64).ravel())
    if not 0.0 < level < 1.0:
        raise ValueError(f"the region level must lie strictly between 0 and 1, got {level}")
    if np.isnan(s).any():
        raise ValueError("conformal scores contain NaN")
    rank = int(np.ceil((len(s) + 1) * level))
    return float(s[rank - 1]) if rank <= len(s) else float("inf")


@dataclass(frozen=True)
class Regions:
    """Conformal quantiles of error / spread: `factors[i, k]` for level `levels[i]`, step k."""

    levels: tuple[float, ...]
    factors: np.ndarray          # (L, HS)

    @classmethod
    def calibrate(cls, errors: np.ndarray, spread: np.ndarray,
                  levels: Sequence[float] = LEVELS) -> Regions:
        """From calibration windows' errors (n, HS) in metres and their spreads (n, HS)."""
        errors, spread = np.asarray(errors, np.float64), np.asarray(spread, np.float64)
        if errors.shape != spread.shape or errors.ndim != 2:
            raise ValueError(f"errors {errors.shape} and spread {spread.shape} must both be "
                             "(windows, steps)")
        if len(errors) == 0:
            raise ValueError("no calibration windows")
        if (spread <= 0).any() or not np.isfinite(spread).all():
            raise ValueError("the spread must be positive and finite")
        scores = errors / spread
        factors = np.array([[conformal_quantile(scores[:, k], lv) for k in range(scores.shape[1])]
                            for lv in levels])
        return cls(tuple(float(lv) for lv in levels), factors)

    def factor(self, level: float) -> np.ndarray:
        """(HS,) the quantile of error / spread at `level`, one of `levels`."""
        matches = [i for i, lv in enumerate(self.levels) if abs(lv - level) < 1e-9]
        if not matches:
            raise ValueError(f"region level {level} is not calibrated: use one of "
                             f"{self.levels[0]:g}, {self.levels[1]:g}, ..., {self.levels[-1]:g}")
        return self.factors[matches[0]]

    def radius(self, spread: np.ndarray, level: float) -> np.ndarray:
        """(..., HS) radii in metres for spreads (..., HS)."""
        return np.asarray(spread) * self.factor(level)

    def to_dict(self) -> dict[str, Any]:
        return {"levels": list(self.levels), "factors": np.round(self.factors, 6).tolist()}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Regions:
        return cls(tuple(float(v) for v in d["levels"]), np.asarray(d["factors"], np.float64))


def unconditional(errors: np.ndarray, levels: Sequence[float] = LEVELS) -> Regions:
    """The plain conformal radius per step (spread 1): the baselines' regions."""
    errors = np.asarray(errors, np.float64)
    return Regions.calibrate(errors, np.ones_like(errors), levels)
