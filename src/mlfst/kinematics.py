"""How a drone moves, written once: horizons, the constant-velocity prior, the heading frame, the
per-step physics of every resampled step and the model's per-window input features.

Everything here is a pure function of arrays. Prepare, the windows stage, training, evaluation,
the baselines and the monitor all call it, so the steps and features a model sees offline and in
a live stream are the same arithmetic by construction. Where the monitor advances a fleet one
step at a time, the streaming variant of a rule (`sign_steps`, `unwrap_steps`) sits beside the
whole-segment one (`sign_continuous`, np.unwrap).

The heading frame of a window is the ENU frame turned about the up axis by the drone's yaw at
the window's last step t: x along the body's x axis projected on the ground, y to its left, z up.
A window expressed in it no longer says where on Earth, or which way, the drone flies: rotating a
whole flight about the vertical axis leaves every heading-frame feature unchanged, and
translating it leaves every feature relative to t unchanged.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd
import pymap3d
from scipy.spatial.transform import Rotation

# --------------------------------------------------------------------------------------------
# Horizons and the constant-velocity prior
# --------------------------------------------------------------------------------------------


def steps_ahead(horizon_s: float, hz: float) -> int:
    """How many steps after t a horizon in seconds is (k: k / hz s after t; 1-based, 10 for
    1 s at 10 Hz). Its index among the HS predicted steps is k - 1 (`horizon_steps`)."""
    return int(round(horizon_s * hz))


def horizon_steps(horizons_s: Sequence[float], hz: float, hs: int) -> dict[str, int]:
    """The 0-based index into the HS predicted steps of each horizon (`steps_ahead` - 1), e.g.
    {"1s": 9, "2s": 19, "3s": 29} at 10 Hz."""
    out = {}
    for h in horizons_s:
        k = steps_ahead(h, hz)
        if not 1 <= k <= hs:
            raise ValueError(f"horizon {h} s is step {k}, outside the {hs} predicted steps")
        out[f"{h:g}s"] = k - 1
    return out


def anticipation_steps(anticipate_s: Sequence[float], hz: float, hs: int) -> list[int]:
    """Steps after t of each anticipation horizon (seconds), each within the HS future steps."""
    steps = [int(round(float(a) * hz)) for a in anticipate_s]
    bad = [a for a, k in zip(anticipate_s, steps, strict=True) if not 1 <= k <= hs]
    if bad:
        raise ValueError(f"windows.anticipate_s {list(anticipate_s)}: {bad} s is not between "
                         f"one step and hs / resample_hz = {hs / hz:g} s")
    return steps


def constant_velocity(vel_at_t: np.ndarray, hs: int, hz: float) -> np.ndarray:
    """Displacement (n, HS, 3) holding the velocity at t for every future step 1..HS."""
    dt = np.arange(1, hs + 1) / hz
    return np.asarray(vel_at_t)[:, None, :] * dt[None, :, None]


# --------------------------------------------------------------------------------------------
# The heading frame
# --------------------------------------------------------------------------------------------

FRAMES = ("enu", "heading")


def rotate_xy(vectors: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Vectors (n, ..., 2 or 3) turned counter-clockwise about the up axis by `angle` (n,) rad.

    The third component (up), when there is one, is unchanged. `rotate_xy(v, -a)` undoes it.
    """
    v = np.asarray(vectors)
    a = np.asarray(angle, dtype=np.float64).reshape((-1,) + (1,) * (v.ndim - 2))
    c, s = np.cos(a), np.sin(a)
    out = v.astype(np.result_type(v.dtype, np.float32), copy=True)
    out[..., 0] = c * v[..., 0] - s * v[..., 1]
    out[..., 1] = s * v[..., 0] + c * v[..., 1]
    return out


def to_heading(vectors_enu: np.ndarray, yaw_t: np.ndarray) -> np.ndarray:
    """ENU vectors into each window's heading frame (the frame of its yaw at t)."""
    return rotate_xy(vectors_enu, -np.asarray(yaw_t))


