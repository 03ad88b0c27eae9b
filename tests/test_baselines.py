"""The baseline predictors against motions whose future is known by hand."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import solve_discrete_are
from sklearn.neighbors import KNeighborsRegressor

from mlfst import STATES
from mlfst.evaluation.baselines.predictors import (
    KALMAN_RATIOS,
    causal_rule_states,
    constant_acceleration,
    constant_velocity,
    finite_difference_velocity,
    fit_knn,
    fit_state_forest,
    hold_position,
    kalman_cv,
    kalman_cv_gains,
    knn_features,
    predict_knn,
    predict_state_forest,
    tune_kalman_ratio,
    tune_knn_k,
    window_summary_features,
)

HZ, WS, HS = 10.0, 30, 30
PAST_T = (np.arange(WS) - (WS - 1)) / HZ          # seconds, 0 at t
FUTURE_T = np.arange(1, HS + 1) / HZ              # seconds ahead of t
HORIZONS = [9, 19, 29]                            # the 1, 2, 3 s future steps


def sample(path, times: np.ndarray) -> np.ndarray:
    """Positions (n, len(times), 3) of a vectorised path(times) -> (n, len, 3)."""
    return np.asarray(path(times), dtype=np.float64)


def windows_of(path) -> tuple[np.ndarray, np.ndarray]:
    """(past positions (n, WS, 3), true future displacements (n, HS, 3)) of a path."""
    past, future = sample(path, PAST_T), sample(path, FUTURE_T)
    return past, future - past[:, -1:, :]


def error(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    return np.linalg.norm(pred - true, axis=-1)


# ---- straight line at constant velocity ----------------------------------------------------

VEL = np.array([[3.0, -4.0, 0.5], [0.0, 0.0, 0.0], [-12.0, 7.0, -2.0]])
START = np.array([[120.0, -40.0, 30.0], [5.0, 5.0, 5.0], [-300.0, 250.0, 60.0]])


def line(times: np.ndarray) -> np.ndarray:
    return START[:, None, :] + VEL[:, None, :] * times[None, :, None]


def test_hold_is_zero():
    np.testing.assert_array_equal(hold_position(4, HS), np.zeros((4, HS, 3)))


@pytest.mark.parametrize("name", ["cv", "fd", "ca", "kalman_smooth", "kalman_jumpy"])
def test_every_extrapolator_is_exact_on_a_straight_line(name):
    past, true = windows_of(line)
    np.testing.assert_allclose(true, VEL[:, None, :] * FUTURE_T[None, :, None], atol=1e-9)
    pred = {
        "cv": lambda: constant_velocity(VEL, HS, HZ),
        "fd": lambda: finite_difference_velocity(past, HS, HZ),
        "ca": lambda: constant_acceleration(past, HS, HZ),
        "kalman_smooth": lambda: kalman_cv(past, HS, HZ, 1e-4),
        "kalman_jumpy": lambda: kalman_cv(past, HS, HZ, 1e3),
    }[name]()
    assert pred.shape == (len(VEL), HS, 3) and pred.dtype == np.float64
    # positions of a few hundred metres: rounding of order 1e-13 m, far under the tolerance
    np.testing.assert_allclose(pred, true, atol=1e-9)


def test_finite_difference_span_is_clamped_to_the_window():
    # p = τ² (braking to rest at τ = 0 s): a 4-step window can only span 0.3 s, not 1 s, so
    # v = (p(0) - p(-0.3)) / 0.3 = -0.3 m/s and the step 0.1 s ahead is -0.03 m
    past = (PAST_T[-4:] ** 2)[None, :, None] * np.ones(3)
    pred = finite_difference_velocity(past, 1, HZ, span_s=1.0)
    np.testing.assert_allclose(pred[0, 0], np.full(3, -0.03), atol=1e-12)
    with pytest.raises(ValueError):
        finite_difference_velocity(past[:, :1], 1, HZ)


# ---- constant acceleration ----------------------------------------------------------------

ACC = np.array([[0.8, -0.5, 0.2]])
V_T = np.array([[2.0, 1.0, -1.0]])


def accelerating(times: np.ndarray) -> np.ndarray:
    """p(τ) = p_t + v_t τ + ½ a τ² about t."""
    return 10.0 + V_T[:, None, :] * times[None, :, None] + 0.5 * ACC[:, None, :] * (
        times[None, :, None] ** 2)


def test_quadratic_fit_is_exact_under_constant_acceleration():
    past, true = windows_of(accelerating)
    np.testing.assert_allclose(constant_acceleration(past, HS, HZ), true, atol=1e-9)
    # a shorter span and a span longer than the window (clamped to WS) are exact too
    np.testing.assert_allclose(constant_acceleration(past, HS, HZ, span_s=0.5), true, atol=1e-9)
    np.testing.assert_allclose(constant_acceleration(past, HS, HZ, span_s=60), true, atol=1e-9)


def test_finite_difference_lags_by_half_its_span_under_constant_acceleration():
    # FD over S seconds measures the velocity at t - S/2, v_t - a S/2; so at horizon h its error
    # is (a S/2) h + ½ a h²: the lag and the ignored curvature
    past, true = windows_of(accelerating)
    for span in (1.0, 2.0):
        expected = true - (ACC[:, None, :] * span / 2 * FUTURE_T[None, :, None]
                           + 0.5 * ACC[:, None, :] * FUTURE_T[None, :, None] ** 2)
        np.testing.assert_allclose(finite_difference_velocity(past, HS, HZ, span_s=span),
                                   expected, atol=1e-9)


def test_quadratic_fit_needs_three_positions():
    past, _ = windows_of(accelerating)
    np.testing.assert_allclose(constant_acceleration(past[:, -3:], 2, HZ),
                               constant_acceleration(past, 2, HZ), atol=1e-9)
    with pytest.raises(ValueError):
        constant_acceleration(past[:, -2:], 2, HZ)


# ---- constant-rate turn --------------------------------------------------------------------

R, OMEGA = 20.0, 0.3          # 20 m radius at 0.3 rad/s: 6 m/s, 90° in about 5 s


def circle(times: np.ndarray) -> np.ndarray:
    """Counter-clockwise circle about (-R, 0) through (0, 0) at τ = 0, heading north there."""
    ang = OMEGA * times
    return np.stack([R * np.cos(ang) - R, R * np.sin(ang), 5.0 + 0 * ang], axis=-1)[None]


def test_constant_velocity_error_on_a_turn_is_the_arc_geometry():
    # At t the velocity is R ω north. After τ the drone is at R (cos ωτ - 1, sin ωτ); CV puts
    # it at (0, R ω τ): the error is R sqrt((1 - cos ωτ)² + (ωτ - sin ωτ)²)
    _, true = windows_of(circle)
    cv = constant_velocity(np.array([[0.0, R * OMEGA, 0.0]]), HS, HZ)
    a = OMEGA * FUTURE_T
    expected = R * np.sqrt((1 - np.cos(a)) ** 2 + (a - np.sin(a)) ** 2)
    np.testing.assert_allclose(error(cv, true)[0], expected, rtol=1e-12)
    # by hand at 3 s: ωτ = 0.9, 1 - cos 0.9 = 0.37839, 0.9 - sin 0.9 = 0.11667 -> 7.919 m
    assert error(cv, true)[0, 29] == pytest.approx(7.9194, abs=1e-3)


def test_quadratic_fit_beats_constant_velocity_on_a_turn():
    past, true = windows_of(circle)
    cv = error(constant_velocity(np.array([[0.0, R * OMEGA, 0.0]]), HS, HZ), true)[0]
    ca = error(constant_acceleration(past, HS, HZ), true)[0]
    # the fit's bias (a circle is not a parabola) costs a few cm at 0.1 s, where CV, given the
    # exact velocity, is nearly perfect; from 1 s on the curvature term dominates
    assert (ca[HORIZONS] < cv[HORIZONS]).all()
    assert ca.mean() < 0.75 * cv.mean()


# ---- Kalman filter -------------------------------------------------------------------------

def reference_kalman(z: np.ndarray, hz: float, q: float, r: float, hs: int) -> np.ndarray:
    """Textbook filter of one series z (ws,) with explicit q and r: predicted displacements."""
    dt = 1 / hz
    f = np.array([[1, dt], [0, 1]])
    h = np.array([[1.0, 0.0]])
    qm = q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
    x = np.array([z[1], (z[1] - z[0]) / dt])
    p = r * np.array([[1, 1 / dt], [1 / dt, 2 / dt**2]])
    for zk in z[2:]:
        x, p = f @ x, f @ p @ f.T + qm
        s = (h @ p @ h.T)[0, 0] + r
        k = (p @ h.T)[:, 0] / s
        x = x + k * (zk - x[0])
        p = (np.eye(2) - np.outer(k, h)) @ p
    return x[0] + x[1] * np.arange(1, hs + 1) * dt - z[-1]


def noisy_windows(n: int, noise: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Straight lines at random velocities, positions with white noise of `noise` metres."""
    rng = np.random.default_rng(seed)
    vel = rng.normal(0, 3, (n, 1, 3))
    times = np.r_[PAST_T, FUTURE_T]
    pos = vel * times[None, :, None] + rng.normal(0, noise, (n, len(times), 3))
    return pos[:, :WS], pos[:, WS:] - pos[:, WS - 1:WS]


