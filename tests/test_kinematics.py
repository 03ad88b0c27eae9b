"""The heading frame, the per-window features and the trajectory targets (mlfst.kinematics):
round trips over random inputs, and the features of rotated, translated and mirrored worlds."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mlfst import kinematics as kin
from synthetic import mirror_world, random_world, rotate_world, translate_world, world_arrays

HZ, WS, HS = 10.0, 12, 8
VALID = [(t, f) for t, f in itertools.product(kin.TARGETS, kin.FRAMES)
         if not (t == "absolute" and f == "heading")]


@pytest.fixture
def default_features(cfg) -> list[str]:
    assert cfg["windows"]["frame"] == "heading"
    return list(cfg["windows"]["features"])


def features_of(world: dict[str, np.ndarray], features: list[str], frame: str = "heading",
                ) -> np.ndarray:
    """The unscaled model inputs of each track's window (its first WS steps)."""
    channels = kin.channels_for(features, frame)
    a = world_arrays(world, channels, WS)
    idx = a["ends"][:, None] + np.arange(-WS + 1, 1)
    return kin.window_features(a["steps"][idx], a["pos"][idx], channels, features)


# The heading frame


def test_rotate_xy_round_trips_and_keeps_lengths_and_up():
    rng = np.random.default_rng(0)
    for shape in [(50, 3), (50, 7, 3), (50, 7, 2), (50, 2, 5, 3)]:
        v = rng.normal(0, 100, shape)
        a = rng.uniform(-10, 10, shape[0])
        r = kin.rotate_xy(v, a)
        np.testing.assert_allclose(kin.rotate_xy(r, -a), v, atol=1e-9)
        np.testing.assert_allclose(np.linalg.norm(r, axis=-1), np.linalg.norm(v, axis=-1),
                                   rtol=1e-12)
        if shape[-1] == 3:
            np.testing.assert_array_equal(r[..., 2], v[..., 2])
        # not the identity
        assert np.abs(r - v).max() > 1.0


def test_to_heading_then_from_heading_is_the_identity_and_the_other_way_round():
    rng = np.random.default_rng(1)
    for _ in range(20):
        n, k = (int(x) for x in rng.integers(1, 40, 2))
        v = rng.normal(0, 30, (n, k, 3))
        yaw = rng.uniform(-4 * np.pi, 4 * np.pi, n)
        np.testing.assert_allclose(kin.from_heading(kin.to_heading(v, yaw), yaw), v, atol=1e-9)
        np.testing.assert_allclose(kin.to_heading(kin.from_heading(v, yaw), yaw), v, atol=1e-9)


def test_the_heading_frame_is_the_body_x_axis_on_the_ground():
    # yaw 90 deg: the body x axis points north; east is then to the right, -y
    yaw = np.array([np.pi / 2, 0.3])
    v = np.array([[1.0, 0.0, 2.0], [np.cos(0.3), np.sin(0.3), 0.0]])
    np.testing.assert_allclose(kin.to_heading(v, yaw), [[0.0, -1.0, 2.0], [1.0, 0.0, 0.0]],
                               atol=1e-12)


def test_pitch_roll_do_not_depend_on_yaw_or_the_quaternions_sign():
    # ZYX Euler angles of a body frame x right, y forward, z up: about y (forward) is the roll,
    # about x (right) the pitch
    rng = np.random.default_rng(2)
    yaw_roll_pitch = np.column_stack([rng.uniform(-np.pi, np.pi, 200),
                                      rng.uniform(-1.2, 1.2, 200), rng.uniform(-2.5, 2.5, 200)])
    q = Rotation.from_euler("ZYX", yaw_roll_pitch).as_quat()
    pitch, roll = kin.pitch_roll(q)
    np.testing.assert_allclose(roll, yaw_roll_pitch[:, 1], atol=1e-9)
    np.testing.assert_allclose(pitch, yaw_roll_pitch[:, 2], atol=1e-9)
    p2, r2 = kin.pitch_roll(-q)
    np.testing.assert_allclose(r2, roll, atol=1e-12)
    np.testing.assert_allclose(p2, pitch, atol=1e-12)


def test_nose_up_is_a_positive_pitch_and_right_side_down_a_positive_roll():
    # the M100's body frame: x right, y forward, z up
    nose_up = Rotation.from_euler("x", 0.2)       # turns forward (y) towards up (z)
    right_down = Rotation.from_euler("y", 0.3)    # turns up (z) towards right (x)
    assert nose_up.apply([0.0, 1.0, 0.0])[2] > 0 and right_down.apply([1.0, 0.0, 0.0])[2] < 0
    pitch, roll = kin.pitch_roll(np.stack([nose_up.as_quat(), right_down.as_quat()]))
    np.testing.assert_allclose(pitch, [0.2, 0.0], atol=1e-12)
    np.testing.assert_allclose(roll, [0.0, 0.3], atol=1e-12)


