"""Autopilot frames to the CMU M100 CSV's frames, written once (pure functions of arrays).

What the CMU per-flight CSV holds, measured on the R1 flights:

- `orientation_x, y, z, w`: a quaternion (w scalar last) rotating the M100's logged body frame,
  x right, y forward, z up (RFU), into ENU;
- `velocity_x, y, z`: the velocity in that RFU body frame (m/s); prepare rotates it to ENU with
  the quaternion (`kinematics.step_channels`);
- `angular_*` (rad/s) and `linear_acceleration_*` (m/s^2, specific force: about -9.8 on z at
  rest): FRD (x forward, y right, z down), as PX4 and ArduPilot log them.

PX4 and ArduPilot log the attitude as body FRD -> earth NED. With P the axis swap that maps FRD
to RFU and NED to ENU alike ((a, b, c) -> (b, a, -c), its own inverse, a proper rotation), the
CMU quaternion of an autopilot attitude R is P R P: a vehicle flying forward (FRD +x) then looks
like the M100 flying along its body +y. The RFU body velocity is P applied to the FRD body
velocity, which is R^T of the NED velocity.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

# (a, b, c) -> (b, a, -c): FRD -> RFU and NED -> ENU (and back: P is its own inverse)
P = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def swap_axes(v: np.ndarray) -> np.ndarray:
    """Vectors (..., 3) through P: NED -> ENU, FRD -> RFU, and each back again."""
    v = np.asarray(v, dtype=np.float64)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], axis=-1)


def ned_attitude_from_euler(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> Rotation:
    """Body FRD -> NED from ZYX Euler angles (rad), as ArduPilot's ATT logs them (in degrees)."""
    return Rotation.from_euler("ZYX", np.column_stack([yaw, pitch, roll]))


def ned_attitude_from_wxyz(q: np.ndarray) -> Rotation:
    """Body FRD -> NED from quaternions (n, 4) scalar first (w, x, y, z), as PX4 and MAVLink's
    ATTITUDE_QUATERNION log them."""
    q = np.asarray(q, dtype=np.float64)
    return Rotation.from_quat(q[:, [1, 2, 3, 0]])


def cmu_quaternion(ned: Rotation) -> np.ndarray:
    """(n, 4) x, y, z, w: the CMU body RFU -> ENU quaternion of FRD -> NED attitudes (P R P)."""
    m = ned.as_matrix()
    q = Rotation.from_matrix(P @ m @ P).as_quat()
    # w >= 0 where it can be: one hemisphere, as a logger would give it
    return np.where(q[:, 3:4] < 0, -q, q)


def ned_from_cmu_quaternion(q_xyzw: np.ndarray) -> Rotation:
    """The inverse of `cmu_quaternion`: FRD -> NED attitudes of CMU quaternions."""
    m = Rotation.from_quat(np.asarray(q_xyzw, dtype=np.float64)).as_matrix()
    return Rotation.from_matrix(P @ m @ P)


def cmu_body_velocity(ned: Rotation, v_ned: np.ndarray) -> np.ndarray:
    """(n, 3) the CMU `velocity_x, y, z` (body RFU, m/s) of NED velocities under FRD -> NED
    attitudes: P R^T v."""
    # R^T v as products summed per row, not Rotation.apply: scipy's apply rounds a single
    # rotation differently from a batch, and a live stream's rows come one or a few at a time
    v = np.asarray(v_ned, dtype=np.float64)
    return swap_axes((ned.as_matrix().reshape(-1, 3, 3) * v.reshape(-1, 3)[:, :, None]).sum(
        axis=1))


def ned_velocity_from_cmu(q_xyzw: np.ndarray, v_rfu: np.ndarray) -> np.ndarray:
    """The inverse of `cmu_body_velocity`: NED velocities of the CMU columns."""
    return ned_from_cmu_quaternion(q_xyzw).apply(swap_axes(v_rfu))


def ned_from_course(speed: np.ndarray, course_deg: np.ndarray, v_down: np.ndarray
                    ) -> np.ndarray:
    """(n, 3) NED velocity of a GPS ground speed (m/s), course over ground (degrees clockwise
    from north) and down speed (m/s), as ArduPilot's GPS message logs them (Spd, GCrs, VZ)."""
    c = np.deg2rad(np.asarray(course_deg, dtype=np.float64))
    s = np.asarray(speed, dtype=np.float64)
    return np.column_stack([s * np.cos(c), s * np.sin(c), np.asarray(v_down, np.float64)])


def bearing_deg(north: np.ndarray, east: np.ndarray) -> np.ndarray:
    """The compass bearing (degrees clockwise from north, [0, 360)) a horizontal vector points
    along: the CMU `wind_angle` convention (`kinematics.window_features` reads it as the vector
    east sin b, north cos b)."""
    return np.rad2deg(np.arctan2(east, north)) % 360.0


G = 9.80665


def body_rates(t: np.ndarray, ned: Rotation) -> tuple[np.ndarray, np.ndarray]:
    """(times, (n - 1, 3) FRD body rates, rad/s) from successive attitudes: the rotation
    vector of R_i^T R_(i+1) over the time between them, at the midpoint. For a log without
    gyro samples (an ArduCopter LOG_BITMASK without IMU)."""
    t = np.asarray(t, dtype=np.float64)
    step = (ned[:-1].inv() * ned[1:]).as_rotvec()
    return (t[:-1] + t[1:]) / 2, step / np.diff(t)[:, None]


def specific_force(t: np.ndarray, v_ned: np.ndarray, ned: Rotation) -> np.ndarray:
    """(n, 3) FRD specific force (m/s^2, what an accelerometer reads: about -9.8 on z at rest)
    from NED velocities and the attitudes at their times: R^T (dv/dt - g). For a log without
    accelerometer samples."""
    a = np.gradient(np.asarray(v_ned, dtype=np.float64), np.asarray(t, np.float64), axis=0)
    return ned.inv().apply(a - np.array([0.0, 0.0, G]))
