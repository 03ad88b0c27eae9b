"""Reference predictors evaluated on exactly the model's test windows (displacements, metres).

Pure functions of the INPUT window only (steps t-WS+1..t, last index = time t), so every
baseline is causal. Trajectory predictors return displacements from the window's last position,
shape (n, HS, 3), float64, metres ENU, for future steps 1..HS at `hz` Hz (step k is k/hz s
ahead). Arrays named `past_pos` are (n, WS, 3) ENU positions in metres relative to the flight's
take-off point, `past_vel` (n, WS, 3) ENU velocities in m/s. State predictors return one column
per state in the order of STATES.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from scipy.linalg import LinAlgWarning
from sklearn.ensemble import HistGradientBoostingRegressor, RandomForestClassifier
from sklearn.linear_model import Ridge
from sklearn.neighbors import KNeighborsRegressor
from sklearn.pipeline import Pipeline
from sklearn.preprocessing import StandardScaler

from mlfst import STATES
from mlfst.data.labels import states_from_signals
from mlfst.evaluation.scoring.anticipation import check_steps
from mlfst.kinematics import constant_velocity, from_heading, to_heading


def _horizons(hs: int, hz: float) -> np.ndarray:
    """Seconds ahead of t of the future steps 1..HS."""
    return np.arange(1, hs + 1) / hz


def _check_window(past_pos: np.ndarray, min_ws: int, what: str) -> np.ndarray:
    pos = np.asarray(past_pos, dtype=np.float64)
    if pos.ndim != 3 or pos.shape[2] != 3:
        raise ValueError(f"past_pos must be (n, ws, 3), got {pos.shape}")
    if pos.shape[1] < min_ws:
        raise ValueError(f"{what} needs windows of at least {min_ws} steps, got {pos.shape[1]}")
    return pos


def _mean_3d_error(pred: np.ndarray, true: np.ndarray) -> float:
    """Mean Euclidean error over windows and future steps (metres)."""
    return float(np.linalg.norm(pred - true, axis=-1).mean())


# --------------------------------------------------------------------------------------------
# Trajectory baselines
# --------------------------------------------------------------------------------------------

def hold_position(n: int, hs: int) -> np.ndarray:
    """Zero displacement (n, HS, 3): the drone stays where it was at t."""
    return np.zeros((n, hs, 3), dtype=np.float64)


def finite_difference_velocity(past_pos: np.ndarray, hs: int, hz: float,
                               span_s: float = 1.0) -> np.ndarray:
    """Constant-velocity extrapolation (n, HS, 3) of the velocity (pos[t] - pos[t-span]) / span.

    The span is round(span_s * hz) steps, at least 1 and clamped to WS - 1 (the oldest step of
    the window), so a short window still gives a velocity, over the longest span it has.
    """
    pos = _check_window(past_pos, 2, "finite_difference_velocity")
    steps = int(min(max(1, round(span_s * hz)), pos.shape[1] - 1))
    vel = (pos[:, -1] - pos[:, -1 - steps]) * (hz / steps)
    return constant_velocity(vel, hs, hz)


def constant_acceleration(past_pos: np.ndarray, hs: int, hz: float,
                          span_s: float = 2.0) -> np.ndarray:
    """Per-axis least-squares quadratic p(τ) = a + bτ + cτ² extrapolated (n, HS, 3).

    The fit uses the last round(span_s * hz) + 1 positions, clamped to the window (at least 3,
    the fewest that determine a quadratic); τ is in seconds with τ = 0 at t. The displacement is
    p(k/hz) - pos[t]: p(k/hz) is the fit's estimate of the future position, and the target is
    measured from the last *observed* position, so this is the predicted future position in the
    target's frame. (Anchoring at p(0) instead, p(k/hz) - p(0), would throw away the fit's
    smoothing of pos[t] itself, which is noisier than the fit's intercept.)
    """
    pos = _check_window(past_pos, 3, "constant_acceleration")
    m = int(min(max(3, round(span_s * hz) + 1), pos.shape[1]))
    tau = (np.arange(m) - (m - 1)) / hz
    design = np.vander(tau, 3, increasing=True)                       # (m, 3): 1, τ, τ²
    future = np.vander(_horizons(hs, hz), 3, increasing=True)         # (HS, 3)
    # One fixed linear map from the last m positions to the fitted future positions, so all
    # windows and axes are fitted at once: p(τ_k) = future @ pinv(design) @ positions.
    weights = future @ np.linalg.pinv(design)                         # (HS, m)
    pred = np.matmul(weights, pos[:, -m:])                            # (n, HS, 3)
    return pred - pos[:, -1][:, None, :]


KALMAN_RATIOS = np.logspace(-4, 3, 15)    # q/r candidates (1/s³), from smooth to jumpy


def kalman_cv_gains(ws: int, hz: float, noise_ratio: float) -> np.ndarray:
    """Kalman gains (WS - 2, 2) of a constant-velocity filter for the steps 2..WS-1 of a window.

    State [position, velocity] per axis, measurement = position with variance r, process noise
    = white acceleration of spectral density q (discrete Q = q [[dt³/3, dt²/2], [dt²/2, dt]]).
    Working in units of r (r = 1, q = noise_ratio, in 1/s³) is exact: every covariance scales
    with r, so the gains, and hence the state means, depend on q/r alone. The filter starts at
    step 1 from the first two positions, x = [z1, (z1 - z0) / dt], with that estimate's exact
    covariance r [[1, 1/dt], [1/dt, 2/dt²]] (two-point initialisation, no prior to choose).
    """
    if noise_ratio < 0:
        raise ValueError(f"noise_ratio must be >= 0, got {noise_ratio}")
    dt = 1.0 / hz
    f = np.array([[1.0, dt], [0.0, 1.0]])
    q = noise_ratio * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
    p = np.array([[1.0, 1.0 / dt], [1.0 / dt, 2.0 / dt**2]])
    gains = np.zeros((max(ws - 2, 0), 2))
    for k in range(len(gains)):                       # loop over time steps, not windows
        p = f @ p @ f.T + q
        s = p[0, 0] + 1.0                             # innovation variance / r
        gains[k] = p[:, 0] / s
        p = p - np.outer(gains[k], gains[k]) * s      # (I - K H) P, kept symmetric
    return gains


def kalman_cv(past_pos: np.ndarray, hs: int, hz: float, noise_ratio: float) -> np.ndarray:
    """Constant-velocity Kalman filter over the window, its final mean propagated (n, HS, 3).

    Each axis is filtered independently (see `kalman_cv_gains`). Every window has the same
    length and noise model, so the gain sequence is the same for all windows: it is computed
    once and the n x 3 series are filtered together. The prediction is the filtered position
    at t plus velocity times horizon, minus the observed pos[t]. A noiseless constant-velocity
    track is predicted exactly for any ratio (the two-point start is exact, innovations are 0).
    """
    pos = _check_window(past_pos, 2, "kalman_cv")
    dt = 1.0 / hz
    p = pos[:, 1].copy()
    v = (pos[:, 1] - pos[:, 0]) / dt
    for k, (k_pos, k_vel) in enumerate(kalman_cv_gains(pos.shape[1], hz, noise_ratio), start=2):
        p += dt * v                                   # predict
        innovation = pos[:, k] - p
        p += k_pos * innovation                       # update
        v += k_vel * innovation
    h = _horizons(hs, hz)
    return (p - pos[:, -1])[:, None, :] + v[:, None, :] * h[None, :, None]


def tune_kalman_ratio(past_pos: np.ndarray, future_disp: np.ndarray, hz: float,
                      ratios: Sequence[float] | np.ndarray = KALMAN_RATIOS) -> float:
    """The q/r of `ratios` with the lowest mean 3-D error over all future steps of the windows.

    Meant for training windows; `future_disp` (n, HS, 3) is the true displacement from pos[t].
    Ties go to the first (smallest) ratio.
    """
    hs = future_disp.shape[1]
    errors = [_mean_3d_error(kalman_cv(past_pos, hs, hz, float(r)), future_disp) for r in ratios]
    return float(np.asarray(ratios)[int(np.argmin(errors))])


def fit_ridge(x_train: np.ndarray, y_train: np.ndarray, alpha: float) -> Ridge:
    """Ridge regression from the flattened scaled window to the flattened displacements."""
    with warnings.catch_warnings():
        # near-constant channels (e.g. roll and pitch parts of the quaternion) make the normal
        # equations ill-conditioned; the ridge penalty is what keeps the solution stable
        warnings.simplefilter("ignore", LinAlgWarning)
        return Ridge(alpha=alpha).fit(x_train.reshape(len(x_train), -1),
                                      y_train.reshape(len(y_train), -1))


def predict_ridge(model: Ridge, x: np.ndarray, hs: int) -> np.ndarray:
    return model.predict(x.reshape(len(x), -1)).reshape(len(x), hs, 3)


def choose_ridge_alpha(x_train: np.ndarray, y_train: np.ndarray, x_val: np.ndarray,
                       y_val: np.ndarray, alphas: Sequence[float]) -> float:
    """The alpha of `alphas` whose ridge (fitted on the training windows) has the lowest mean
    3-D error on the validation windows; ties go to the first (smallest).

    `y` are (n, HS, 3) targets in metres (any rotation and shift of the displacement: the
    error's length is the same). One Gram matrix serves every alpha: ridge with an intercept
    is least squares on centred data with alpha added to the diagonal, as sklearn's Ridge.
    """
    xt = np.asarray(x_train, np.float64).reshape(len(x_train), -1)
    yt = np.asarray(y_train, np.float64).reshape(len(y_train), -1)
    xm, ym = xt.mean(axis=0), yt.mean(axis=0)
    xc = xt - xm
    gram, cross = xc.T @ xc, xc.T @ (yt - ym)
    xv = np.asarray(x_val, np.float64).reshape(len(x_val), -1) - xm
    yv = np.asarray(y_val, np.float64)
    errors = []
    for a in alphas:
        w = np.linalg.solve(gram + float(a) * np.eye(len(gram)), cross)
        errors.append(_mean_3d_error((xv @ w + ym).reshape(yv.shape), yv))
    return float(np.asarray(alphas)[int(np.argmin(errors))])


# --------------------------------------------------------------------------------------------
# k nearest neighbours: remembering the route
# --------------------------------------------------------------------------------------------

def knn_features(past_pos: np.ndarray, past_vel: np.ndarray, hz: float,
                 lags_s: Sequence[float] = (1.0, 2.0)) -> np.ndarray:
    """Features (n, 6 + 3 len(lags_s)) locating a window on the (shared) route.

    The absolute ENU position at t (where on the route: all flights take off from the same
    point and fly the same route), the ENU velocity at t (which way along it), and the positions
    `lags_s` seconds before t relative to pos[t] (the recent path shape, e.g. in or out of a
    turn). Each lag is round(lag * hz) steps clamped to the window's oldest step (WS - 1).
    """
    pos = _check_window(past_pos, 1, "knn_features")
    ws = pos.shape[1]
    lags = [int(min(max(0, round(lag * hz)), ws - 1)) for lag in lags_s]
    rel = [pos[:, -1 - lag] - pos[:, -1] for lag in lags]
    return np.concatenate([pos[:, -1], np.asarray(past_vel, np.float64)[:, -1], *rel], axis=1)


def subsample(n: int, max_windows: int | None, seed: int) -> np.ndarray:
    """Sorted indices of at most `max_windows` of n windows, drawn without replacement."""
    if max_windows is None or n <= max_windows:
        return np.arange(n)
    return np.sort(np.random.default_rng(seed).choice(n, size=max_windows, replace=False))


def fit_knn(features: np.ndarray, future_disp: np.ndarray, k: int,
            max_windows: int | None = 100_000, seed: int = 0,
            weights: str = "distance") -> Pipeline:
    """StandardScaler + KNeighborsRegressor on the flattened displacements (HS * 3 outputs).

    At most `max_windows` training windows (a seeded subsample) are kept: the prediction cost
    grows with the number stored. k is clamped to the number of windows kept.
    """
    idx = subsample(len(features), max_windows, seed)
    y = np.asarray(future_disp, np.float64)[idx].reshape(len(idx), -1)
    model = Pipeline([
        ("scale", StandardScaler()),
        ("knn", KNeighborsRegressor(n_neighbors=min(k, len(idx)), weights=weights, n_jobs=2)),
    ])
    return model.fit(np.asarray(features, np.float64)[idx], y)


def predict_knn(model: Pipeline, features: np.ndarray, hs: int) -> np.ndarray:
    """Displacements (n, HS, 3) of a `fit_knn` model."""
    return model.predict(np.asarray(features, np.float64)).reshape(len(features), hs, 3)


def knn_heading_features(past_pos: np.ndarray, past_vel: np.ndarray, past_yaw: np.ndarray,
                         hz: float, lags_s: Sequence[float] = (1.0, 2.0)) -> np.ndarray:
    """Features (n, 3 + 4 len(lags_s)) of a window's motion in its heading frame (the frame of
    the yaw at t, `kinematics.to_heading`): the velocity at t, the positions `lags_s` seconds
    before t relative to pos[t], and the yaw turned through since each lag (rad).

    Nothing here says where on the ground or which way the drone flies, so neighbours are
    windows that moved alike, wherever they were. Lags are clamped to the window as in
    `knn_features`. `mirror_knn_heading` gives the features of the mirrored window.
    """
    pos = _check_window(past_pos, 1, "knn_heading_features")
    yaw = np.asarray(past_yaw, np.float64)
    yaw_t = yaw[:, -1]
    ws = pos.shape[1]
    lags = [int(min(max(0, round(lag * hz)), ws - 1)) for lag in lags_s]
    rel = [to_heading(pos[:, -1 - lag] - pos[:, -1], yaw_t) for lag in lags]
    turned = [(yaw_t - yaw[:, -1 - lag])[:, None] for lag in lags]
    vel = to_heading(np.asarray(past_vel, np.float64)[:, -1], yaw_t)
    return np.concatenate([vel, *rel, *turned], axis=1)


def mirror_knn_heading(features: np.ndarray) -> np.ndarray:
    """`knn_heading_features` of the mirrored windows (heading-frame x -> -x): the x components
    and the yaw turned through change sign."""
    f = np.asarray(features, np.float64)
    n_lags = (f.shape[1] - 3) // 4
    sign = np.ones(f.shape[1])
    sign[[3 * i for i in range(1 + n_lags)]] = -1.0
    sign[3 + 3 * n_lags:] = -1.0
    return f * sign


def predict_knn_heading(model: Pipeline, features: np.ndarray, yaw_t: np.ndarray,
                        hs: int) -> np.ndarray:
    """ENU displacements (n, HS, 3) of a kNN fitted on heading-frame features and targets."""
    return from_heading(predict_knn(model, features, hs), np.asarray(yaw_t, np.float64))


def _neighbour_weights(dist: np.ndarray, weights: str) -> np.ndarray:
    """KNeighborsRegressor's weights (rows sum to 1): 1/d, or only the exact matches if any."""
    if weights == "uniform":
        w = np.ones_like(dist)
    elif weights == "distance":
        exact = dist == 0
        with np.errstate(divide="ignore"):
            w = np.where(exact.any(axis=1, keepdims=True), exact.astype(float), 1.0 / dist)
    else:
        raise ValueError(f"weights must be 'uniform' or 'distance', got '{weights}'")
    return w / w.sum(axis=1, keepdims=True)


