"""Prediction regions: a ball of `radius_m` about each predicted point, calibrated by split
conformal prediction per group of what the drone is doing, and adapted online.

The model's spread head gives, per window and future step, a scale `spread` in metres (its
estimate of the mean error). The conformal score of a calibration window is error / spread; its
conformal quantile q at level 1 - alpha makes radius = q * spread a region that holds the true
position with probability at least 1 - alpha for exchangeable windows. A constant spread of 1 is
the plain (unconditional) conformal radius, which is what the baselines get.

Conditional (Mondrian, group-conditional) calibration: each window falls in one `Groups` cell
from what is known at its last input step t: the drone's horizontal speed band and whether the
model expects its state to change within the horizon (its anticipation head's states differ
from its state head's now, `change_score`). The quantile is taken over the calibration windows
of the window's own cell, so the guarantee holds per cell: P(error <= radius | cell) >= level
for windows exchangeable with that cell's calibration windows (Vovk's Mondrian conformal
prediction). A cell with fewer than `MIN_GROUP_WINDOWS` calibration windows uses the marginal
quantile.

Online (`online_step`, `replay_online`; the monitor's `Monitor`): per drone, cell and horizon,
the radius is multiplied by exp(s), and s moves by gamma * (miss - alpha) each time an error is
paired with the radius given h seconds earlier in that cell (miss 1 when the error exceeded
it), and never below 0: a stream's regions widen when its errors outgrow the calibration and
come back to the calibrated radius, never below it. A scale per cell, not one per drone: steady
flight's covered errors would otherwise shrink the radius that a change of state then needs;
the floor at 0 keeps a cell's covered steady errors from doing the same (docs/DESIGN.md,
"Online regions"). This is adaptive conformal inference (Gibbs & Candes 2021) run on the log
radius rather than on the level (online quantile tracking, Angelopoulos, Candes & Tibshirani
2023), so a radius never becomes infinite, projected onto s >= 0. Its guarantee, whatever the
errors: while log(error / calibrated radius) stays at most B, s stays within
[0, B + gamma (d + 1)] for a feedback delay of d steps, and the sum of gamma * (miss - alpha)
is at most the final s (the floor only ever adds), so the miss rate of any drone's stream of T
paired errors in one cell is at most alpha + (B + gamma (d + 1)) / (gamma T). Where the
calibrated radius already covers more than the level, the stream is covered at that rate.

`Regions` holds the quantile for a grid of levels (0.50, 0.51, ..., 0.99), every cell and every
future step, so a checkpoint or an exported model serves any of these levels without the
calibration data.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

LEVELS: tuple[float, ...] = tuple(round(0.50 + 0.01 * i, 2) for i in range(50))
MIN_GROUP_WINDOWS = 200   # a cell with fewer calibration windows falls back to the marginal


def conformal_quantile(scores: np.ndarray, level: float) -> float:
    """The split-conformal quantile: the ceil((n + 1) * level)-th smallest of n scores.

    With n calibration scores exchangeable with a new one, score_new <= this value with
    probability at least `level`. Fewer scores than the level needs give +inf (no finite region
    is guaranteed).
    """
    return float(conformal_quantiles(scores, [level])[0])


def conformal_quantiles(scores: np.ndarray, levels: Sequence[float]) -> np.ndarray:
    """(L,) `conformal_quantile` of the same scores at each of `levels`, sorting them once."""
    s = np.sort(np.asarray(scores, dtype=np.float64).ravel())
    if np.isnan(s).any():
        raise ValueError("conformal scores contain NaN")
    out = np.empty(len(levels))
    for i, level in enumerate(levels):
        if not 0.0 < level < 1.0:
            raise ValueError(f"the region level must lie strictly between 0 and 1, got {level}")
        rank = int(np.ceil((len(s) + 1) * level))
        out[i] = float(s[rank - 1]) if rank <= len(s) else float("inf")
    return out


def change_score(probs: np.ndarray, ahead: np.ndarray) -> np.ndarray:
    """(n,) how much the model expects the drone's states to change within its anticipation
    horizons: the largest |P(state at t + a) - P(state at t)| over states and horizons (0 for a
    model without an anticipation head)."""
    probs, ahead = np.asarray(probs, np.float64), np.asarray(ahead, np.float64)
    if ahead.ndim != 3 or ahead.shape[1] == 0:
        return np.zeros(len(probs))
    return np.abs(ahead - probs[:, None, :]).max(axis=(1, 2))


def horizontal_speed(vel: np.ndarray) -> np.ndarray:
    """(n,) m/s from ENU velocities (n, 3) at t."""
    v = np.asarray(vel, np.float64)
    return np.hypot(v[:, 0], v[:, 1])


@dataclass(frozen=True)
class Groups:
    """The Mondrian cells: horizontal speed bands (edges in m/s) times expected change of state
    (change_score at least `change_cut`)."""

    speed_edges: tuple[float, ...] = (3.0, 9.0)
    change_cut: float = 0.3

    @property
    def n(self) -> int:
        return 2 * (len(self.speed_edges) + 1)

    def of(self, speed: np.ndarray, change: np.ndarray) -> np.ndarray:
        """(n,) each window's cell: 2 * speed band + (expected change)."""
        band = np.searchsorted(np.asarray(self.speed_edges), np.asarray(speed), side="right")
        return (2 * band + (np.asarray(change) >= self.change_cut)).astype(np.int64)

    def names(self) -> list[str]:
        edges = [0.0, *self.speed_edges]
        out = []
        for i, lo in enumerate(edges):
            band = (f"{lo:g}-{edges[i + 1]:g} m/s" if i + 1 < len(edges) else f">= {lo:g} m/s")
            out += [f"{band}, steady", f"{band}, change expected"]
        return out

    def to_dict(self) -> dict[str, Any]:
        return {"speed_edges": list(self.speed_edges), "change_cut": self.change_cut}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Groups:
        return cls(tuple(float(v) for v in d["speed_edges"]), float(d["change_cut"]))


