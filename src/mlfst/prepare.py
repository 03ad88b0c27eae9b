"""Stage `prepare`: raw CMU flights to uniform 10 Hz segments in local ENU metres.

Pure core: `prepare_flight` turns one validated flight table into resampled steps. The stage
reads parameters.csv, keeps the configured routes, and writes data/prepared/steps.parquet.
"""

from __future__ import annotations

import itertools
import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pymap3d
from scipy.ndimage import median_filter
from scipy.spatial.transform import Rotation
from tqdm import tqdm

from mlfst import atomic
from mlfst.paths import resolve
from mlfst.schema import DataError, flight_id, read_flight, read_parameters

log = logging.getLogger(__name__)

QUAT = ["orientation_x", "orientation_y", "orientation_z", "orientation_w"]
BODY_VEL = ["velocity_x", "velocity_y", "velocity_z"]
# Channels interpolated linearly onto the grid as they are.
LINEAR_CHANNELS = [
    "wind_speed", "battery_voltage", "battery_current",
    "velocity_x", "velocity_y", "velocity_z", "angular_x", "angular_y", "angular_z",
    "linear_acceleration_x", "linear_acceleration_y", "linear_acceleration_z",
]


def sign_continuous(q: np.ndarray) -> np.ndarray:
    """Flip quaternions (rows x, y, z, w) so consecutive ones lie in the same hemisphere.

    q and -q are one rotation; interpolating across a sign flip would pass through zero.
    """
    q = np.asarray(q, dtype=float).copy()
    flips = np.einsum("ij,ij->i", q[1:], q[:-1]) < 0
    sign = np.cumprod(np.where(flips, -1.0, 1.0))
    q[1:] *= sign[:, None]
    return q


def segment_bounds(t: np.ndarray, max_gap_s: float) -> list[tuple[int, int]]:
    """Row ranges [start, stop) between gaps longer than max_gap_s."""
    cuts = np.flatnonzero(np.diff(t) > max_gap_s) + 1
    edges = [0, *cuts.tolist(), len(t)]
    return list(itertools.pairwise(edges))


def uniform_grid(t0: float, t1: float, hz: float) -> np.ndarray:
    """Times k / hz inside [t0, t1]; rounding keeps the grid exact on the logged 0.01 s clock."""
    k0, k1 = int(np.ceil(round(t0 * hz, 6))), int(np.floor(round(t1 * hz, 6)))
    return np.arange(k0, k1 + 1) / hz


def rotate_body_to_enu(quat_xyzw: np.ndarray, body: np.ndarray) -> np.ndarray:
    """Body-frame vectors to ENU with the orientation quaternion (body to world)."""
    return Rotation.from_quat(quat_xyzw).apply(body)


def yaw_enu(quat_xyzw: np.ndarray) -> np.ndarray:
    """Rotation about the up axis (rad), unwrapped so that yaw rate is a plain difference."""
    return np.unwrap(Rotation.from_quat(quat_xyzw).as_euler("ZYX")[:, 0])


def mark_airborne(current: np.ndarray, height: np.ndarray, airborne_cfg: Mapping[str, Any],
                  hz: float) -> np.ndarray:
    """Airborne where the motors draw lifting current and the drone is above its take-off point."""
    raw = (current >= airborne_cfg["min_current_a"]) & (height >= airborne_cfg["min_height_m"])
    size = max(1, int(round(airborne_cfg["smooth_s"] * hz)) | 1)
    return median_filter(raw.astype(np.uint8), size=size, mode="nearest").astype(bool)