def test_kalman_matches_a_textbook_filter_and_only_q_over_r_matters():
    past, _ = noisy_windows(4, 0.5, seed=1)
    pred = kalman_cv(past, HS, HZ, noise_ratio=0.3)
    for q, r in [(0.3, 1.0), (3.0, 10.0), (3e-4, 1e-3)]:
        ref = np.stack([np.stack([reference_kalman(past[i, :, a], HZ, q, r, HS)
                                  for a in range(3)], axis=-1) for i in range(len(past))])
        np.testing.assert_allclose(pred, ref, atol=1e-9)


def test_kalman_gains_converge_to_the_steady_state_filter():
    dt, ratio = 1 / HZ, 2.0
    f = np.array([[1, dt], [0, 1]])
    h = np.array([[1.0, 0.0]])
    qm = ratio * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
    prior = solve_discrete_are(f.T, h.T, qm, np.eye(1))
    steady = (prior @ h.T)[:, 0] / ((h @ prior @ h.T)[0, 0] + 1)
    np.testing.assert_allclose(kalman_cv_gains(2000, HZ, ratio)[-1], steady, rtol=1e-8)


def test_tune_kalman_ratio_trusts_measurements_on_noiseless_curves():
    past, true = windows_of(circle)
    assert tune_kalman_ratio(past, true, HZ) >= 1e2