def tune_knn_k(train_feats: np.ndarray, train_y: np.ndarray, val_feats: np.ndarray,
               val_y: np.ndarray, ks: Sequence[int] = (1, 3, 5, 10, 20, 50),
               max_windows: int | None = 100_000, seed: int = 0,
               weights: str = "distance", chunk: int = 2048) -> int:
    """The k of `ks` with the lowest mean 3-D error on the validation windows.

    The neighbours are searched once, for the largest k; each smaller k reuses the nearest
    ones, which is what a KNeighborsRegressor with that k would average (up to distance ties).
    Validation windows are processed in chunks to bound memory (chunk x max k x HS x 3).
    """
    idx = subsample(len(train_feats), max_windows, seed)     # the windows fit_knn keeps
    y_fit = np.asarray(train_y, np.float64)[idx].reshape(len(idx), -1)
    ks = [k for k in sorted({int(k) for k in ks}) if k <= len(idx)] or [len(idx)]
    model = fit_knn(np.asarray(train_feats)[idx], y_fit, max(ks), None, seed, weights)
    knn: KNeighborsRegressor = model.named_steps["knn"]
    scaled = model.named_steps["scale"].transform(np.asarray(val_feats, np.float64))
    val = np.asarray(val_y, np.float64)
    hs = val.shape[1]
    sums = np.zeros(len(ks))
    for a in range(0, len(scaled), chunk):
        dist, ind = knn.kneighbors(scaled[a:a + chunk], n_neighbors=max(ks))
        neigh = y_fit[ind]                                     # (c, max k, HS * 3)
        for j, k in enumerate(ks):
            w = _neighbour_weights(dist[:, :k], weights)
            pred = np.einsum("ck,cko->co", w, neigh[:, :k]).reshape(-1, hs, 3)
            sums[j] += np.linalg.norm(pred - val[a:a + chunk], axis=-1).sum()
    return ks[int(np.argmin(sums))]


