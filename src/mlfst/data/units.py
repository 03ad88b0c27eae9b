"""Columns whose numbers look like another unit: what they look like, said in words.

A flight logged in other units passes or fails the row rules in ways that name the wrong
thing (every row a gap, every fix a jump). `unit_problems` looks at a flight's columns as a
whole first and says what the numbers look like: time in milliseconds, altitudes in
millimetres, positions in radians.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from mlfst.data.plausibility import ground_distance
from mlfst.data.problems import Problem

MAX_ALTITUDE_M = 9_000.0   # no GNSS altitude of a drone is above this (Everest is 8,849 m)


def _finite(x: np.ndarray) -> np.ndarray:
    return x[np.isfinite(x)]


def time_looks_like_ms(t: np.ndarray, hz: float) -> float | None:
    """The median step when the time column steps about 1000x the logged rate's."""
    t = _finite(t)
    if len(t) < 3:
        return None
    step = float(np.median(np.diff(t)))
    expected = 1.0 / hz
    return step if 100 * expected <= step <= 10_000 * expected else None


def unit_problems(file: str, cols: Mapping[str, np.ndarray],
                  site: Mapping[str, Sequence[float]] | None, hz: float) -> list[Problem]:
    """An error for each column whose numbers look like another unit (see the module)."""
    out = []
    if "time" in cols:
        step = time_looks_like_ms(cols["time"], hz)
        if step is not None:
            out.append(Problem(file, f"time steps by {step:g} between rows (median) where the "
                                     f"log runs at about {hz:g} Hz: the time looks like "
                                     "milliseconds; expected seconds", column="time"))
    if "position_z" in cols:
        alt = _finite(cols["position_z"])
        med = float(np.median(alt)) if len(alt) else 0.0
        if abs(med) > 10 * MAX_ALTITUDE_M and abs(med) / 1000 <= MAX_ALTITUDE_M:
            out.append(Problem(file, f"altitudes around {med:.6g} (median) are higher than any "
                                     f"drone flies ({MAX_ALTITUDE_M:g} m); as millimetres they "
                                     f"would be {med / 1000:.6g} m: the altitude looks like "
                                     "millimetres; expected metres", column="position_z"))
    if "position_x" in cols and "position_y" in cols:
        out += _radians(file, cols, site)
    return out


def _radians(file: str, cols: Mapping[str, np.ndarray],
             site: Mapping[str, Sequence[float]] | None) -> list[Problem]:
    lat, lon = cols["position_y"], cols["position_x"]
    ok = np.isfinite(lat) & np.isfinite(lon)
    lat, lon = lat[ok], lon[ok]
    if len(lat) < 2 or not ((np.abs(lat) <= np.pi / 2).all() and (np.abs(lon) <= np.pi).all()):
        return []
    med_lat, med_lon = float(np.median(lat)), float(np.median(lon))
    if abs(med_lat) < 0.01 and abs(med_lon) < 0.01:   # no fix, not radians
        return []
    looks = False
    if site is not None:
        d_lat, d_lon = np.rad2deg(med_lat), np.rad2deg(med_lon)
        looks = (site["lat"][0] <= d_lat <= site["lat"][1]
                 and site["lon"][0] <= d_lon <= site["lon"][1])
    elif all(c in cols for c in ("time", "velocity_x", "velocity_y")):
        # the logged speed against the speed the fixes give: 57x too slow as degrees
        t = cols["time"][ok]
        dt = np.diff(t)
        moved = ground_distance(lat[:-1], lon[:-1], lat[1:], lon[1:])
        good = np.isfinite(dt) & (dt > 0)
        span = float(dt[good].sum())
        logged = np.hypot(cols["velocity_x"][ok], cols["velocity_y"][ok])
        mean_logged = float(np.nanmean(logged)) if len(logged) else 0.0
        if span > 0 and mean_logged > 1.0:
            ratio = mean_logged / max(float(moved[good].sum()) / span, 1e-9)
            looks = 30 <= ratio <= 120
    if not looks:
        return []
    return [Problem(file, f"positions around latitude {med_lat:.6g}, longitude {med_lon:.6g} "
                          f"(median) look like radians: as degrees they would be "
                          f"{np.rad2deg(med_lat):.6g}, {np.rad2deg(med_lon):.6g}; expected "
                          "degrees", column="position_y")]
