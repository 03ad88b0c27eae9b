"""Synthetic flights in the CMU per-flight format: a triangular route with known states.

The drone idles on the ground, ascends, flies three straight legs of a triangle (turning in
place before each), and descends; rows come at irregular 0.1 / 0.2 s steps as in the real data.
`true_state` gives the state that generated each row, for checking the labelling rule.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import pymap3d
from scipy.spatial.transform import Rotation

from mlfst.data.schema import FLIGHT_COLUMNS, PARAMETER_COLUMNS

ORIGIN = (40.4590233, -79.7827988, 267.9)  # lat, lon, alt of the CMU take-off site


@dataclass(frozen=True)
class Phase:
    state: str            # IDLE-HOVER, ASCEND, TURN, HMSL, DESCEND
    seconds: float
    ground: bool = False  # motors off, on the ground


def triangle_plan(speed: float, altitude: float, leg_m: float) -> list[Phase]:
    climb, sink, yaw_rate = 2.0, 1.5, 30.0
    plan = [Phase("IDLE-HOVER", 6.0, ground=True), Phase("ASCEND", altitude / climb),
            Phase("IDLE-HOVER", 3.0)]
    for turn_deg in (60.0, 120.0, 120.0):
        plan += [Phase("TURN", turn_deg / yaw_rate), Phase("HMSL", leg_m / speed),
                 Phase("IDLE-HOVER", 2.0)]
    plan += [Phase("DESCEND", altitude / sink), Phase("IDLE-HOVER", 6.0, ground=True)]
    return plan


def irregular_times(duration: float, rng: np.random.Generator) -> np.ndarray:
    """0.1 and 0.2 s steps in equal shares on a 0.01 s clock, like the CMU logs."""
    steps = rng.choice([0.1, 0.2], size=int(duration / 0.15) + 10)
    t = np.round(np.concatenate([[0.0], np.cumsum(steps)]), 2)
    return t[t <= duration]


def make_flight(seed: int = 0, speed: float = 6.0, altitude: float = 25.0, leg_m: float = 60.0,
                gap_at_s: float | None = None, gap_s: float = 0.0,
                ) -> tuple[pd.DataFrame, np.ndarray]:
    """One flight (the 21 CMU columns) and the true state of each row.

    With `gap_at_s`, rows in (gap_at_s, gap_at_s + gap_s) are removed: a logging gap.
    """
    rng = np.random.default_rng(seed)
    plan = triangle_plan(speed, altitude, leg_m)
    bounds = np.cumsum([0.0] + [p.seconds for p in plan])
    t = irregular_times(bounds[-1] - 1e-9, rng)
    phase = np.clip(np.searchsorted(bounds, t, side="right") - 1, 0, len(plan) - 1)
    # Integrate the commanded motion on a fine clock, then sample it at the row times.
    fine = np.arange(0.0, bounds[-1], 0.01)
    fphase = np.clip(np.searchsorted(bounds, fine, side="right") - 1, 0, len(plan) - 1)
    heading = np.zeros(len(fine))       # direction of travel, rad from east
    vel = np.zeros((len(fine), 3))
    h = np.deg2rad(90.0)
    turns = iter((60.0, 120.0, 120.0))
    turn_rate = 0.0
    for i, k in enumerate(fphase):
        p = plan[k]
        if p.state == "TURN" and (i == 0 or fphase[i - 1] != k):
            turn_rate = np.deg2rad(next(turns)) / p.seconds
        if p.state == "TURN":
            h += turn_rate * 0.01
        heading[i] = h
        if p.state == "ASCEND":
            vel[i] = (0, 0, 2.0)
        elif p.state == "DESCEND":
            vel[i] = (0, 0, -1.5)
        elif p.state == "HMSL":
            vel[i] = (speed * np.cos(h), speed * np.sin(h), 0)
    pos = np.cumsum(vel * 0.01, axis=0)
    idx = np.minimum(np.round(t / 0.01).astype(int), len(fine) - 1)
    enu, v_enu, hd = pos[idx], vel[idx], heading[idx]
    yaw = hd - np.pi / 2  # the vehicle flies along its body +y axis
    rot = Rotation.from_euler("z", yaw[:, None])
    quat = rot.as_quat()  # x, y, z, w
    quat[rng.random(len(quat)) < 0.05] *= -1  # the logs flip the quaternion's sign now and then
    v_body = rot.inv().apply(v_enu)
    lat, lon, alt = pymap3d.enu2geodetic(enu[:, 0], enu[:, 1], enu[:, 2], *ORIGIN)
    ground = np.array([plan[k].ground for k in phase])
    yaw_rate = np.gradient(np.unwrap(yaw), t)
    n = len(t)
    df = pd.DataFrame({
        "time": t,
        "wind_speed": 2.0 + 0.3 * rng.standard_normal(n),
        "wind_angle": (130.0 + 10 * rng.standard_normal(n)) % 360,
        "battery_voltage": np.linspace(24.5, 22.0, n),
        "battery_current": np.where(ground, 0.05, 20.0) + 0.2 * rng.standard_normal(n),
        "position_x": lon, "position_y": lat, "position_z": alt,
        "orientation_x": quat[:, 0], "orientation_y": quat[:, 1],
        "orientation_z": quat[:, 2], "orientation_w": quat[:, 3],
        "velocity_x": v_body[:, 0], "velocity_y": v_body[:, 1], "velocity_z": v_body[:, 2],
        "angular_x": 0.01 * rng.standard_normal(n), "angular_y": 0.01 * rng.standard_normal(n),
        "angular_z": yaw_rate,
        "linear_acceleration_x": 0.1 * rng.standard_normal(n),
        "linear_acceleration_y": 0.1 * rng.standard_normal(n),
        "linear_acceleration_z": -9.81 + 0.1 * rng.standard_normal(n),
    })[list(FLIGHT_COLUMNS)]
    states = np.array([plan[k].state for k in phase])
    if gap_at_s is not None:
        keep = ~((t > gap_at_s) & (t < gap_at_s + gap_s))
        df, states = df[keep].reset_index(drop=True), states[keep]
    return df, states


def write_dataset(root: Path, n_flights: int = 6, first_id: int = 1, gap_flight: int | None = None,
                  ground_tests: int = 0) -> Path:
    """root/flights/<id>.csv and root/parameters.csv, route R1 (plus A1 ground tests at 0,0,0)."""
    flights = root / "flights"
    flights.mkdir(parents=True, exist_ok=True)
    rows = []
    speeds = (4.0, 6.0, 8.0, 10.0)
    for i in range(n_flights):
        fid = first_id + i
        speed = speeds[i % len(speeds)]
        gap = {"gap_at_s": 40.0, "gap_s": 2.5} if gap_flight == fid else {}
        df, _ = make_flight(seed=fid, speed=speed, altitude=25.0 + 5 * (i % 3), **gap)
        df.to_csv(flights / f"{fid}.csv", index=False)
        rows.append((fid, speed, 0.0, 25, "2019-05-06", "15:56", "R1"))
    for j in range(ground_tests):
        fid = first_id + n_flights + j
        df, _ = make_flight(seed=fid)
        df[["position_x", "position_y", "position_z"]] = 0.0
        df.to_csv(flights / f"{fid}.csv", index=False)
        rows.append((fid, 0.0, 0.0, 0, "2019-05-06", "15:56", "A1"))
    pd.DataFrame(rows, columns=list(PARAMETER_COLUMNS)).to_csv(root / "parameters.csv",
                                                                index=False)
    return root


# --------------------------------------------------------------------------------------------
# Hand-made worlds for the heading-frame tests: windows of every per-step channel, which can be
# rotated about the vertical axis, translated, or mirrored in a window's heading frame exactly.
# --------------------------------------------------------------------------------------------

BODY_VECTORS = ("angular", "linear_acceleration")


def random_world(n: int, steps: int, seed: int = 0) -> dict[str, np.ndarray]:
    """`n` independent tracks of `steps` 10 Hz steps: ENU positions and velocities, a body-to-ENU
    attitude (yaw, roll about the body's forward y axis, pitch about its right x axis), the
    anemometer's flow (speed, compass bearing), body-frame rates and accelerations (FRD: x
    forward, y right, z down), height and battery. Step `ws - 1` of a track is a window's t."""
    rng = np.random.default_rng(seed)
    acc = rng.normal(0.0, 1.0, (n, steps, 3)) * [1.0, 1.0, 0.3]
    vel = rng.normal(0.0, 4.0, (n, 1, 3)) * [1.0, 1.0, 0.3] + np.cumsum(acc * 0.1, axis=1)
    pos = rng.uniform(-300.0, 300.0, (n, 1, 3)) + np.cumsum(vel * 0.1, axis=1)
    yaw = rng.uniform(-np.pi, np.pi, (n, 1)) + np.cumsum(rng.normal(0, 0.08, (n, steps)), axis=1)
    roll, pitch = rng.normal(0.0, 0.15, (2, n, steps))
    quat = Rotation.from_euler("ZYX", np.stack([yaw, roll, pitch], -1).reshape(-1, 3)).as_quat()
    return {
        "pos": pos, "vel": vel, "yaw": yaw, "quat": quat.reshape(n, steps, 4),
        "wind_speed": rng.uniform(0.5, 6.0, (n, steps)),
        "wind_bearing": rng.uniform(0, 2 * np.pi, (n, 1)) + rng.normal(0, 0.2, (n, steps)),
        "angular": rng.normal(0.0, 0.3, (n, steps, 3)),
        "linear_acceleration": rng.normal(0.0, 1.0, (n, steps, 3)) + np.array([0.0, 0.0, -9.81]),
        "height": pos[..., 2] - pos[:, :1, 2] + 20.0,
        "battery_voltage": rng.uniform(22.0, 25.0, (n, steps)),
        "battery_current": rng.uniform(0.0, 30.0, (n, steps)),
    }