# --------------------------------------------------------------------------------------------
# Gradient-boosted trees on window summaries: a non-neural peer of the model
# --------------------------------------------------------------------------------------------

def boosting_targets(future_disp: np.ndarray, vel_t: np.ndarray, yaw_t: np.ndarray, hz: float,
                     steps: Sequence[int]) -> np.ndarray:
    """(n, len(steps) * 3): the displacement minus constant velocity, in the heading frame, at
    the 0-based future `steps` (the horizons), flattened horizon-major."""
    disp = np.asarray(future_disp, np.float64)
    resid = disp - constant_velocity(np.asarray(vel_t, np.float64), disp.shape[1], hz)
    return to_heading(resid, np.asarray(yaw_t, np.float64))[:, list(steps)].reshape(len(disp), -1)


def fit_boosting(features: np.ndarray, targets: np.ndarray, seed: int, max_iter: int = 200,
                 learning_rate: float = 0.1, max_leaf_nodes: int = 31,
                 ) -> list[HistGradientBoostingRegressor]:
    """One HistGradientBoostingRegressor per column of `targets` (`boosting_targets`), each with
    early stopping on a seeded tenth of the windows."""
    return [HistGradientBoostingRegressor(max_iter=max_iter, learning_rate=learning_rate,
                                          max_leaf_nodes=max_leaf_nodes, early_stopping=True,
                                          random_state=seed).fit(features, targets[:, j])
            for j in range(targets.shape[1])]