def test_tune_kalman_ratio_smooths_noisy_straight_lines():
    past, true = noisy_windows(500, 0.5, seed=0)
    assert tune_kalman_ratio(past, true, HZ) <= 1e-1
    assert tune_kalman_ratio(past, true, HZ, ratios=[1e3]) == 1e3
    assert len(KALMAN_RATIOS) == 15


# ---- k nearest neighbours ------------------------------------------------------------------

SPEED = 5.0


def route(times: np.ndarray, turn_sign: float, y0: float) -> np.ndarray:
    """East at SPEED along y = y0 until x = 50 m (t = 10 s), then north (+1) or south (-1)."""
    east = np.minimum(times, 10.0) * SPEED
    side = np.maximum(times - 10.0, 0.0) * SPEED * turn_sign
    return np.stack([east, y0 + side, 10.0 + 0 * times], axis=-1)


def route_windows(turn_sign: float, y0: float, ends_s: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(past positions, past velocities, future displacements) of windows ending at ends_s."""
    past_t = ends_s[:, None] + PAST_T[None, :]
    fut_t = ends_s[:, None] + FUTURE_T[None, :]
    past = route(past_t, turn_sign, y0)
    vel = (route(past_t + 1e-3, turn_sign, y0) - route(past_t - 1e-3, turn_sign, y0)) / 2e-3
    return past, vel, route(fut_t, turn_sign, y0) - past[:, -1:, :]


def test_knn_features_are_position_velocity_and_lagged_positions():
    past, vel, _ = route_windows(1.0, 0.0, np.array([5.0]))
    feats = knn_features(past, vel, HZ)
    np.testing.assert_allclose(feats[0], [25, 0, 10, 5, 0, 0, -5, 0, 0, -10, 0, 0], atol=1e-9)
    # lags beyond the window are clamped to its oldest step
    short = knn_features(past[:, -5:], vel[:, -5:], HZ)
    np.testing.assert_allclose(short[0, 6:], [-2, 0, 0, -2, 0, 0], atol=1e-9)


def test_knn_remembers_which_route_a_window_is_on():
    ends = np.arange(3.0, 20.0, 0.1)
    a_past, a_vel, a_fut = route_windows(+1.0, 0.0, ends)      # turns north at x = 50
    b_past, b_vel, b_fut = route_windows(-1.0, 8.0, ends)      # turns south at x = 50
    feats = np.r_[knn_features(a_past, a_vel, HZ), knn_features(b_past, b_vel, HZ)]
    model = fit_knn(feats, np.r_[a_fut, b_fut], k=3, max_windows=None, seed=0)
    # queries on route A half-way between training windows, 1 s before the turn
    q_past, q_vel, q_fut = route_windows(+1.0, 0.0, np.array([8.95, 9.05]))
    pred = predict_knn(model, knn_features(q_past, q_vel, HZ), HS)
    assert pred.shape == (2, HS, 3)
    assert error(pred, q_fut).max() < 0.5
    assert (pred[:, -1, 1] > 5.0).all()      # 3 s ahead: well north, as route A goes
    cv = constant_velocity(q_vel[:, -1], HS, HZ)
    assert error(cv, q_fut)[:, -1].min() > 5.0


def test_fit_knn_subsamples_and_clamps_k():
    rng = np.random.default_rng(0)
    feats, y = rng.normal(size=(50, 4)), rng.normal(size=(50, HS, 3))
    model = fit_knn(feats, y, k=100, max_windows=20, seed=1)
    assert model.named_steps["knn"].n_samples_fit_ == 20
    assert model.named_steps["knn"].n_neighbors == 20


@pytest.mark.parametrize("weights", ["distance", "uniform"])
def test_tune_knn_k_agrees_with_refitting_sklearn_for_each_k(weights):
    rng = np.random.default_rng(3)
    w = rng.normal(size=(4, 2 * 3))
    train_x, val_x = rng.normal(size=(400, 4)), rng.normal(size=(150, 4))
    train_y = (np.tanh(train_x) @ w).reshape(-1, 2, 3) + 0.5 * rng.normal(size=(400, 2, 3))
    val_y = (np.tanh(val_x) @ w).reshape(-1, 2, 3) + 0.5 * rng.normal(size=(150, 2, 3))
    ks = (1, 3, 5, 10, 20, 50)
    brute = [error(predict_knn(fit_knn(train_x, train_y, k, 300, 7, weights), val_x, 2),
                   val_y).mean() for k in ks]
    best = tune_knn_k(train_x, train_y, val_x, val_y, ks, max_windows=300, seed=7,
                      weights=weights, chunk=64)
    assert best == ks[int(np.argmin(brute))]
    assert best > 1                          # noisy targets: averaging neighbours helps


def test_exact_duplicates_take_all_the_distance_weight():
    feats = np.array([[0.0], [0.0], [1.0], [3.0]])
    y = np.arange(4.0)[:, None, None] * np.ones((1, 1, 3))
    ref = KNeighborsRegressor(3, weights="distance").fit(feats, y.reshape(4, -1))
    assert tune_knn_k(feats, y, feats[:1], np.zeros((1, 1, 3)) + 0.5, ks=(1, 3)) == 3
    np.testing.assert_allclose(ref.predict(feats[:1]), 0.5)


# ---- causal rule ---------------------------------------------------------------------------

def rule_window(n: int = 2, vu: float = 0.0, ve: float = 0.0, yaw_rate_dps: float = 0.0,
                yaw0: float = 0.0, airborne: bool = True) -> dict[str, np.ndarray]:
    yaw = yaw0 + np.deg2rad(yaw_rate_dps) * PAST_T
    return {"past_ve": np.full((n, WS), ve), "past_vn": np.zeros((n, WS)),
            "past_vu": np.full((n, WS), vu),
            "past_yaw": np.tile(np.arctan2(np.sin(yaw), np.cos(yaw)), (n, 1)),   # wrapped
            "past_airborne": np.full((n, WS), airborne)}


def rule(window: dict[str, np.ndarray], cfg) -> dict[str, np.ndarray]:
    out = causal_rule_states(**window, hz=HZ, label_cfg=cfg["labels"])
    assert out.shape == (len(window["past_vu"]), len(STATES)) and out.dtype == np.uint8
    return {s: out[:, i].astype(bool) for i, s in enumerate(STATES)}


def test_ascending_window_is_ascend_not_idle(cfg):
    states = rule(rule_window(vu=1.0), cfg)
    assert states["ASCEND"].all()
    assert not (states["IDLE-HOVER"] | states["DESCEND"]).any()


def test_hovering_window_is_only_idle_hover(cfg):
    rng = np.random.default_rng(0)
    window = rule_window(n=20)
    window["past_vu"] += 0.05 * rng.standard_normal((20, WS))
    window["past_ve"] += 0.1 * rng.standard_normal((20, WS))
    states = rule(window, cfg)
    assert states["IDLE-HOVER"].all()
    assert not any(states[s].any() for s in STATES if s != "IDLE-HOVER")


def test_turn_across_the_yaw_wrap_is_turn_when_airborne_only(cfg):
    # 20 °/s for 3 s passing +180° -> -180° half a second before t
    window = rule_window(yaw_rate_dps=20.0, yaw0=np.pi + np.deg2rad(10.0))
    assert (np.abs(np.diff(window["past_yaw"])) > np.pi).any()      # the wrap is inside
    airborne = rule(window, cfg)
    assert airborne["TURN"].all() and not airborne["IDLE-HOVER"].any()
    window["past_airborne"][:] = False
    ground = rule(window, cfg)
    assert not ground["TURN"].any() and ground["IDLE-HOVER"].all()
    # and a slow yaw drift across the wrap is no turn
    assert not rule(rule_window(yaw_rate_dps=2.0, yaw0=np.pi), cfg)["TURN"].any()


def test_causal_rule_uses_only_the_trailing_second(cfg):
    # climbing for the first 2 s of the window, level for the last 1 s: no longer ascending
    window = rule_window(n=1)
    window["past_vu"][:, :-10] = 2.0
    assert rule(window, cfg)["IDLE-HOVER"].all()
    window["past_vu"][:, -10:-4] = 2.0        # 6 of the last 10 steps at 2 m/s: mean 1.2
    assert rule(window, cfg)["ASCEND"].all()


def test_turning_while_moving_is_turn_not_hmsl(cfg):
    states = rule(rule_window(ve=5.0, yaw_rate_dps=-30.0), cfg)
    assert states["TURN"].all() and not states["HMSL"].any()
    assert rule(rule_window(ve=5.0), cfg)["HMSL"].all()


# ---- summary features and the forest -------------------------------------------------------

def test_window_summary_features_by_hand():
    x = np.array([[[1.0, 0.0], [2.0, 0.0], [6.0, 3.0]]])       # (1, 3 steps, 2 channels)
    feats = window_summary_features(x)
    std0 = np.sqrt(((1 - 3) ** 2 + (2 - 3) ** 2 + (6 - 3) ** 2) / 3)
    np.testing.assert_allclose(feats, [[3, 1, std0, np.sqrt(2), 6, 3, 5, 3]], rtol=1e-6)


def separable(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Features (n, 4) whose signs decide ASCEND, TURN, HMSL, DESCEND (IDLE when none)."""
    x = np.random.default_rng(seed).normal(size=(n, 4))
    ascend, turn, hmsl = x[:, 0] > 0.3, x[:, 1] > 0, x[:, 2] > 0
    descend = x[:, 0] < -0.3
    idle = ~(ascend | turn | hmsl | descend)
    return x, np.column_stack([idle, ascend, turn, hmsl, descend]).astype(np.uint8)


def test_forest_learns_a_separable_case():
    x, y = separable(3000, seed=0)
    model = fit_state_forest(x, y, seed=0, n_estimators=30, max_windows=2000)
    assert model.n_jobs <= 2
    x_test, y_test = separable(1000, seed=1)
    probs = predict_state_forest(model, x_test)
    assert probs.shape == (1000, len(STATES))
    assert ((probs >= 0) & (probs <= 1)).all()
    accuracy = ((probs > 0.5) == y_test.astype(bool)).mean(axis=0)
    assert (accuracy > 0.95).all(), accuracy


def test_forest_handles_states_constant_in_training():
    x, y = separable(500, seed=2)
    y[:, STATES.index("DESCEND")] = 0        # never seen
    y[:, STATES.index("ASCEND")] = 1         # always on
    model = fit_state_forest(x, y, seed=0, n_estimators=10)
    probs = predict_state_forest(model, x[:50])
    assert probs.shape == (50, len(STATES))
    np.testing.assert_array_equal(probs[:, STATES.index("DESCEND")], 0.0)
    np.testing.assert_array_equal(probs[:, STATES.index("ASCEND")], 1.0)


# --- the fitted-as-the-model baselines: ridge's alpha, heading-frame kNN, boosting ------------

def test_ridge_alpha_is_chosen_on_the_validation_windows():
    from mlfst.evaluation.baselines.predictors import choose_ridge_alpha

    rng = np.random.default_rng(0)
    w = rng.normal(size=(8, 6))
    x_tr, x_val = rng.normal(size=(40, 8)), rng.normal(size=(400, 8))
    # noiseless validation, noisy and few training windows: a light penalty wins
    y_val = (x_val @ w).reshape(-1, 2, 3)
    y_tr = (x_tr @ w + rng.normal(size=(40, 6)) * 0.01).reshape(-1, 2, 3)
    assert choose_ridge_alpha(x_tr, y_tr, x_val, y_val, [0.01, 100.0, 1e4]) == 0.01
    # targets unrelated to the inputs: the heaviest penalty (predict the mean) wins
    y_noise = rng.normal(size=(400, 2, 3))
    assert choose_ridge_alpha(x_tr, rng.normal(size=(40, 2, 3)), x_val, y_noise,
                              [0.01, 100.0, 1e4]) == 1e4


def test_heading_frame_knn_features_ignore_where_and_which_way_and_mirror_exactly():
    from mlfst.evaluation.baselines.predictors import knn_heading_features, mirror_knn_heading
    from mlfst.kinematics import rotate_xy

    rng = np.random.default_rng(1)
    pos = np.cumsum(rng.normal(size=(5, WS, 3)), axis=1)
    vel = rng.normal(size=(5, WS, 3))
    yaw = np.cumsum(rng.normal(size=(5, WS)) * 0.05, axis=1)
    f = knn_heading_features(pos, vel, yaw, HZ)
    a = np.full(5, 1.3)
    turned = knn_heading_features(rotate_xy(pos, a) + 50.0, rotate_xy(vel, a), yaw + 1.3, HZ)
    np.testing.assert_allclose(turned, f, atol=1e-9)
    # the mirror (heading-frame x -> -x, yaw's sense reversed) of a window, built in ENU about
    # the heading at t, has the mirrored features
    c, s = np.cos(yaw[:, -1:, None]), np.sin(yaw[:, -1:, None])

    def flip(v):  # reflect ENU vectors in the plane of the heading frame's y and z axes
        x = c[..., 0] * v[..., 0] + s[..., 0] * v[..., 1]
        out = np.array(v, copy=True)
        out[..., 0] -= 2 * x * c[..., 0]
        out[..., 1] -= 2 * x * s[..., 0]
        return out

    m = knn_heading_features(flip(pos - pos[:, -1:]), flip(vel),
                             2 * yaw[:, -1:] - yaw, HZ)
    np.testing.assert_allclose(m, mirror_knn_heading(f), atol=1e-9)


def test_boosting_predicts_a_known_residual_and_interpolates_between_horizons():
    from mlfst.evaluation.baselines.predictors import (
        boosting_targets,
        fit_boosting,
        predict_boosting,
    )
    from mlfst.kinematics import constant_velocity

    rng = np.random.default_rng(2)
    n, steps = 400, [9, 19, 29]
    feats = rng.uniform(-1, 1, size=(n, 3))
    vel, yaw = rng.normal(size=(n, 3)), rng.uniform(-np.pi, np.pi, n)
    # the residual grows linearly in time with a rate given by the first feature, along the
    # heading frame's y axis
    rate = feats[:, 0]
    resid_h = np.zeros((n, HS, 3))
    resid_h[..., 1] = rate[:, None] * FUTURE_T[None, :]
    from mlfst.kinematics import from_heading

    disp = from_heading(resid_h, yaw) + constant_velocity(vel, HS, HZ)
    targets = boosting_targets(disp, vel, yaw, HZ, steps)
    np.testing.assert_allclose(targets.reshape(n, 3, 3), resid_h[:, steps], atol=1e-9)
    models = fit_boosting(feats, targets, seed=0, max_iter=100)
    pred = predict_boosting(models, feats, vel, yaw, HZ, HS, steps)
    assert np.linalg.norm(pred - disp, axis=-1).mean() < 0.1
    # between the horizons, linear in time: step 15 (1.5 s) halfway between 1 and 2 s
    r = pred - constant_velocity(vel, HS, HZ)
    np.testing.assert_allclose(r[:, 14], (r[:, 9] + r[:, 19]) / 2, atol=1e-9)