def prepare_flight(df: pd.DataFrame, flight: int, data_cfg: Mapping[str, Any]) -> pd.DataFrame:
    """Resample one validated flight onto a uniform grid inside its gap-free segments.

    The ENU origin is the flight's first fix, so `height` (u) is height above take-off.
    Segments shorter than `min_segment_s` are dropped (the stage records them).
    """
    hz = float(data_cfg["resample_hz"])
    t = df["time"].to_numpy()
    lat0, lon0, alt0 = (float(df[c].iloc[0]) for c in ("position_y", "position_x", "position_z"))
    quat = sign_continuous(df[QUAT].to_numpy())
    wind = np.deg2rad(df["wind_angle"].to_numpy())
    parts = []
    for seg, (a, b) in enumerate(segment_bounds(t, float(data_cfg["max_gap_s"]))):
        grid = uniform_grid(t[a], t[b - 1], hz)
        if len(grid) < data_cfg["min_segment_s"] * hz:
            continue
        ts = t[a:b]

        def interp(values: np.ndarray, grid: np.ndarray = grid, ts: np.ndarray = ts, a: int = a,
                   b: int = b) -> np.ndarray:
            return np.interp(grid, ts, values[a:b])

        out = {"flight": np.full(len(grid), flight, dtype=np.int32),
               "segment": np.full(len(grid), seg, dtype=np.int16), "t": grid}
        out["lat"] = interp(df["position_y"].to_numpy())
        out["lon"] = interp(df["position_x"].to_numpy())
        out["alt"] = interp(df["position_z"].to_numpy())
        for col in LINEAR_CHANNELS:
            out[col] = interp(df[col].to_numpy())
        q = np.column_stack([interp(quat[:, i]) for i in range(4)])
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        out.update(dict(zip(QUAT, q.T, strict=True)))
        ws, wc = interp(np.sin(wind)), interp(np.cos(wind))
        out["wind_angle"] = np.rad2deg(np.arctan2(ws, wc)) % 360.0
        out["wind_angle_sin"], out["wind_angle_cos"] = np.sin(np.arctan2(ws, wc)), np.cos(
            np.arctan2(ws, wc))
        e, n, u = pymap3d.geodetic2enu(out["lat"], out["lon"], out["alt"], lat0, lon0, alt0)
        out["e"], out["n"], out["u"] = e, n, u
        out["height"] = u
        v = rotate_body_to_enu(q, np.column_stack([out[c] for c in BODY_VEL]))
        out["ve"], out["vn"], out["vu"] = v.T
        yaw = yaw_enu(q)
        out["yaw"], out["yaw_sin"], out["yaw_cos"] = yaw, np.sin(yaw), np.cos(yaw)
        out["airborne"] = mark_airborne(out["battery_current"], u, data_cfg["airborne"], hz)
        parts.append(pd.DataFrame(out))
    if not parts:
        return pd.DataFrame()
    return pd.concat(parts, ignore_index=True)


def select_flights(params: pd.DataFrame, routes: list[str], params_file: Path) -> list[int]:
    chosen = params.index[params["route"].isin(routes)].tolist()
    if not chosen:
        raise DataError(params_file, f"no flight is on route(s) {', '.join(routes)}; routes "
                                     f"present: {', '.join(sorted(params['route'].unique()))}",
                        column="route")
    return sorted(chosen)


def prepare_folder(raw_dir: Path, data_cfg: Mapping[str, Any], routes: list[str] | None = None,
                   progress: bool = True) -> tuple[pd.DataFrame, list[dict[str, Any]]]:
    """All flights of a raw folder (flights/*.csv and parameters.csv, or CSVs directly).

    Without parameters.csv every CSV is taken. Returns the steps and a record per dropped part.
    """
    flights_dir = raw_dir / "flights" if (raw_dir / "flights").is_dir() else raw_dir
    files = {flight_id(p): p for p in sorted(flights_dir.glob("*.csv"))
             if p.name != "parameters.csv"}
    params_file = raw_dir / "parameters.csv"
    params = read_parameters(params_file) if params_file.exists() else None
    if params is not None and routes is not None:
        chosen = select_flights(params, routes, params_file)
        missing = [f for f in chosen if f not in files]
        if missing:
            raise DataError(flights_dir / f"{missing[0]}.csv",
                            f"listed in {params_file.name} but missing ({len(missing)} "
                            f"flight(s) missing: {missing[:10]})")
    else:
        chosen = sorted(files)
    if not chosen:
        raise DataError(flights_dir, "no flight CSV found")
    frames, dropped = [], []
    for f in tqdm(chosen, desc="prepare", unit="flight", disable=not progress):
        steps = prepare_flight(read_flight(files[f]), f, data_cfg)
        if steps.empty:
            dropped.append({"flight": f, "reason": "no segment of at least "
                            f"{data_cfg['min_segment_s']} s"})
            continue
        if params is not None and f in params.index:
            for col in ("speed", "payload", "altitude"):
                steps[col] = params.loc[f, col]
        frames.append(steps)
    if not frames:
        raise DataError(raw_dir, "no usable flight left after preparation")
    return pd.concat(frames, ignore_index=True), dropped


def run(cfg: Mapping[str, Any]) -> dict[str, Any]:
    data_cfg = cfg["data"]
    steps, dropped = prepare_folder(resolve(data_cfg["raw_dir"]), data_cfg,
                                    routes=list(data_cfg["routes"]))
    out = resolve("data/prepared/steps.parquet")
    atomic.write_with(out, lambda p: steps.to_parquet(p, index=False))
    summary = {
        "flights": int(steps["flight"].nunique()),
        "segments": int(steps.groupby(["flight", "segment"]).ngroups),
        "steps": len(steps),
        "airborne_fraction": float(steps["airborne"].mean()),
        "dropped": dropped,
    }
    atomic.write_json(resolve("reports/prepare.json"), summary)
    log.info("prepared %d flights, %d segments, %d steps", summary["flights"],
             summary["segments"], summary["steps"])
    return summary
