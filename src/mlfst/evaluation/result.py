"""What an evaluation is: the contract between the scoring and the report.
`protocols.score.evaluate_windows` makes one, `report` reads it, the stages pass it on.

Its own module, importing nothing of the project, so that every folder of the evaluation can
take an `Evaluation` without importing another's code. One `Evaluation` is one set of windows;
the generalisation protocols' summaries travel beside it (`report.files.write_outputs`), not in
it.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Any

import numpy as np


@dataclass(frozen=True)
class WindowArrays:
    """Per evaluated window (n of them, HS predicted steps), what the figures are drawn from."""

    true: np.ndarray          # (n, HS, 3) flown displacement from t, metres
    airborne: np.ndarray      # (n,) bool, airborne at t
    prob: np.ndarray          # (n, 5) the model's state probabilities
    labels: np.ndarray        # (n, 5) the states on at t
    flights: np.ndarray       # (n,) each window's flight
    ends: np.ndarray          # (n,) each window's last step t, an index into `pos`
    pos: np.ndarray           # (steps, 3) the ENU position of every step of the flights
    predictions: dict[str, np.ndarray]   # predictor -> (n, HS, 3) predicted displacement, m
    errors_3d: dict[str, np.ndarray]     # predictor -> (n, HS) 3-D error, m


# Not figures: what they were computed from. Everything else goes to results.json.
_NOT_JSON = frozenset({"horizon_steps", "per_window"})


@dataclass(frozen=True)
class Evaluation:
    """The model and the baselines on one set of windows: every figure, and the per-window
    arrays behind them. The figures are declared in results.json's order."""

    horizon_steps: dict[str, int]   # reported horizon ("3s") -> index of its predicted step
    per_window: WindowArrays
    windows: int
    flights: int
    threshold: float
    trajectory: dict[str, Any]       # predictor -> all / airborne -> error kind -> horizon
    best_baseline: dict[str, str]    # horizon -> the baseline with the lowest mean 3-D error
    states: dict[str, Any]           # the model's state metrics
    state_baselines: dict[str, Any]  # state baseline -> its state metrics
    intervals: dict[str, Any]        # flight-bootstrap intervals: trajectory and states
    breakdowns: dict[str, Any]       # predictor -> window group -> member -> errors
    baselines_fitted: dict[str, Any]  # what fitting chose (empty without a fitted suite)
    # the regions (scoring.regions_anticipation.region_summary); None for an uncalibrated model
    regions: dict[str, Any] | None = None
    # state anticipation and onsets (regions_anticipation.anticipation_summary, onset_summary)
    anticipation: dict[str, Any] | None = None

    @property
    def horizons(self) -> list[str]:
        """The reported horizons, shortest first ("1s", "2s", "3s")."""
        return list(self.horizon_steps)

    @property
    def trajectory_intervals(self) -> dict[str, Any]:
        """Per predictor and horizon the mean / p90 / p95 intervals ("predictors"), and the
        model minus each baseline ("model_minus", "model_minus_airborne")."""
        return self.intervals["trajectory"]

    @property
    def state_intervals(self) -> dict[str, Any]:
        """Per state predictor its F1 intervals ("predictors"), and the model minus each
        baseline ("model_minus")."""
        return self.intervals["states"]

    def to_json(self) -> dict[str, Any]:
        """The figures, JSON-ready, as results.json holds them (after its flat headline)."""
        out = {f.name: getattr(self, f.name) for f in fields(self) if f.name not in _NOT_JSON}
        for optional in ("regions", "anticipation"):
            if out[optional] is None:
                del out[optional]
        return out
