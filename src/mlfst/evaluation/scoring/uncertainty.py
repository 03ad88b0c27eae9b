"""Flight-level bootstrap intervals: resample test flights, never windows.

Neighbouring windows of one flight share all but one step, so windows are far from independent;
the flight is the unit that was sampled (and split). One replicate draws as many flights as
there are, with replacement; a figure is recomputed from the windows of the drawn flights,
each counted as often as its flight was drawn. Every statistic of one `FlightBootstrap` uses
the same replicates, so differences between predictors scored on the same windows are paired.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Interval:
    """An estimate on all flights with its percentile bootstrap interval."""

    estimate: float
    low: float
    high: float

    def to_dict(self) -> dict[str, float]:
        return {"estimate": self.estimate, "low": self.low, "high": self.high}


class FlightBootstrap:
    """Replicate weights (B, F): how often each of the F flights is drawn in each replicate."""

    def __init__(self, flights: np.ndarray, n_boot: int = 1000, seed: int = 0,
                 level: float = 0.95) -> None:
        if n_boot < 1:
            raise ValueError(f"n_boot must be >= 1, got {n_boot}")
        if not 0 < level < 1:
            raise ValueError(f"level must be in (0, 1), got {level}")
        ids, self.codes = np.unique(np.asarray(flights), return_inverse=True)
        if len(ids) == 0:
            raise ValueError("no flight to resample")
        self.n_flights = len(ids)
        self.level = level
        rng = np.random.default_rng(seed)
        draws = rng.integers(0, self.n_flights, size=(n_boot, self.n_flights))
        self.weights = np.stack([np.bincount(d, minlength=self.n_flights) for d in draws]
                                ).astype(np.float64)

    def _per_flight(self, values: np.ndarray) -> np.ndarray:
        """Sum of `values` (n, ...) over each flight's windows: (F, ...)."""
        values = np.asarray(values, dtype=np.float64)
        out = np.zeros((self.n_flights, *values.shape[1:]))
        np.add.at(out, self.codes, values)
        return out

    def interval(self, estimate: float, replicates: np.ndarray) -> Interval:
        tail = (1 - self.level) / 2 * 100
        finite = replicates[np.isfinite(replicates)]
        if len(finite) == 0:
            return Interval(float(estimate), float("nan"), float("nan"))
        low, high = np.percentile(finite, [tail, 100 - tail])
        return Interval(float(estimate), float(low), float(high))

    def mean_replicates(self, values: np.ndarray, where: np.ndarray | None = None) -> np.ndarray:
        """The mean of `values` (n,) or (n, k) in every replicate: (B,) or (B, k); over the
        windows `where` is true only, when given (the flights are resampled all the same)."""
        values = np.asarray(values, dtype=np.float64)
        keep = np.ones(len(self.codes)) if where is None else np.asarray(where, np.float64)
        weighted = values * (keep if values.ndim == 1 else keep[:, None])
        sums = self.weights @ self._per_flight(weighted)
        counts = self.weights @ self._per_flight(keep)
        with np.errstate(invalid="ignore", divide="ignore"):
            return sums / (counts if sums.ndim == 1 else counts[:, None])

    def mean(self, values: np.ndarray, where: np.ndarray | None = None) -> Interval:
        values = np.asarray(values, dtype=np.float64)
        chosen = values if where is None else values[np.asarray(where, bool)]
        estimate = float(chosen.mean()) if len(chosen) else float("nan")
        return self.interval(estimate, self.mean_replicates(values, where))

    def quantile_replicates(self, values: np.ndarray, q: float, chunk: int = 100,
                            band: float = 0.1) -> np.ndarray:
        """The q-quantile (0..1, inverted CDF) of `values` (n,) in every replicate: (B,).

        A replicate's quantile is the first sorted window whose cumulative weight reaches q
        times its total weight. It lies near the pooled quantile, so the cumulative weights are
        summed over the sorted windows within `band` * n of it only (from the weight below
        them); a replicate whose quantile falls outside that band is summed over every window.
        The weights are whole draw counts, so every sum is exact and the band changes nothing.
        """
        values = np.asarray(values, dtype=np.float64)
        order = np.argsort(values, kind="stable")
        sorted_values, sorted_codes = values[order], self.codes[order]
        n, weights = len(values), self.weights
        target = q * (weights @ np.bincount(sorted_codes, minlength=self.n_flights)) - 1e-9
        half = max(int(band * n), 1)
        lo, hi = max(int(q * n) - half, 0), min(int(q * n) + half, n)
        below = weights @ np.bincount(sorted_codes[:lo], minlength=self.n_flights)
        first = np.empty(len(weights), np.int64)
        for a in range(0, len(weights), chunk):   # (chunk, band) window weights at a time
            rows = slice(a, a + chunk)
            cum = below[rows, None] + np.cumsum(weights[rows][:, sorted_codes[lo:hi]], axis=1)
            first[rows] = lo + (cum < target[rows, None]).sum(axis=1)
            outside = ((lo > 0) & (below[rows] >= target[rows])) | (cum[:, -1] < target[rows])
            for i in a + np.flatnonzero(outside):
                first[i] = (np.cumsum(weights[i][sorted_codes]) < target[i]).sum()
        return sorted_values[np.minimum(first, n - 1)]

    def quantile(self, values: np.ndarray, q: float) -> Interval:
        values = np.asarray(values, dtype=np.float64)
        return self.interval(float(np.quantile(values, q, method="inverted_cdf")),
                             self.quantile_replicates(values, q))

    def counts_statistic(self, counts: np.ndarray,
                         statistic: Callable[[np.ndarray], np.ndarray]) -> Interval:
        """A statistic of summed per-window counts (n, ...): e.g. F1 from TP/FP/FN indicators.

        `statistic` maps summed counts of shape (..., K) to the figure; it is applied to the
        sums over all windows (the estimate) and over each replicate's flights.
        """
        per_flight = self._per_flight(counts)
        total = per_flight.sum(axis=0)
        reps = np.tensordot(self.weights, per_flight, axes=(1, 0))
        return self.interval(float(statistic(total[None])[0]), statistic(reps))