def from_heading(vectors_frame: np.ndarray, yaw_t: np.ndarray) -> np.ndarray:
    """Heading-frame vectors back to ENU."""
    return rotate_xy(vectors_frame, yaw_t)


def pitch_roll(quat_xyzw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pitch and roll (rad) of body-to-ENU quaternions (..., 4): the yaw-free attitude, as ZYX
    Euler angles about the body's x and y axes. The CMU body frame is x right, y forward, z up,
    so the angle about x (nose up) is the pitch and the one about y (right side down) the roll."""
    x, y, z, w = (quat_xyzw[..., i] for i in range(4))
    pitch = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    roll = np.arcsin(np.clip(2.0 * (w * y - z * x), -1.0, 1.0))
    return pitch, roll


# --------------------------------------------------------------------------------------------
# Per-step physics: what prepare (a whole segment) and the monitor (a step at a time, for a
# fleet) compute for every 10 Hz step
# --------------------------------------------------------------------------------------------

QUAT = ("orientation_x", "orientation_y", "orientation_z", "orientation_w")
BODY_VEL = ("velocity_x", "velocity_y", "velocity_z")
# Channels interpolated linearly onto the grid as they are.
LINEAR_CHANNELS = (
    "wind_speed", "battery_voltage", "battery_current",
    "velocity_x", "velocity_y", "velocity_z", "angular_x", "angular_y", "angular_z",
    "linear_acceleration_x", "linear_acceleration_y", "linear_acceleration_z",
)
# What is interpolated onto the grid: the fix, the linear channels, the sign-continuous
# quaternion and the wind angle as its sine and cosine (so that it interpolates across north).
RESAMPLED = ("lat", "lon", "alt", *LINEAR_CHANNELS, *QUAT, "wind_sin", "wind_cos")
# The step columns `step_channels` makes of them, in the order prepare writes them.
STEP_CHANNELS = (
    "lat", "lon", "alt", *LINEAR_CHANNELS, *QUAT, "wind_angle", "wind_angle_sin",
    "wind_angle_cos", "e", "n", "u", "height", "ve", "vn", "vu", "yaw", "yaw_sin", "yaw_cos",
)


def wind_components(angle_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The logged wind angle (degrees) as the sine and cosine that are resampled."""
    wind = np.deg2rad(angle_deg)
    return np.sin(wind), np.cos(wind)


def hemisphere_flips(q: np.ndarray, q_prev: np.ndarray) -> np.ndarray:
    """(N,) bool: quaternions (rows x, y, z, w) in the other hemisphere from the previous ones.

    q and -q are one rotation; interpolating across a sign flip would pass through zero.
    """
    return np.einsum("ij,ij->i", q, q_prev) < 0


def sign_continuous(q: np.ndarray) -> np.ndarray:
    """Flip quaternions (rows x, y, z, w) so consecutive ones lie in the same hemisphere."""
    q = np.asarray(q, dtype=float).copy()
    sign = np.cumprod(np.where(hemisphere_flips(q[1:], q[:-1]), -1.0, 1.0))
    q[1:] *= sign[:, None]
    return q


def sign_steps(q: np.ndarray, q_prev: np.ndarray, sign_prev: np.ndarray) -> np.ndarray:
    """`sign_continuous` one row on, for many chains at once: the sign (+-1) of each new row,
    from the previous row as logged and the sign the chain gave it."""
    return np.where(hemisphere_flips(q, q_prev), -sign_prev, sign_prev)


def rotate_body_to_enu(quat_xyzw: np.ndarray, body: np.ndarray) -> np.ndarray:
    """Body-frame vectors to ENU with the orientation quaternion (body to world)."""
    return Rotation.from_quat(quat_xyzw).apply(body)


def raw_yaw(quat_xyzw: np.ndarray) -> np.ndarray:
    """Rotation about the up axis (rad) in (-pi, pi]."""
    return Rotation.from_quat(quat_xyzw).as_euler("ZYX")[:, 0]


def yaw_enu(quat_xyzw: np.ndarray) -> np.ndarray:
    """Rotation about the up axis (rad), unwrapped so that yaw rate is a plain difference."""
    return np.unwrap(raw_yaw(quat_xyzw))


def unwrap_steps(prev_raw: np.ndarray, raw: np.ndarray, correction: np.ndarray) -> np.ndarray:
    """np.unwrap one sample on, for many chains at once: the running corrections to add."""
    dd = raw - prev_raw
    ddmod = np.mod(dd + math.pi, 2 * math.pi) - math.pi
    ddmod = np.where((ddmod == -math.pi) & (dd > 0), math.pi, ddmod)
    return np.where(np.abs(dd) < math.pi, correction, correction + ddmod - dd)


def step_channels(grid: Mapping[str, np.ndarray], origin: Sequence[Any],
                  unwrap: Callable[[np.ndarray], np.ndarray] = np.unwrap,
                  ) -> dict[str, np.ndarray]:
    """The STEP_CHANNELS of resampled steps (`grid`: the RESAMPLED channels on the grid).

    The quaternion is renormalised; ENU (e, n, u; height = u) is relative to `origin` (lat, lon,
    alt: scalars, or one per step); the body velocity is rotated to ENU; `unwrap` makes the
    yaw continuous: np.unwrap over a whole segment (prepare), or each drone's chain carried on
    (the monitor).
    """
    out = {c: grid[c] for c in ("lat", "lon", "alt", *LINEAR_CHANNELS)}
    q = np.column_stack([grid[c] for c in QUAT])
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    out.update(dict(zip(QUAT, q.T, strict=True)))
    wind = np.arctan2(grid["wind_sin"], grid["wind_cos"])
    out["wind_angle"] = np.rad2deg(wind) % 360.0
    out["wind_angle_sin"], out["wind_angle_cos"] = np.sin(wind), np.cos(wind)
    lat0, lon0, alt0 = origin
    e, n, u = pymap3d.geodetic2enu(out["lat"], out["lon"], out["alt"], lat0, lon0, alt0)
    out["e"], out["n"], out["u"], out["height"] = e, n, u, u
    vel = rotate_body_to_enu(q, np.column_stack([out[c] for c in BODY_VEL]))
    out["ve"], out["vn"], out["vu"] = vel.T
    yaw = unwrap(raw_yaw(q))
    out["yaw"], out["yaw_sin"], out["yaw_cos"] = yaw, np.sin(yaw), np.cos(yaw)
    return out


# --------------------------------------------------------------------------------------------
# Per-window input features
# --------------------------------------------------------------------------------------------

# Step columns relative to the flight's first fix (the ENU origin): as features taken as they
# are, they say where the drone is from where its log starts (take-off, when it starts on the
# ground). The features relative to t (rel_*) do not depend on the origin.
ORIGIN_RELATIVE = frozenset({"e", "n", "u", "height"})

# Features computed per window: the per-step columns (channels) each one is made of. The
# positions (e, n, u) travel beside the channels, in float64. A feature not named here is a
# channel of the labelled steps taken as it is (battery, body-frame rates and accelerations,
# height, or the world-frame columns of the paper's variant).
DERIVED: dict[str, tuple[str, ...]] = {
    # position relative to t: in the heading frame, or in ENU (the paper's variant)
    "rel_x": ("yaw",), "rel_y": ("yaw",), "rel_z": (),
    "rel_e": (), "rel_n": (), "rel_u": (),
    # velocity in the heading frame
    "vel_x": ("ve", "vn", "yaw"), "vel_y": ("ve", "vn", "yaw"), "vel_z": ("vu",),
    # yaw relative to the yaw at t
    "yaw_rel_sin": ("yaw",), "yaw_rel_cos": ("yaw",),
    # attitude without its yaw
    "pitch": QUAT, "roll": QUAT,
    # the anemometer's flow (a compass bearing) as a vector in the heading frame
    "wind_x": ("wind_speed", "wind_angle_sin", "wind_angle_cos", "yaw"),
    "wind_y": ("wind_speed", "wind_angle_sin", "wind_angle_cos", "yaw"),
    # the battery's change over the window relative to its mean level: throttle changes, free
    # of the pack's and the airframe's absolute level (a scaled current gives the same feature)
    "battery_current_rel": ("battery_current",), "battery_voltage_rel": ("battery_voltage",),
}

# Features that change sign when a window is mirrored in the heading frame's y-z plane (x -> -x,
# the body's x axis with it). The M100 flies along its body's y axis, so this mirror swaps left
# and right and keeps ahead ahead. Under it the yaw and the roll reverse their sense and the
# pitch keeps it. The logged rates and accelerations are in another body frame, FRD (x forward,
# y right, z down, as in PX4 and ArduPilot): the mirror flips its y axis, so the lateral
# acceleration changes sign and, angular velocity being a pseudovector, the roll and yaw rates.
MIRROR_NEGATES = frozenset({
    "rel_x", "vel_x", "wind_x", "yaw_rel_sin", "roll", "angular_x", "angular_z",
    "linear_acceleration_y",
})
# Features whose mirror image is themselves.
MIRROR_KEEPS = frozenset({
    "rel_y", "rel_z", "vel_y", "vel_z", "yaw_rel_cos", "wind_y", "pitch", "angular_y",
    "linear_acceleration_x", "linear_acceleration_z", "height", "wind_speed",
    "battery_voltage", "battery_current", "battery_current_rel", "battery_voltage_rel",
    # the flight plan (parameters.csv): planned cruise speed, altitude and payload
    "speed", "altitude", "payload",
})
MIRROR_AXIS = 0  # the heading-frame axis a mirror negates (of the trajectory target too)
# Below these mean levels a window's battery reads as idle (a log without a battery monitor
# logs 0): its relative change is taken against the floor, so noise about zero stays small.
CURRENT_FLOOR_A = 1.0
VOLTAGE_FLOOR_V = 1.0


def relative_change(level: np.ndarray, floor: float) -> np.ndarray:
    """(B, WS) a level's change from its value at t (the last step), over the window's mean
    magnitude (at least `floor`): unchanged when the level is scaled, zero when it is constant."""
    scale = np.maximum(np.abs(level).mean(axis=1, keepdims=True), floor)
    return (level - level[:, -1:]) / scale


def channels_for(features: Sequence[str], frame: str) -> list[str]:
    """The per-step columns that the features (and, in the heading frame, the frame) need."""
    if frame not in FRAMES:
        raise ValueError(f"windows.frame must be one of {', '.join(FRAMES)}, got '{frame}'")
    need: list[str] = ["yaw"] if frame == "heading" else []
    for f in features:
        need += DERIVED.get(f, (f,))
    return list(dict.fromkeys(need))


def mirrorable(features: Sequence[str]) -> list[str]:
    """The features that have no mirror image (empty when the whole window can be mirrored)."""
    return [f for f in features if f not in MIRROR_NEGATES | MIRROR_KEEPS]


def window_features(steps: np.ndarray, pos: np.ndarray, channels: Sequence[str],
                    features: Sequence[str]) -> np.ndarray:
    """Unscaled model inputs (B, WS, F) of windows of per-step channels (B, WS, C) and ENU
    positions (B, WS, 3); the last step of each window is its time t."""
    col = {name: steps[..., i] for i, name in enumerate(channels)}
    pos = np.asarray(pos, dtype=np.float64)
    rel = pos - pos[:, -1:, :]
    cache: dict[str, np.ndarray] = {}

    def yaw_t() -> np.ndarray:
        return np.asarray(col["yaw"][:, -1], dtype=np.float64)

    def rel_frame() -> np.ndarray:
        if "rel_frame" not in cache:
            cache["rel_frame"] = to_heading(rel, yaw_t())
        return cache["rel_frame"]

    def vel_frame() -> np.ndarray:
        if "vel_frame" not in cache:
            v = np.stack([col["ve"], col["vn"]], axis=-1).astype(np.float64)
            cache["vel_frame"] = to_heading(v, yaw_t())
        return cache["vel_frame"]

    def wind_frame() -> np.ndarray:
        if "wind_frame" not in cache:
            # a bearing b (clockwise from north) points along east sin b, north cos b
            speed = np.asarray(col["wind_speed"], dtype=np.float64)
            v = np.stack([speed * col["wind_angle_sin"], speed * col["wind_angle_cos"]], axis=-1)
            cache["wind_frame"] = to_heading(v, yaw_t())
        return cache["wind_frame"]

    def attitude() -> tuple[np.ndarray, np.ndarray]:
        if "pitch" not in cache:
            q = np.stack([col[c] for c in QUAT], axis=-1).astype(np.float64)
            cache["pitch"], cache["roll"] = pitch_roll(q)
        return cache["pitch"], cache["roll"]

    def yaw_rel() -> np.ndarray:
        return np.asarray(col["yaw"], dtype=np.float64) - yaw_t()[:, None]

    def level_rel(name: str, floor: float) -> np.ndarray:
        return relative_change(np.asarray(col[name], dtype=np.float64), floor)

    compute = {
        "rel_x": lambda: rel_frame()[..., 0], "rel_y": lambda: rel_frame()[..., 1],
        "rel_z": lambda: rel[..., 2],
        "rel_e": lambda: rel[..., 0], "rel_n": lambda: rel[..., 1], "rel_u": lambda: rel[..., 2],
        "vel_x": lambda: vel_frame()[..., 0], "vel_y": lambda: vel_frame()[..., 1],
        "vel_z": lambda: col["vu"],
        "yaw_rel_sin": lambda: np.sin(yaw_rel()), "yaw_rel_cos": lambda: np.cos(yaw_rel()),
        "pitch": lambda: attitude()[0], "roll": lambda: attitude()[1],
        "wind_x": lambda: wind_frame()[..., 0], "wind_y": lambda: wind_frame()[..., 1],
        "battery_current_rel": lambda: level_rel("battery_current", CURRENT_FLOOR_A),
        "battery_voltage_rel": lambda: level_rel("battery_voltage", VOLTAGE_FLOOR_V),
    }
    out = np.empty((*steps.shape[:2], len(features)), dtype=np.float32)
    for i, f in enumerate(features):
        out[..., i] = compute[f]() if f in compute else col[f]
    return out


def mirror_features(x: np.ndarray, features: Sequence[str], which: np.ndarray) -> np.ndarray:
    """Windows (B, WS, F) of unscaled features, mirrored (x -> -x) where `which` (B,) is true."""
    bad = mirrorable(features)
    if bad:
        raise ValueError(f"feature(s) {bad} have no mirror image: mirroring needs heading-frame "
                         "features only (turn windows.augment.mirror off for this feature set)")
    sign = np.where([f in MIRROR_NEGATES for f in features], -1.0, 1.0).astype(np.float32)
    out = x.copy()
    out[which] *= sign
    return out


# --------------------------------------------------------------------------------------------
# Trajectory targets
# --------------------------------------------------------------------------------------------

TARGETS = ("displacement", "cv_residual", "absolute")


def to_target(disp_enu: np.ndarray, pos_t: np.ndarray, vel_t: np.ndarray, yaw_t: np.ndarray,
              hz: float, target: str, frame: str) -> np.ndarray:
    """Future displacements from t (n, HS, 3, ENU metres) into what the trajectory head learns.

    displacement: the displacement itself; cv_residual: the displacement minus the constant-
    velocity extrapolation from t; absolute: the position relative to take-off (the paper's,
    ENU only). In the heading frame both are turned into the frame of the yaw at t. Every space
    is a rotation and a shift of the displacement, so an error has the same length in all.
    """
    disp = np.asarray(disp_enu, dtype=np.float64)
    if target == "absolute":
        if frame != "enu":
            raise ValueError("windows.target=absolute is a position on the route: it needs "
                             "windows.frame=enu")
        return disp + np.asarray(pos_t, dtype=np.float64)[:, None, :]
    if target not in TARGETS:
        raise ValueError(f"windows.target must be one of {', '.join(TARGETS)}, got '{target}'")
    if target == "cv_residual":
        disp = disp - constant_velocity(np.asarray(vel_t, np.float64), disp.shape[1], hz)
    return to_heading(disp, yaw_t) if frame == "heading" else disp


def from_target(pred: np.ndarray, pos_t: np.ndarray, vel_t: np.ndarray, yaw_t: np.ndarray,
                hz: float, target: str, frame: str) -> np.ndarray:
    """The inverse of `to_target`: predictions back to ENU displacements from t (metres)."""
    pred = np.asarray(pred, dtype=np.float64)
    if target == "absolute":
        return pred - np.asarray(pos_t, dtype=np.float64)[:, None, :]
    if target not in TARGETS:
        raise ValueError(f"windows.target must be one of {', '.join(TARGETS)}, got '{target}'")
    disp = from_heading(pred, yaw_t) if frame == "heading" else pred
    if target == "cv_residual":
        disp = disp + constant_velocity(np.asarray(vel_t, np.float64), disp.shape[1], hz)
    return disp


def last_step(arrays: Mapping[str, np.ndarray], ends: np.ndarray,
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Position, velocity (ENU) and yaw at t of the windows ending at `ends`."""
    return (np.asarray(arrays["pos"][ends], np.float64), np.asarray(arrays["vel"][ends],
                                                                    np.float64),
            np.asarray(arrays["yaw"][ends], np.float64))


# --------------------------------------------------------------------------------------------
# A still window: the last second's drift instead of a departure
# --------------------------------------------------------------------------------------------

def still_weight(past_pos: np.ndarray, change: np.ndarray, hz: float,
                 still: Mapping[str, Any]) -> np.ndarray:
    """(n,) the model's share of each window's prediction: 1 but in a still window whose
    states the model expects to stay as they are.

    A window's speed here is the largest distance its positions `past_pos` (n, WS, 3) move
    in `still["lag_s"]` seconds, over that time; by it the share runs linearly from 0 at
    `still["speeds_mps"][0]` to 1 at `[1]`. Positions, not the velocity channel: in a hover the
    logged velocity wanders by tenths of a metre per second while GPS barely moves. By
    `change` (n,), the model's expected change of state (`regions.change_score`), the share
    runs from 0 at `still["change"][0]` to 1 at `[1]`, and the larger of the two is taken: a
    still drone that spins up to take off announces it (the anticipation head reads the
    throttle), and the model's prediction is kept."""
    lag = steps_ahead(float(still["lag_s"]), hz)
    pos = np.asarray(past_pos, np.float64)
    (low, high), (c_low, c_high) = ((float(a), float(b)) for a, b in
                                    (still["speeds_mps"], still["change"]))
    if not 0 < lag < pos.shape[1] or not 0 <= low < high or not 0 <= c_low < c_high:
        raise ValueError(f"windows.still needs 0 < lag_s < the window, 0 <= speeds_mps[0] < "
                         f"speeds_mps[1] and 0 <= change[0] < change[1], got {dict(still)} "
                         f"for a window of {pos.shape[1]} steps")
    speed = (np.linalg.norm(pos[:, lag:] - pos[:, :-lag], axis=-1) * hz / lag).max(axis=1)
    by_change = (np.asarray(change, np.float64) - c_low) / (c_high - c_low)
    return np.clip(np.maximum((speed - low) / (high - low), by_change), 0.0, 1.0)


def with_still_fallback(disp: np.ndarray, past_pos: np.ndarray, change: np.ndarray,
                        steps: Sequence[int], hz: float,
                        still: Mapping[str, Any] | None) -> np.ndarray:
    """ENU displacements `disp` (n, K, 3) at the future `steps` (1-based, K of them), blended
    in a still window (`still_weight`) toward the last `lag_s` seconds' drift held on.

    Why: R1's hovers all end in a departure, so from a still window the model predicts the
    departure R1's mission script had next, where nothing in the window announces it. The drift
    of the last second is what a still drone's GPS position does next (measured on the
    validation and calibration flights and the held hovers built from them: BENCHMARKS.md).
    `still` None: `disp` as it is."""
    if still is None:
        return disp
    pos = np.asarray(past_pos, np.float64)
    share = still_weight(pos, change, hz, still)[:, None, None]
    lag = steps_ahead(float(still["lag_s"]), hz)
    drift = (pos[:, -1] - pos[:, -1 - lag]) / lag        # metres per step
    held = drift[:, None, :] * np.asarray(steps, np.float64)[None, :, None]
    return share * disp + (1.0 - share) * held


# --------------------------------------------------------------------------------------------
# A whole flight turned about the vertical axis, or mirrored
# --------------------------------------------------------------------------------------------

BODY_MIRROR = {  # body-frame channels under the mirror x -> -x (body x axis too)
    # the velocity is in the quaternion's body frame (x right, y forward, z up)
    "velocity_x": -1.0,
    # the rates and accelerations are FRD (x forward, y right, z down): its y axis flips, and
    # angular velocity, a pseudovector, flips its other two components
    "linear_acceleration_y": -1.0, "angular_x": -1.0, "angular_z": -1.0,
}


def turn_columns(cols: Mapping[str, np.ndarray], angle: float, mirror: bool = False,
                 ) -> dict[str, np.ndarray]:
    """`turn_flight` on a flight's columns as arrays (name -> (n,) array): the same columns,
    those that turn or mirror replaced, `yaw_sin` and `yaw_cos` added where missing. The pure
    core that `turn_flight` and the hover hold's blocks (`data.streams.held`) share."""
    out = dict(cols)
    sign = -1.0 if mirror else 1.0
    for e, n in (("e", "n"), ("ve", "vn")):
        east = sign * np.asarray(out[e], np.float64)
        turned = rotate_xy(np.column_stack([east, np.asarray(out[n], np.float64)]),
                           np.full(1, angle))
        out[e], out[n] = turned[:, 0], turned[:, 1]
    yaw = angle + sign * np.asarray(out["yaw"], np.float64)
    out["yaw"], out["yaw_sin"], out["yaw_cos"] = yaw, np.sin(yaw), np.cos(yaw)
    # the mirror M R M of a rotation R (M = diag(-1, 1, 1)) has the quaternion (x, -y, -z, w)
    q = np.column_stack([np.asarray(out[c], np.float64) for c in QUAT])
    if mirror:
        q = q * np.array([1.0, -1.0, -1.0, 1.0])
    q = (Rotation.from_euler("z", angle) * Rotation.from_quat(q)).as_quat()
    for i, c in enumerate(QUAT):
        out[c] = q[:, i]
    # a compass bearing b points along (sin b, cos b) (east, north): the mirror negates the
    # sine, and a counter-clockwise turn by `angle` lowers the bearing by it
    bearing = np.arctan2(sign * np.asarray(out["wind_angle_sin"], np.float64),
                         np.asarray(out["wind_angle_cos"], np.float64)) - angle
    out["wind_angle_sin"], out["wind_angle_cos"] = np.sin(bearing), np.cos(bearing)
    if "wind_angle" in out:
        out["wind_angle"] = np.rad2deg(bearing) % 360.0
    if mirror:
        for col, s in BODY_MIRROR.items():
            if col in out:
                out[col] = s * np.asarray(out[col])
    return out


def turn_flight(steps: pd.DataFrame, angle: float, mirror: bool = False) -> pd.DataFrame:
    """The flight of `steps` (prepared or labelled columns) mirrored in the east axis's normal
    plane (east -> -east, with the body's x axis) when `mirror`, then turned counter-clockwise
    by `angle` (rad) about the vertical axis through its take-off point (the ENU origin).

    A physically consistent flight: ENU positions and velocities, yaw, the attitude quaternion,
    the wind bearing and the body-frame channels all move together, so that its heading-frame
    features are those of the original (mirrored: `mirror_features` of them). Labels, the
    airborne flag and everything else stay as they are. Latitude and longitude are dropped:
    the turned flight is not on the same ground.
    """
    kept = steps.drop(columns=[c for c in ("lat", "lon") if c in steps.columns])
    cols = turn_columns({c: kept[c].to_numpy() for c in kept.columns}, angle, mirror)
    return pd.DataFrame(cols, index=kept.index)