def predict_boosting(models: Sequence[HistGradientBoostingRegressor], features: np.ndarray,
                     vel_t: np.ndarray, yaw_t: np.ndarray, hz: float, hs: int,
                     steps: Sequence[int]) -> np.ndarray:
    """ENU displacements (n, HS, 3): the predicted residuals at the horizons, linear in time
    between them (0 at t, held after the last), turned back to ENU, plus constant velocity."""
    n = len(features)
    at = np.stack([m.predict(features) for m in models], axis=1).reshape(n, len(steps), 3)
    knots = np.r_[0, np.asarray(steps) + 1]            # future step numbers, 0 = t
    at = np.concatenate([np.zeros((n, 1, 3)), at], axis=1)
    # the linear interpolation as one (HS, knots) matrix: column j is knot j's hat function
    eye = np.eye(len(knots))
    basis = np.stack([np.interp(np.arange(1, hs + 1), knots, eye[j]) for j in range(len(knots))],
                     axis=1)
    resid = np.einsum("gj,nja->nga", basis, at)
    return from_heading(resid, np.asarray(yaw_t, np.float64)) + constant_velocity(
        np.asarray(vel_t, np.float64), hs, hz)


# --------------------------------------------------------------------------------------------
# State baselines
# --------------------------------------------------------------------------------------------