def test_horizon_steps_and_constant_velocity():
    assert kin.horizon_steps([1, 2, 3], HZ, 30) == {"1s": 9, "2s": 19, "3s": 29}
    with pytest.raises(ValueError, match="outside"):
        kin.horizon_steps([4], HZ, 30)
    cv = kin.constant_velocity(np.array([[1.0, -2.0, 0.5]]), 3, HZ)
    np.testing.assert_allclose(cv[0], [[0.1, -0.2, 0.05], [0.2, -0.4, 0.1], [0.3, -0.6, 0.15]])


# Trajectory targets


@pytest.mark.parametrize(("target", "frame"), VALID)
def test_to_target_then_from_target_round_trips(target, frame):
    rng = np.random.default_rng(3)
    for _ in range(20):
        n, hs = (int(x) for x in rng.integers(1, 30, 2))
        disp = rng.normal(0, 20, (n, hs, 3))
        pos_t, vel_t = rng.normal(0, 300, (n, 3)), rng.normal(0, 8, (n, 3))
        yaw_t = rng.uniform(-10, 10, n)
        y = kin.to_target(disp, pos_t, vel_t, yaw_t, HZ, target, frame)
        np.testing.assert_allclose(kin.from_target(y, pos_t, vel_t, yaw_t, HZ, target, frame),
                                   disp, atol=1e-9)
        pred = rng.normal(0, 20, (n, hs, 3))
        back = kin.from_target(pred, pos_t, vel_t, yaw_t, HZ, target, frame)
        np.testing.assert_allclose(kin.to_target(back, pos_t, vel_t, yaw_t, HZ, target, frame),
                                   pred, atol=1e-9)
        # an error has the same length in the target space as in ENU metres
        np.testing.assert_allclose(np.linalg.norm(pred - y, axis=-1),
                                   np.linalg.norm(back - disp, axis=-1), atol=1e-9)


def test_heading_frame_targets_are_the_enu_ones_turned_by_the_yaw_at_t():
    rng = np.random.default_rng(4)
    disp, vel, yaw = rng.normal(0, 5, (6, 4, 3)), rng.normal(0, 5, (6, 3)), rng.normal(0, 2, 6)
    pos = np.zeros((6, 3))
    for target in ("displacement", "cv_residual"):
        enu = kin.to_target(disp, pos, vel, yaw, HZ, target, "enu")
        np.testing.assert_allclose(kin.to_target(disp, pos, vel, yaw, HZ, target, "heading"),
                                   kin.to_heading(enu, yaw), atol=1e-12)


def test_absolute_target_needs_the_enu_frame_and_unknown_ones_are_refused():
    z = np.zeros((1, 2, 3))
    with pytest.raises(ValueError, match="frame=enu"):
        kin.to_target(z, np.zeros((1, 3)), np.zeros((1, 3)), np.zeros(1), HZ, "absolute",
                      "heading")
    for fn in (kin.to_target, kin.from_target):
        with pytest.raises(ValueError, match=r"windows\.target"):
            fn(z, np.zeros((1, 3)), np.zeros((1, 3)), np.zeros(1), HZ, "velocity", "enu")


# Features


STILL = {"lag_s": 1.0, "speeds_mps": [0.05, 0.2], "change": [0.2, 0.5]}


def _drifting(speed_mps: np.ndarray, ws: int = 30, hz: float = 10.0) -> np.ndarray:
    """(n, WS, 3) positions moving east at each window's steady `speed_mps`."""
    t = np.arange(ws) / hz
    return np.stack([np.outer(speed_mps, t), np.zeros((len(speed_mps), ws)),
                     np.zeros((len(speed_mps), ws))], axis=-1)


def test_a_still_windows_share_of_the_model_runs_from_0_to_1_between_the_two_speeds():
    speeds = np.array([0.0, 0.05, 0.125, 0.2, 3.0])
    np.testing.assert_allclose(kin.still_weight(_drifting(speeds), np.zeros(5), 10.0, STILL),
                               [0.0, 0.0, 0.5, 1.0, 1.0], atol=1e-9)
    # the window's fastest second decides: still but for one second's move of 0.5 m
    jump = _drifting(np.zeros(1))
    jump[0, 20:, 0] = 0.5
    assert kin.still_weight(jump, np.zeros(1), 10.0, STILL)[0] == 1.0


