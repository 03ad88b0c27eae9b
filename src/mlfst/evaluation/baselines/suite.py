"""Every baseline of the evaluation, fitted on the training flights and applied to any windows.

The cores are the pure functions of `predictors`; this module gathers what they need from a
split's step arrays (positions, velocities, the scaled model inputs, yaw, airborne) so that
each baseline sees exactly the model's input window, and holds what was fitted.

Trajectory: hold last position; constant velocity (the measured ENU velocity at t); constant
velocity from a finite difference over the last second; constant acceleration (a quadratic fit
over 2 s); a constant-velocity Kalman filter with its noise ratio tuned on training windows;
ridge regression on the window (alpha chosen on validation windows); k-nearest neighbours on the
window's heading-frame motion (k chosen on validation); gradient-boosted trees on window
summaries (the constant-velocity residual at the horizons, a non-neural peer of the model).
States: the labelling rule applied causally to the window; a random forest on window summaries.

Where the model's inputs have a mirror image (`kinematics.mirror_features`: heading-frame
features) and `evaluate.baselines.mirror` is on, every learned baseline is fitted on its
training windows and their mirror images, as the model is trained on mirrored windows: a
baseline that loses on a mirrored flight should lose for what it is, not for its training data.
Anticipation (the states windows.anticipate_s after t): persistence (the label at t held), the
causal rule at t held, and a random forest on window summaries trained for the future labels.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from sklearn.ensemble import HistGradientBoostingRegressor, RandomForestClassifier
from sklearn.linear_model import Ridge
from sklearn.pipeline import Pipeline

from mlfst import kinematics as kin
from mlfst.data.windows import (
    Scaling,
    future_displacement,
    future_targets,
    gather_inputs,
    input_index,
    raw_inputs,
    scale_inputs,
)
from mlfst.evaluation.baselines import predictors as bl
from mlfst.evaluation.scoring import anticipation as ant

log = logging.getLogger(__name__)

# Display names, in the order of the report's tables.
TRAJECTORY_BASELINES = {
    "hold": "hold last position",
    "constant_velocity": "constant velocity",
    "finite_difference": "finite-difference velocity (1 s)",
    "constant_acceleration": "constant acceleration (2 s fit)",
    "kalman": "Kalman filter (constant velocity)",
    "ridge": "ridge on the window",
    "knn": "k nearest neighbours (heading frame)",
    "boosting": "gradient-boosted trees on window summaries",
}
STATE_BASELINES = {
    "causal_rule": "labelling rule on the window",
    "forest": "random forest on window features",
}


@dataclass(frozen=True)
class WindowInputs:
    """What the baselines read of the windows ending at `ends` (inputs only, never the future)."""

    past_pos: np.ndarray     # (n, WS, 3) ENU metres
    past_vel: np.ndarray     # (n, WS, 3) ENU m/s
    past_yaw: np.ndarray     # (n, WS) radians, unwrapped
    x: np.ndarray            # (n, WS, F) the model's scaled inputs
    past_airborne: np.ndarray     # (n, WS) bool

    @classmethod
    def of(cls, arrays: Mapping[str, np.ndarray], ends: np.ndarray, ws: int,
           scaling: Scaling) -> WindowInputs:
        idx = input_index(np.asarray(ends), ws)
        return cls(
            past_pos=np.asarray(arrays["pos"][idx], dtype=np.float64),
            past_vel=np.asarray(arrays["vel"][idx], dtype=np.float64),
            past_yaw=np.asarray(arrays["yaw"][idx], dtype=np.float64),
            x=gather_inputs(arrays, np.asarray(ends), ws, scaling),
            past_airborne=np.asarray(arrays["airborne"][idx], dtype=bool),
        )


def _sample(ends: np.ndarray, cap: int | None, seed: int) -> np.ndarray:
    ends = np.asarray(ends)
    return ends[bl.subsample(len(ends), cap, seed)]


def _motion(arrays: Mapping[str, np.ndarray], ends: np.ndarray, ws: int, hs: int,
            hz: float, mirror: bool) -> tuple[np.ndarray, np.ndarray]:
    """kNN's heading-frame features and the true future displacements in the heading frame of
    the windows ending at `ends`, with their mirror images after them when `mirror`."""
    idx = input_index(np.asarray(ends), ws)
    yaw = np.asarray(arrays["yaw"][idx], dtype=np.float64)
    feats = bl.knn_heading_features(np.asarray(arrays["pos"][idx], dtype=np.float64),
                                    np.asarray(arrays["vel"][idx], dtype=np.float64), yaw, hz)
    y = kin.to_heading(future_displacement(arrays, ends, hs), yaw[:, -1])
    if mirror:
        feats = np.concatenate([feats, bl.mirror_knn_heading(feats)])
        y = np.concatenate([y, _mirrored(y)])
    return feats, y


def _mirrored(y: np.ndarray) -> np.ndarray:
    """Heading-frame vectors (..., 3) of the mirrored windows."""
    out = np.array(y, copy=True)
    out[..., kin.MIRROR_AXIS] *= -1.0
    return out


def can_mirror(scaling: Scaling, b: Mapping[str, Any]) -> bool:
    """Whether the baselines are fitted on mirrored windows too: `evaluate.baselines.mirror`
    on, heading-frame features and target, every feature with a mirror image."""
    return (bool(b["mirror"]) and scaling.frame == "heading"
            and not kin.mirrorable(scaling.features))


@dataclass(frozen=True)
class TrainingWindows:
    """What the learned baselines are fitted on: a split's sampled windows (and, when
    mirrored, their mirror images after them)."""

    x: np.ndarray            # (n, WS, F) scaled model inputs
    target: np.ndarray       # (n, HS, 3) the model's trajectory target
    boost: np.ndarray        # (n, 9) the boosting targets (`bl.boosting_targets`)
    labels: np.ndarray       # (n, 5) the states at t
    ends: np.ndarray         # (n0,) the windows' ends (the originals only)

    @classmethod
    def of(cls, arrays: Mapping[str, np.ndarray], ends: np.ndarray, ws: int, hs: int, hz: float,
           scaling: Scaling, target: str, steps: list[int], mirror: bool) -> TrainingWindows:
        raw = raw_inputs(arrays, ends, ws, scaling.channels, scaling.features)
        x = scale_inputs(raw, scaling)
        tgt = future_targets(arrays, ends, hs, hz, target, scaling.frame)
        _, vel_t, yaw_t = kin.last_step(arrays, ends)
        boost = bl.boosting_targets(future_displacement(arrays, ends, hs), vel_t, yaw_t, hz,
                                    steps)
        labels = np.asarray(arrays["labels"][ends])
        if mirror:
            flip = kin.mirror_features(raw, scaling.features, np.ones(len(raw), dtype=bool))
            x = np.concatenate([x, scale_inputs(flip, scaling)])
            tgt = np.concatenate([tgt, _mirrored(tgt)])
            b3 = boost.reshape(len(boost), -1, 3)
            boost = np.concatenate([boost, _mirrored(b3).reshape(len(boost), -1)])
            labels = np.concatenate([labels, labels])
        return cls(x=x, target=tgt, boost=boost, labels=labels, ends=np.asarray(ends))


@dataclass(frozen=True)
class Geometry:
    """The windows the baselines see, exactly as the model sees them: WS inputs, HS future
    steps at `hz`, the model's input scaling, trajectory target and anticipation horizons. One
    source: the model (`of_model`), never params.yaml beside it."""

    ws: int
    hs: int
    hz: float
    scaling: Scaling
    target: str              # ridge learns the model's target, in the model's frame
    anticipate_s: tuple[float, ...]

    @classmethod
    def of_model(cls, module: Any) -> Geometry:
        """The geometry of a trained model (`mlfst.model.module.MLFSTModule`)."""
        hp = module.hparams
        return cls(ws=int(hp.ws), hs=int(hp.hs), hz=float(hp.hz),
                   scaling=Scaling.from_dict(hp.scaling), target=str(hp.target),
                   anticipate_s=tuple(float(a) for a in hp.anticipate_s))

    @property
    def ahead_steps(self) -> list[int]:
        """Steps after t of the anticipation horizons (10 is t + 1 s at 10 Hz)."""
        return kin.anticipation_steps(list(self.anticipate_s), self.hz, self.hs)


@dataclass
class BaselineSuite:
    """The fitted baselines for windows of WS inputs and HS future steps at `hz`."""

    ws: int
    hs: int
    hz: float
    scaling: Scaling
    target: str              # ridge learns the model's target, in the model's frame
    label_cfg: Mapping[str, Any]
    ridge: Ridge
    knn: Pipeline
    boosting: list[HistGradientBoostingRegressor]
    steps: list[int]         # the 0-based future steps of the horizons (boosting's knots)
    mirrored: bool
    knn_k: int
    kalman_ratio: float
    forest: RandomForestClassifier
    ahead_steps: list[int]
    ahead_forest: RandomForestClassifier | None

    @classmethod
    def fit(cls, train: Mapping[str, np.ndarray], val: Mapping[str, np.ndarray],
            geometry: Geometry, cfg: Mapping[str, Any], seed: int) -> BaselineSuite:
        """Fit on (a seeded sample of) the training windows; kNN's k on validation windows.

        The windows are the model's (`geometry`); `cfg` is the whole configuration, of which
        `evaluate.baselines`, `evaluate.horizons_s` and `labels` are read.
        """
        ws, hs, hz, scaling, target = (geometry.ws, geometry.hs, geometry.hz, geometry.scaling,
                                       geometry.target)
        b = cfg["evaluate"]["baselines"]
        cap = int(b["max_windows"])
        steps = list(kin.horizon_steps(cfg["evaluate"]["horizons_s"], hz, hs).values())
        mirror = can_mirror(scaling, b)
        tr = TrainingWindows.of(train, _sample(train["ends"], cap, seed), ws, hs, hz, scaling,
                                target, steps, mirror)
        va = TrainingWindows.of(val, _sample(val["ends"], cap, seed + 1), ws, hs, hz, scaling,
                                target, steps, False)
        tr_pos = np.asarray(train["pos"][input_index(tr.ends, ws)], np.float64)
        log.info("fitting baselines on %d training windows%s", len(tr.ends),
                 " and their mirror images" if mirror else "")
        ratio = bl.tune_kalman_ratio(tr_pos, future_displacement(train, tr.ends, hs), hz)
        alpha = bl.choose_ridge_alpha(tr.x, tr.target, va.x, va.target, b["ridge_alphas"])
        # kNN is only as good as its memory: it keeps every training window unless capped
        knn_cap = b["knn_max_windows"]
        knn_train, knn_val = (_motion(split, _sample(split["ends"], knn_cap, seed + i), ws,
                                      hs, hz, mirror and i == 0)
                              for i, split in enumerate((train, val)))
        k = bl.tune_knn_k(*knn_train, *knn_val, ks=list(b["knn_k"]), max_windows=None,
                          seed=seed)
        log.info("kNN: k = %d on %d training windows; ridge alpha %g", k, len(knn_train[0]),
                 alpha)
        ahead = geometry.ahead_steps
        summaries = bl.window_summary_features(tr.x)
        ahead_labels = ant.future_labels(np.asarray(train["labels"]), tr.ends, ahead)
        if mirror:
            ahead_labels = np.concatenate([ahead_labels, ahead_labels])
        boost_cfg = b["boosting"]
        return cls(
            ws=ws, hs=hs, hz=hz, scaling=scaling, target=target, label_cfg=dict(cfg["labels"]),
            ridge=bl.fit_ridge(tr.x, tr.target, alpha),
            knn=bl.fit_knn(*knn_train, k, max_windows=None, seed=seed), knn_k=k,
            boosting=bl.fit_boosting(summaries, tr.boost, seed,
                                     max_iter=int(boost_cfg["max_iter"]),
                                     learning_rate=float(boost_cfg["learning_rate"])),
            steps=steps, mirrored=mirror,
            kalman_ratio=ratio,
            forest=bl.fit_state_forest(summaries, tr.labels, seed,
                                       n_estimators=int(b["forest_trees"]), max_windows=None),
            ahead_steps=ahead,
            ahead_forest=bl.fit_anticipation_forest(
                summaries, ahead_labels, seed,
                n_estimators=int(b["forest_trees"]), max_windows=None) if ahead else None,
        )

    def inputs(self, arrays: Mapping[str, np.ndarray], ends: np.ndarray) -> WindowInputs:
        return WindowInputs.of(arrays, ends, self.ws, self.scaling)

    def trajectories(self, w: WindowInputs) -> dict[str, np.ndarray]:
        """Every trajectory baseline's displacements (n, HS, 3), keyed as TRAJECTORY_BASELINES."""
        hs, hz = self.hs, self.hz
        return {
            "hold": bl.hold_position(len(w.past_pos), hs),
            "constant_velocity": kin.constant_velocity(w.past_vel[:, -1], hs, hz),
            "finite_difference": bl.finite_difference_velocity(w.past_pos, hs, hz),
            "constant_acceleration": bl.constant_acceleration(w.past_pos, hs, hz),
            "kalman": bl.kalman_cv(w.past_pos, hs, hz, self.kalman_ratio),
            "ridge": kin.from_target(bl.predict_ridge(self.ridge, w.x, hs), w.past_pos[:, -1],
                                     w.past_vel[:, -1], w.past_yaw[:, -1], hz, self.target,
                                     self.scaling.frame),
            "knn": bl.predict_knn_heading(
                self.knn, bl.knn_heading_features(w.past_pos, w.past_vel, w.past_yaw, hz),
                w.past_yaw[:, -1], hs),
            "boosting": bl.predict_boosting(self.boosting, bl.window_summary_features(w.x),
                                            w.past_vel[:, -1], w.past_yaw[:, -1], hz, hs,
                                            self.steps),
        }

    def states(self, w: WindowInputs) -> dict[str, np.ndarray]:
        """Every state baseline's probabilities (n, 5) (the rule's are 0 or 1)."""
        out = {"causal_rule": bl.causal_rule_states(
            w.past_vel[..., 0], w.past_vel[..., 1], w.past_vel[..., 2], w.past_yaw,
            w.past_airborne, self.hz, self.label_cfg).astype(np.float64)}
        out["forest"] = bl.predict_state_forest(self.forest, bl.window_summary_features(w.x))
        return out

    def anticipations(self, w: WindowInputs, labels: np.ndarray, ends: np.ndarray,
                      ) -> dict[str, np.ndarray]:
        """Every anticipation baseline's probabilities (n, A, 5): persistence (the label at t
        held), causal_rule (the labelling rule on the window, held) and forest (a random forest
        for the future labels, where fitted); `labels` is the split's step labels (persistence
        reads the label at t)."""
        a = len(self.ahead_steps)
        out = {"persistence": bl.persistence(labels, ends, a).astype(np.float64),
               "causal_rule": bl.held(self.states(w)["causal_rule"], a)}
        if self.ahead_forest is not None:
            out["forest"] = bl.predict_anticipation_forest(
                self.ahead_forest, bl.window_summary_features(w.x), a)
        return out

    def fitted(self) -> dict[str, Any]:
        """What was chosen on the training and validation flights, for the report and MLflow."""
        return {"kalman_noise_ratio": self.kalman_ratio, "knn_k": self.knn_k,
                "knn_windows": int(self.knn[-1].n_samples_fit_),
                "ridge_alpha": float(self.ridge.alpha),
                "forest_trees": len(self.forest.estimators_), "mirror_augmented": self.mirrored,
                "boosting_iterations": [int(m.n_iter_) for m in self.boosting]}


def fit_suite(module: Any, splits: Mapping[str, Mapping[str, np.ndarray]],
              cfg: Mapping[str, Any]) -> BaselineSuite:
    """Every baseline for `module`'s windows, fitted on a split's training windows (kNN's k and
    ridge's alpha on its validation ones)."""
    return BaselineSuite.fit(splits["train"], splits["val"], Geometry.of_model(module), cfg,
                             int(cfg["seed"]))