def causal_rule_states(past_ve: np.ndarray, past_vn: np.ndarray, past_vu: np.ndarray,
                       past_yaw: np.ndarray, past_airborne: np.ndarray, hz: float,
                       label_cfg: Mapping[str, Any]) -> np.ndarray:
    """The labelling rule of mlfst.data.labels computed from the input window only: (n, 5) uint8.

    Inputs are (n, WS). Same thresholds (`states_from_signals`), but the smoothing is trailing:
    means over the last round(smooth_s * hz) steps ending at t (clamped to the window), and the
    yaw rate is the mean of the backward differences over that span,
    (yaw[t] - yaw[t - m]) * hz / m with m = min(span, WS - 1). Yaw (rad) is unwrapped along the
    window first, so a window crossing +-pi (or built from arctan2(sin, cos)) is not a turn.
    Airborne is the flag at t. A window of one step has yaw rate 0.
    """
    ws = np.shape(past_vu)[1]
    size = int(min(max(1, round(label_cfg["smooth_s"] * hz)), ws))
    vu_s = np.asarray(past_vu, np.float64)[:, -size:].mean(axis=1)
    speed = np.hypot(np.asarray(past_ve, np.float64)[:, -size:],
                     np.asarray(past_vn, np.float64)[:, -size:]).mean(axis=1)
    m = min(size, ws - 1)
    if m >= 1:
        yaw = np.unwrap(np.asarray(past_yaw, np.float64)[:, -1 - m:], axis=1)
        yaw_rate = np.rad2deg(yaw[:, -1] - yaw[:, 0]) * hz / m
    else:
        yaw_rate = np.zeros(len(vu_s))
    airborne = np.asarray(past_airborne)[:, -1].astype(bool)
    return states_from_signals(vu_s, speed, yaw_rate, airborne, label_cfg)