def test_a_still_window_keeps_the_model_where_it_expects_a_change_of_state():
    still = _drifting(np.zeros(4))
    np.testing.assert_allclose(kin.still_weight(still, np.array([0.0, 0.2, 0.35, 0.9]), 10.0,
                                                STILL), [0.0, 0.0, 0.5, 1.0], atol=1e-9)


def test_the_still_fallback_holds_the_last_seconds_drift_and_leaves_a_moving_window_alone():
    past = _drifting(np.array([0.02, 5.0, 0.02]))
    disp = np.full((3, 3, 3), 7.0)           # whatever the model said, at steps 10, 20, 30
    change = np.array([0.0, 0.0, 1.0])       # the third: a take-off announced
    out = kin.with_still_fallback(disp, past, change, [10, 20, 30], 10.0, STILL)
    np.testing.assert_allclose(out[0, :, 0], [0.02, 0.04, 0.06], atol=1e-12)
    np.testing.assert_allclose(out[0, :, 1:], 0.0, atol=1e-12)
    np.testing.assert_array_equal(out[1:], disp[1:])
    assert kin.with_still_fallback(disp, past, change, [10, 20, 30], 10.0, None) is disp
    with pytest.raises(ValueError, match=r"windows\.still"):
        kin.with_still_fallback(disp, past, change, [10], 10.0,
                                {**STILL, "lag_s": 3.0})


def test_channels_for_the_heading_frame_start_with_yaw_and_hold_each_column_once(
        default_features):
    ch = kin.channels_for(default_features, "heading")
    assert ch[0] == "yaw" and len(ch) == len(set(ch))
    assert {"ve", "vn", "vu", *kin.QUAT, "wind_speed", "wind_angle_sin",
            "wind_angle_cos"} <= set(ch)
    assert not {"rel_x", "vel_x", "roll", "wind_x"} & set(ch)  # derived, not stored
    assert kin.channels_for(["rel_e", "rel_u", "ve"], "enu") == ["ve"]
    with pytest.raises(ValueError, match="frame"):
        kin.channels_for(default_features, "ned")


def test_window_features_by_hand():
    # one window of 2 steps, yaw at t = 90 deg (body x north), flying north at 3 m/s, the
    # flow at bearing 90 deg (pointing east: to the right, -y) at 2 m/s; step 0 is 3 m behind
    # along north (-3 along heading x) and 1 m lower
    features = ["rel_x", "rel_y", "rel_z", "vel_x", "vel_y", "vel_z", "yaw_rel_sin",
                "yaw_rel_cos", "wind_x", "wind_y", "rel_e", "battery_current"]
    channels = kin.channels_for(features, "heading")
    col = {"yaw": [np.pi / 2 - 0.5, np.pi / 2], "ve": [0.0, 0.0], "vn": [3.0, 3.0],
           "vu": [0.5, 0.5], "wind_speed": [2.0, 2.0], "wind_angle_sin": [1.0, 1.0],
           "wind_angle_cos": [0.0, 0.0], "battery_current": [7.0, 8.0]}
    steps = np.array([[[col[c][i] for c in channels] for i in range(2)]], np.float32)
    pos = np.array([[[10.0, 17.0, 30.0], [10.0, 20.0, 31.0]]])
    x = kin.window_features(steps, pos, channels, features)
    assert x.shape == (1, 2, len(features)) and x.dtype == np.float32
    want = [[-3.0, 0.0, -1.0, 3.0, 0.0, 0.5, np.sin(-0.5), np.cos(-0.5), 0.0, -2.0, 0.0, 7.0],
            [0.0, 0.0, 0.0, 3.0, 0.0, 0.5, 0.0, 1.0, 0.0, -2.0, 0.0, 8.0]]
    np.testing.assert_allclose(x[0], want, atol=1e-6)


def test_heading_frame_features_do_not_change_when_the_world_turns_or_moves(default_features):
    world = random_world(16, WS + HS, seed=5)
    theta = np.random.default_rng(6).uniform(-np.pi, np.pi, 16)
    x = features_of(world, default_features)
    np.testing.assert_allclose(features_of(rotate_world(world, theta), default_features), x,
                               atol=2e-5)
    offset = np.random.default_rng(7).uniform(-5000, 5000, (16, 3))
    np.testing.assert_allclose(features_of(translate_world(world, offset), default_features), x,
                               atol=2e-5)


def test_relative_change_by_hand():
    level = np.array([[10.0, 20.0, 30.0], [0.0, 0.0, 0.0], [0.3, -0.3, 0.0]])
    np.testing.assert_allclose(kin.relative_change(level, 1.0),
                               [[-1.0, -0.5, 0.0], [0.0, 0.0, 0.0], [0.3, -0.3, 0.0]])