def f1_from_counts(counts: np.ndarray) -> np.ndarray:
    """F1 from summed [TP, FP, FN] on the last axis; 0 where there is no TP, FP or FN."""
    tp, fp, fn = counts[..., 0], counts[..., 1], counts[..., 2]
    den = 2 * tp + fp + fn
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, 2 * tp / np.where(den > 0, den, 1), 0.0)


def confusion_indicators(true: np.ndarray, pred: np.ndarray) -> np.ndarray:
    """Per window and class, 0/1 indicators of [TP, FP, FN]: (n, classes, 3)."""
    true, pred = np.asarray(true).astype(bool), np.asarray(pred).astype(bool)
    return np.stack([true & pred, ~true & pred, true & ~pred], axis=-1).astype(np.float64)


def f1_intervals(boot: FlightBootstrap, true: np.ndarray, pred: np.ndarray,
                 names: list[str]) -> dict[str, Interval]:
    """Per-class F1 and macro F1 (the mean over classes) with intervals."""
    ind = confusion_indicators(true, pred)
    out = {name: boot.counts_statistic(ind[:, i], f1_from_counts)
           for i, name in enumerate(names)}
    out["macro"] = boot.counts_statistic(ind, lambda c: f1_from_counts(c).mean(axis=-1))
    return out


def f1_difference(boot: FlightBootstrap, true: np.ndarray, pred_a: np.ndarray,
                  pred_b: np.ndarray, class_index: int | None = None) -> Interval:
    """F1(a) - F1(b) on the same windows, paired: macro F1 when class_index is None."""
    both = np.concatenate([confusion_indicators(true, pred_a),
                           confusion_indicators(true, pred_b)], axis=1)
    k = np.asarray(true).shape[1]

    def diff(c: np.ndarray) -> np.ndarray:
        f1 = f1_from_counts(c)
        a, b = f1[..., :k], f1[..., k:]
        if class_index is None:
            return a.mean(axis=-1) - b.mean(axis=-1)
        return a[..., class_index] - b[..., class_index]

    return boot.counts_statistic(both, diff)