@dataclass(frozen=True)
class Regions:
    """Conformal quantiles of error / spread: `factors[i, k]` for level `levels[i]`, step k
    over all calibration windows (the marginal); `by_cell[i, g, k]` over those of cell g
    (`groups`; None: no cells, the marginal for every window)."""

    levels: tuple[float, ...]
    factors: np.ndarray                  # (L, HS)
    by_cell: np.ndarray | None = None    # (L, G, HS)
    groups: Groups | None = None
    counts: tuple[int, ...] = field(default=())   # calibration windows per cell

    @classmethod
    def calibrate(cls, errors: np.ndarray, spread: np.ndarray,
                  levels: Sequence[float] = LEVELS, cells: np.ndarray | None = None,
                  groups: Groups | None = None) -> Regions:
        """From calibration windows' errors (n, HS) in metres and their spreads (n, HS); with
        `cells` (n,) of `groups`, per cell as well."""
        errors, spread = np.asarray(errors, np.float64), np.asarray(spread, np.float64)
        if errors.shape != spread.shape or errors.ndim != 2:
            raise ValueError(f"errors {errors.shape} and spread {spread.shape} must both be "
                             "(windows, steps)")
        if len(errors) == 0:
            raise ValueError("no calibration windows")
        if (spread <= 0).any() or not np.isfinite(spread).all():
            raise ValueError("the spread must be positive and finite")
        scores = errors / spread

        def quantiles(s: np.ndarray) -> np.ndarray:
            # each step's scores sorted once for all the levels (50 sorts a step otherwise)
            return np.stack([conformal_quantiles(s[:, k], levels) for k in range(s.shape[1])],
                            axis=1)

        marginal = quantiles(scores)
        levels = tuple(float(lv) for lv in levels)
        if groups is None or cells is None:
            return cls(levels, marginal)
        cells = np.asarray(cells)
        counts = tuple(int((cells == g).sum()) for g in range(groups.n))
        by_cell = np.stack([quantiles(scores[cells == g]) if counts[g] >= MIN_GROUP_WINDOWS
                            else marginal for g in range(groups.n)], axis=1)
        return cls(levels, marginal, by_cell, groups, counts)

    def _index(self, level: float) -> int:
        matches = [i for i, lv in enumerate(self.levels) if abs(lv - level) < 1e-9]
        if not matches:
            raise ValueError(f"region level {level} is not calibrated: use one of "
                             f"{self.levels[0]:g}, {self.levels[1]:g}, ..., {self.levels[-1]:g}")
        return matches[0]

    def factor(self, level: float) -> np.ndarray:
        """(HS,) the marginal quantile of error / spread at `level`, one of `levels`."""
        return self.factors[self._index(level)]

    def cell_factors(self, level: float) -> np.ndarray:
        """(G, HS) each cell's quantile at `level` ((1, HS): the marginal, without cells)."""
        i = self._index(level)
        return self.by_cell[i] if self.by_cell is not None else self.factors[i][None, :]

    def cells(self, speed: np.ndarray | None, change: np.ndarray | None) -> np.ndarray:
        """(n,) the cell of each window (all 0 without cells)."""
        if self.groups is None or speed is None or change is None:
            n = 0 if speed is None else len(speed)
            return np.zeros(n, np.int64)
        return self.groups.of(speed, change)

    def radius(self, spread: np.ndarray, level: float, cells: np.ndarray | None = None,
               ) -> np.ndarray:
        """(n, HS) radii in metres for spreads (n, HS) in `cells` (None: the marginal)."""
        if cells is None or self.by_cell is None:
            return np.asarray(spread) * self.factor(level)
        return np.asarray(spread) * self.cell_factors(level)[np.asarray(cells)]

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"levels": list(self.levels),
                               "factors": np.round(self.factors, 6).tolist()}
        if self.by_cell is not None and self.groups is not None:
            out.update(cell_factors=np.round(self.by_cell, 6).tolist(),
                       groups=self.groups.to_dict(), counts=list(self.counts))
        return out

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Regions:
        levels = tuple(float(v) for v in d["levels"])
        marginal = np.asarray(d["factors"], np.float64)
        if "cell_factors" not in d:
            return cls(levels, marginal)
        return cls(levels, marginal, np.asarray(d["cell_factors"], np.float64),
                   Groups.from_dict(d["groups"]), tuple(int(c) for c in d.get("counts", ())))


