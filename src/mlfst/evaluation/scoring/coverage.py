"""Where the regions keep their promise: the window subsets their coverage is reported on, the
online regions replayed over each evaluated flight, and the spread of coverage across flights.

Subsets (beside all windows, airborne and TURN at t, `regions_anticipation.region_subsets`):
airborne windows per horizontal speed band at t (the bands of the model's calibration cells,
`regions.Groups`), transition windows (the multi-hot state at some step within the longest
horizon differs from the state at t) and the steady rest. Each is a conditional coverage: the
share of its windows whose true position lies inside the region.

Online (`model_online`): the model's calibrated radii scaled per flight, cell and horizon by the
rule `mlfst monitor` applies live (`regions.replay_online`): each flight is a drone streamed from
its first window, and a window's error is paired with its radius h steps after its end.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from mlfst.evaluation.scoring import anticipation as ant
from mlfst.evaluation.scoring.regions_anticipation import region_subsets
from mlfst.regions import Groups, replay_online


def speed_band_names(edges: tuple[float, ...]) -> list[str]:
    """Subset names, usable in metric names: airborne_0-3mps, ..., airborne_9mps_up."""
    lows = [0.0, *edges]
    return [f"airborne_{lo:g}-{edges[i]:g}mps" if i < len(edges) else f"airborne_{lo:g}mps_up"
            for i, lo in enumerate(lows)]


def conditional_subsets(labels: np.ndarray, ends: np.ndarray, airborne: np.ndarray,
                        speed: np.ndarray, transition_steps: int,
                        edges: tuple[float, ...] = Groups().speed_edges,
                        ) -> dict[str, np.ndarray]:
    """(n,) masks of the reported subsets: `labels` are a split's step labels, `ends` the
    windows' last input steps, `airborne` and `speed` (horizontal, m/s) at t."""
    ends = np.asarray(ends)
    airborne = np.asarray(airborne, bool)
    out = region_subsets(np.asarray(labels)[ends], airborne)
    band = np.searchsorted(np.asarray(edges), np.asarray(speed), side="right")
    for i, name in enumerate(speed_band_names(edges)):
        out[name] = airborne & (band == i)
    transition = ant.transition_windows(labels, ends, transition_steps)
    out["transition"], out["steady"] = transition, ~transition
    return out


def online_radii(radius: np.ndarray, errors: np.ndarray, flights: np.ndarray, grid: np.ndarray,
                 cells: np.ndarray, steps: Mapping[str, int], level: float, gamma: float,
                 ) -> np.ndarray:
    """(n, HS) the radii with the online scale replayed at each reported horizon's step (the
    other steps as calibrated); `grid` (n,) each window's last input step on its flight's time
    grid (t * hz), so that pairs never span a gap; `cells` (n,) its calibration cell."""
    out = np.array(radius, dtype=np.float64, copy=True)
    for k in steps.values():
        out[:, k] = replay_online(radius[:, k], errors[:, k], flights, grid, k + 1, 1.0 - level,
                                  gamma, cells)
    return out


def per_flight(errors: np.ndarray, radius: np.ndarray, flights: np.ndarray,
               steps: Mapping[str, int], min_windows: int = 100) -> dict[str, dict]:
    """Per horizon, coverage across the flights with at least `min_windows` windows: the worst,
    the 10th percentile, the median, the best, and the worst flight."""
    flights = np.asarray(flights)
    ids, codes, counts = np.unique(flights, return_inverse=True, return_counts=True)
    keep = counts >= min_windows
    out: dict[str, dict] = {}
    for h, k in steps.items():
        covered = (errors[:, k] <= radius[:, k]).astype(np.float64)
        cov = np.bincount(codes, covered, minlength=len(ids)) / counts
        cov, which = cov[keep], ids[keep]
        if not len(cov):
            continue
        out[h] = {"flights": int(len(cov)), "min": float(cov.min()),
                  "p10": float(np.percentile(cov, 10)), "median": float(np.median(cov)),
                  "max": float(cov.max()), "worst_flight": int(which[np.argmin(cov)]),
                  "below_0.85": int((cov < 0.85).sum())}
    return out