def window_summary_features(x: np.ndarray) -> np.ndarray:
    """Per-channel summaries (n, 4F) of windows (n, WS, F), float32, in four blocks of F:
    mean, standard deviation, last value, last minus first."""
    x = np.asarray(x, np.float32)
    return np.concatenate([x.mean(axis=1), x.std(axis=1), x[:, -1], x[:, -1] - x[:, 0]],
                          axis=1).astype(np.float32)


def fit_state_forest(features: np.ndarray, labels: np.ndarray, seed: int,
                     n_estimators: int = 100, max_windows: int | None = 10_000,
                     min_samples_leaf: int = 3, n_jobs: int = 2,
                     max_samples: float | None = None) -> RandomForestClassifier:
    """A multilabel RandomForestClassifier from window features to (n, k) 0/1 labels: the 5
    states at t, or (anticipation) the states at several horizons, flattened.

    Fitted on at most `max_windows` windows (seeded subsample); leaves of at least
    `min_samples_leaf` windows keep the trees small. The evaluation's forests (40,000 windows,
    mirror images included, 84 summary features) fit in about 12 s on 2 cores with 50 trees,
    24 s with 100; the anticipation forest (15 outputs) in about twice that. `max_samples`: each
    tree's bootstrap share (None: as many draws as windows, scikit-learn's default).
    """
    idx = subsample(len(features), max_windows, seed)
    forest = RandomForestClassifier(n_estimators=n_estimators, min_samples_leaf=min_samples_leaf,
                                    n_jobs=min(n_jobs, 2), random_state=seed,
                                    max_samples=max_samples)
    return forest.fit(np.asarray(features)[idx], np.asarray(labels, np.uint8)[idx])