def unconditional(errors: np.ndarray, levels: Sequence[float] = LEVELS) -> Regions:
    """The plain conformal radius per step (spread 1): the baselines' regions."""
    errors = np.asarray(errors, np.float64)
    return Regions.calibrate(errors, np.ones_like(errors), levels)


# --------------------------------------------------------------------------------------------
# Online: the radius scaled by what the stream's own errors say
# --------------------------------------------------------------------------------------------

def online_step(log_scale: np.ndarray | float, missed: np.ndarray | bool, alpha: float,
                gamma: float, floor: float = 0.0) -> np.ndarray:
    """One update of the log scale for each paired error: max(floor, s + gamma * (miss -
    alpha)); at the default floor 0 a region is never tighter than its calibrated radius
    (-inf: the two-sided rule, for comparison)."""
    return np.maximum(np.asarray(log_scale, np.float64)
                      + gamma * (np.asarray(missed, np.float64) - alpha), floor)


def replay_online(base: np.ndarray, errors: np.ndarray, streams: np.ndarray, ends: np.ndarray,
                  delay: int, alpha: float, gamma: float, cells: np.ndarray | None = None,
                  floor: float = 0.0) -> np.ndarray:
    """(n,) the online radii of windows in stream order, as the monitor gives them.

    `base` (n,) the calibrated radii, `errors` (n,) what they are scored against (NaN: never
    scored, as a target step in a gap), `streams` (n,) a drone (flight) per window, `ends`
    (n,) its grid step and `cells` (n,) its calibration cell (None: one); window i's error is
    known `delay` steps after its end, so the radius of the window ending at e has seen the
    errors of its stream's windows ending at e - delay and before, each moving the scale of its
    own window's cell, never below `floor` (`online_step`). Windows must be in step order per
    stream.
    """
    base, errors = np.asarray(base, np.float64), np.asarray(errors, np.float64)
    streams, ends = np.asarray(streams), np.asarray(ends, np.int64)
    cells = np.zeros(len(base), np.int64) if cells is None else np.asarray(cells, np.int64)
    out = np.empty(len(base))
    scale: dict[tuple[Any, int], float] = {}
    where: dict[tuple[Any, int], int] = {}
    for i in range(len(base)):
        s, e = streams[i].item(), int(ends[i])
        j = where.get((s, e - delay))
        if j is not None and np.isfinite(errors[j]):
            key = (s, int(cells[j]))
            missed = errors[j] > out[j]
            scale[key] = float(online_step(scale.get(key, 0.0), missed, alpha, gamma, floor))
        out[i] = base[i] * np.exp(scale.get((s, int(cells[i])), 0.0))
        where[(s, e)] = i
    return out