def _rz(angle: np.ndarray) -> np.ndarray:
    """(n, 3, 3) rotations about the up axis."""
    c, s = np.cos(angle), np.sin(angle)
    out = np.zeros((len(angle), 3, 3))
    out[:, 0, 0], out[:, 0, 1], out[:, 1, 0], out[:, 1, 1], out[:, 2, 2] = c, -s, s, c, 1.0
    return out


def _apply(m: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Per-track matrices (n, 3, 3) applied to per-step vectors (n, steps, 3)."""
    return np.einsum("nij,nsj->nsi", m, v)


def rotate_world(world: dict[str, np.ndarray], theta: np.ndarray) -> dict[str, np.ndarray]:
    """Every track turned counter-clockwise about the ENU origin's up axis by theta (n,) rad:
    positions and velocities rotate, the yaw grows by theta, the wind's compass bearing
    (clockwise from north) shrinks by it, the attitude is pre-multiplied by the z-rotation and
    the body-frame channels are unchanged."""
    n, steps = world["yaw"].shape
    rz = _rz(theta)
    quat = (Rotation.from_matrix(np.repeat(rz, steps, axis=0))
            * Rotation.from_quat(world["quat"].reshape(-1, 4))).as_quat()
    return {**world, "pos": _apply(rz, world["pos"]), "vel": _apply(rz, world["vel"]),
            "yaw": world["yaw"] + theta[:, None],
            "wind_bearing": world["wind_bearing"] - theta[:, None],
            "quat": quat.reshape(n, steps, 4)}


def translate_world(world: dict[str, np.ndarray], offset: np.ndarray) -> dict[str, np.ndarray]:
    """Every track's positions moved by offset (n, 3) metres; nothing else changes."""
    return {**world, "pos": world["pos"] + offset[:, None, :]}


def mirror_world(world: dict[str, np.ndarray], t: int) -> dict[str, np.ndarray]:
    """Each track reflected in the vertical plane through its position at step t that holds the
    heading frame's y axis (x -> -x in the frame of the yaw at t). The reflected drone keeps a
    right-handed body frame by negating its body x axis: attitude R -> M R D with M the world
    reflection and D = diag(-1, 1, 1). The logged rates and accelerations are FRD (x forward,
    y right, z down), whose y axis is the one that flips: with F = diag(1, -1, 1), body vectors
    a -> F a and body rates (a pseudovector) w -> -F w. The yaw relative to t and the roll
    change sign, the pitch does not."""
    n, steps = world["yaw"].shape
    yaw_t = world["yaw"][:, t]
    d = np.diag([-1.0, 1.0, 1.0])
    frd = np.diag([1.0, -1.0, 1.0])
    m = _rz(yaw_t) @ d @ _rz(-yaw_t)
    pos_t = world["pos"][:, t:t + 1]
    r = Rotation.from_quat(world["quat"].reshape(-1, 4)).as_matrix().reshape(n, steps, 3, 3)
    r_mirror = np.einsum("nij,nsjk,kl->nsil", m, r, d)
    bearing = world["wind_bearing"]
    flow = np.stack([np.sin(bearing), np.cos(bearing), np.zeros_like(bearing)], axis=-1)
    flow = _apply(m, flow)
    quat = Rotation.from_matrix(r_mirror.reshape(-1, 3, 3)).as_quat().reshape(n, steps, 4)
    return {**world, "pos": pos_t + _apply(m, world["pos"] - pos_t),
            "vel": _apply(m, world["vel"]), "yaw": 2 * yaw_t[:, None] - world["yaw"],
            "quat": quat, "wind_bearing": np.arctan2(flow[..., 0], flow[..., 1]),
            "angular": -world["angular"] @ frd,
            "linear_acceleration": world["linear_acceleration"] @ frd}


def world_channel(world: dict[str, np.ndarray], name: str) -> np.ndarray:
    """One per-step column (n, steps) of the labelled steps, from a world."""
    axes = {"_x": 0, "_y": 1, "_z": 2}
    if name in ("ve", "vn", "vu"):
        return world["vel"][..., ("ve", "vn", "vu").index(name)]
    if name.startswith("orientation_"):
        return world["quat"][..., "xyzw".index(name[-1])]
    if name == "wind_angle_sin":
        return np.sin(world["wind_bearing"])
    if name == "wind_angle_cos":
        return np.cos(world["wind_bearing"])
    for vec in BODY_VECTORS:
        if name.startswith(vec + "_") and name[len(vec):] in axes:
            return world[vec][..., axes[name[len(vec):]]]
    if name in ("e", "n", "u"):
        return world["pos"][..., "enu".index(name)]
    return world[name]


def world_arrays(world: dict[str, np.ndarray], channels: list[str], ws: int,
                 ) -> dict[str, np.ndarray]:
    """A split's step arrays (steps, pos, vel, yaw) of the tracks laid end to end, and `ends`:
    one window per track, ending at its step ws - 1."""
    n, steps = world["yaw"].shape
    cols = [world_channel(world, c).reshape(-1) for c in channels]
    return {"steps": np.stack(cols, axis=-1).astype(np.float32),
            "pos": world["pos"].reshape(-1, 3).astype(np.float64),
            "vel": world["vel"].reshape(-1, 3).astype(np.float32),
            "yaw": world["yaw"].reshape(-1).astype(np.float64),
            "ends": np.arange(n, dtype=np.int64) * steps + ws - 1}