def test_default_features_hold_no_absolute_level(default_features):
    # another pack (current and voltage scaled), a log that starts in the air (height above
    # the first fix offset) and a slow GPS altitude drift under the window leave the default
    # inputs as they are, or as a drift of 3 cm over the window moves the positions
    world = random_world(16, WS + HS, seed=9)
    x = features_of(world, default_features)
    other = {**world, "battery_current": 1.7 * world["battery_current"],
             "battery_voltage": 0.5 * world["battery_voltage"],
             "height": world["height"] - 57.0}
    np.testing.assert_allclose(features_of(other, default_features), x, rtol=1e-5, atol=2e-5)
    assert not set(default_features) & {"height", "battery_current", "battery_voltage", "e",
                                        "n", "u"}
    # but a change of current within the window is seen
    surge = {**world, "battery_current": world["battery_current"] * np.linspace(1, 2, WS + HS)}
    i = default_features.index("battery_current_rel")
    assert np.abs(features_of(surge, default_features)[..., i] - x[..., i]).max() > 0.1


def test_enu_features_do_change_when_the_world_turns():
    # the counterpart: the paper's world-frame features see the rotation
    features = ["rel_e", "rel_n", "ve", "vn", "orientation_z", "wind_angle_sin"]
    world = random_world(16, WS + HS, seed=5)
    theta = np.full(16, 0.7)
    x, rotated = features_of(world, features, "enu"), features_of(rotate_world(world, theta),
                                                                   features, "enu")
    for i, f in enumerate(features):
        assert np.abs(rotated[..., i] - x[..., i]).max() > 0.1, f


# Mirroring


def test_mirror_features_twice_is_the_identity_and_negates_exactly_the_mirror_negates(
        default_features):
    rng = np.random.default_rng(8)
    x = rng.normal(0, 3, (20, WS, len(default_features))).astype(np.float32)
    which = rng.random(20) < 0.5
    which[:2] = True, False
    m = kin.mirror_features(x, default_features, which)
    np.testing.assert_array_equal(kin.mirror_features(m, default_features, which), x)
    np.testing.assert_array_equal(m[~which], x[~which])
    negated = [f in kin.MIRROR_NEGATES for f in default_features]
    assert any(negated) and not all(negated)
    for i, f in enumerate(default_features):
        sign = -1.0 if f in kin.MIRROR_NEGATES else 1.0
        np.testing.assert_array_equal(m[which][..., i], sign * x[which][..., i], err_msg=f)
    assert not np.shares_memory(m, x)  # a copy: the input is left alone


def test_every_default_feature_has_a_mirror_image(default_features):
    assert kin.mirrorable(default_features) == []
    assert not kin.MIRROR_NEGATES & kin.MIRROR_KEEPS


@pytest.mark.parametrize("feature", ["e", "n", "yaw", "wind_angle_sin", "rel_e", "ve"])
def test_world_frame_features_cannot_be_mirrored(default_features, feature):
    features = [*default_features, feature]
    x = np.zeros((2, WS, len(features)), np.float32)
    with pytest.raises(ValueError, match=feature):
        kin.mirror_features(x, features, np.array([True, False]))


def test_a_mirrored_world_has_the_mirrored_features_and_targets(default_features):
    # the physics behind MIRROR_NEGATES: reflect each track in the heading frame of its window's
    # t, and every feature is the original's or its negative, as mirror_features says
    world = random_world(16, WS + HS, seed=9)
    mirrored = mirror_world(world, WS - 1)
    x, xm = features_of(world, default_features), features_of(mirrored, default_features)
    everything = np.ones(16, bool)
    np.testing.assert_allclose(xm, kin.mirror_features(x, default_features, everything),
                               atol=2e-5)
    assert np.abs(xm - x).max() > 0.1  # the mirror is not the identity on these features
    # mirroring the mirrored world gives the world back
    back = mirror_world(mirrored, WS - 1)
    np.testing.assert_allclose(features_of(back, default_features), x, atol=2e-5)
    # the targets: x -> -x in the heading frame
    for target in ("displacement", "cv_residual"):
        y, ym = (targets_of(w, target) for w in (world, mirrored))
        flipped = y.copy()
        flipped[..., kin.MIRROR_AXIS] *= -1
        np.testing.assert_allclose(ym, flipped, atol=1e-6)


def targets_of(world: dict[str, np.ndarray], target: str) -> np.ndarray:
    t = WS - 1
    disp = world["pos"][:, t + 1:t + 1 + HS] - world["pos"][:, t:t + 1]
    return kin.to_target(disp, world["pos"][:, t], world["vel"][:, t], world["yaw"][:, t], HZ,
                         target, "heading")