def predict_state_forest(model: RandomForestClassifier, features: np.ndarray,
                         n_outputs: int = len(STATES)) -> np.ndarray:
    """Probability (n, n_outputs) of each output being on: by default the 5 states in the order
    of STATES (the anticipation forest has one output per horizon and state).

    An output constant in training has one class: its probability is then 1 or 0.
    """
    probas = model.predict_proba(np.asarray(features))
    if not isinstance(probas, list):                     # a single output (one state)
        probas = [probas]
    classes = model.classes_ if isinstance(model.classes_, list) else [model.classes_]
    if len(probas) != n_outputs:
        raise ValueError(f"the forest has {len(probas)} outputs, expected {n_outputs}")
    out = np.zeros((len(features), n_outputs))
    for j, (proba, cls) in enumerate(zip(probas, classes, strict=True)):
        on = np.flatnonzero(np.asarray(cls) == 1)
        if len(on):
            out[:, j] = proba[:, on[0]]
    return out


# --------------------------------------------------------------------------------------------
# Anticipation baselines: the state at t held, and the forest for the future labels
# --------------------------------------------------------------------------------------------

def held(state_at_t: np.ndarray, n_horizons: int) -> np.ndarray:
    """A state known at t (n, C) held at every one of `n_horizons` horizons: (n, A, C).

    Persistence holds the label at t; the causal rule's state at t is held the same way.
    """
    state = np.asarray(state_at_t)
    if state.ndim != 2:
        raise ValueError(f"state_at_t must be (n, states), got shape {state.shape}")
    if n_horizons < 1:
        raise ValueError(f"n_horizons must be >= 1, got {n_horizons}")
    return np.repeat(state[:, None, :], n_horizons, axis=1)


def persistence(labels: np.ndarray, ends: np.ndarray, n_horizons: int) -> np.ndarray:
    """The label at t held at every horizon: (n, A, 5) uint8, "the current state stays"."""
    labels, ends, _ = check_steps(labels, ends, [1])
    return held(labels[ends].astype(np.uint8), n_horizons)


def fit_anticipation_forest(features: np.ndarray, future: np.ndarray, seed: int,
                            **forest_kw: float | None) -> RandomForestClassifier:
    """`fit_state_forest` from window features (n, F) to the future labels (n, A, 5), flattened
    to A * 5 outputs; `forest_kw` goes to fit_state_forest (n_estimators, max_windows, ...)."""
    future = np.asarray(future)
    if future.ndim != 3 or len(future) != len(features):
        raise ValueError(f"future must be (n, horizons, states) with n = {len(features)} "
                         f"windows, got shape {future.shape}")
    return fit_state_forest(features, future.reshape(len(future), -1), seed, **forest_kw)


def predict_anticipation_forest(model: RandomForestClassifier, features: np.ndarray,
                                n_horizons: int) -> np.ndarray:
    """Probabilities (n, A, 5) of each state at each horizon from `fit_anticipation_forest`."""
    n_states = model.n_outputs_ // n_horizons
    if n_states * n_horizons != model.n_outputs_:
        raise ValueError(f"the forest has {model.n_outputs_} outputs, not a multiple of "
                         f"{n_horizons} horizons")
    probs = predict_state_forest(model, features, n_outputs=model.n_outputs_)
    return probs.reshape(len(probs), n_horizons, n_states)
