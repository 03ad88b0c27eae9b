"""The generalisation protocols' test streams: pure transformations of a split's labelled steps.

Each takes the test flights' steps (prepared and labelled columns, `data/labelled`) and a seed and
returns new steps of the same columns, with what was done to each flight. Labels and the airborne
flag stay those of the real steps they come from: a protocol changes what the predictors read,
never what happened.

- `joined_midair`: every flight's stream starts at a seeded airborne point, as when the monitor
  or a log starts in the air: the ENU origin (the first fix) moves there, so `height` is 0 there
  and goes below 0 on the way down, and a slow linear drift of a few metres is added to the
  altitude over the rest of the stream, as GPS altitude drifts.
- `hover_hold`: each flight's longest real airborne hover stretch (IDLE-HOVER alone), resampled
  into a stream of minutes with continuity (seeded blocks of its steps, each turned and moved to
  start where the one before ended), starting in the air (height re-referenced there), with a
  seeded downward drift.
- `another_pack`: battery current scaled and offset and voltage of another cell count, seeded
  per flight, as another airframe's pack would read.
- `low_takeoff`: each flight's take-off cut short at a seeded low height and spliced onto the
  same flight's real level-off at the top of its climb, moved down to go on from the cut: a
  take-off that levels off a few metres up, which no R1 flight does.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import pandas as pd

from mlfst import STATES
from mlfst.kinematics import turn_columns

HOVER = f"state_{STATES[0]}"
ASCEND = f"state_{STATES[1]}"
STATE_COLUMNS = [f"state_{s}" for s in STATES]
# the columns that carry height above the first fix (the ENU origin) or the GPS altitude
ALTITUDE = ("u", "height", "alt")


def _flights(steps: pd.DataFrame) -> list[tuple[int, pd.DataFrame]]:
    ordered = steps.sort_values(["flight", "segment", "t"], kind="stable")
    return [(int(f), g.reset_index(drop=True)) for f, g in ordered.groupby("flight", sort=True)]


def rereferenced(flight: pd.DataFrame, start: int, drift_m: float) -> pd.DataFrame:
    """A flight's steps from row `start` on, its ENU origin moved to that row's position, and
    `drift_m` metres of altitude drift added linearly in time from 0 there to the last row."""
    out = flight.iloc[start:].reset_index(drop=True).copy()
    first = out.iloc[0]
    for col in ("e", "n", "u", "height"):
        if col in out.columns:
            out[col] = out[col] - float(first[col])
    t = out["t"].to_numpy(np.float64)
    span = max(t[-1] - t[0], 1e-9)
    drift = drift_m * (t - t[0]) / span
    for col in ALTITUDE:
        if col in out.columns:
            out[col] = out[col] + drift
    return out


def joined_midair(steps: pd.DataFrame, seed: int, drift_m: Sequence[float] = (3.0, 7.0),
                  min_left_s: float = 60.0) -> tuple[pd.DataFrame, list[dict[str, Any]]]:
    """Every flight joined at a seeded airborne step with at least `min_left_s` of the flight
    after it (the first airborne step when none has), re-referenced there, with a linear
    altitude drift of a seeded size in `drift_m` (metres over the stream) and a seeded sign."""
    rng = np.random.default_rng(seed)
    parts, done = [], []
    for f, g in _flights(steps):
        t = g["t"].to_numpy(np.float64)
        air = np.flatnonzero(g["airborne"].to_numpy(bool) & (t <= t[-1] - min_left_s))
        if len(air) == 0:
            air = np.flatnonzero(g["airborne"].to_numpy(bool))[:1]
        if len(air) == 0:
            continue
        start = int(rng.choice(air))
        drift = float(rng.uniform(*drift_m)) * float(rng.choice([-1.0, 1.0]))
        parts.append(rereferenced(g, start, drift))
        done.append({"flight": f, "joined_s": round(float(t[start] - t[0]), 1),
                     "height_there_m": round(float(g["height"].iloc[start]), 1),
                     "drift_m": round(drift, 2)})
    return pd.concat(parts, ignore_index=True), done


def hover_stretches(flight: pd.DataFrame) -> list[tuple[int, int]]:
    """(start, stop) rows of the runs of one segment where the drone is airborne and its only
    state is IDLE-HOVER, longest first."""
    only = (flight[HOVER].to_numpy(bool) & flight["airborne"].to_numpy(bool)
            & (flight[STATE_COLUMNS].to_numpy(np.int64).sum(axis=1) == 1))
    seg = flight["segment"].to_numpy()
    brk = np.r_[True, (seg[1:] != seg[:-1]) | (only[1:] != only[:-1])]
    starts = np.flatnonzero(brk)
    stops = np.r_[starts[1:], len(only)]
    runs = [(int(a), int(b)) for a, b in zip(starts, stops, strict=True) if only[a]]
    return sorted(runs, key=lambda r: (r[0] - r[1], r[0]))


def held(stretch: pd.DataFrame, n_rows: int, hz: float, rng: np.random.Generator,
         min_block_s: float = 0.5) -> pd.DataFrame:
    """`stretch` resampled into a hold of `n_rows` rows: a block bootstrap of its steps.

    The stretch's net displacement is taken out first (positions less a linear ramp from 0 to
    it, velocities less its mean velocity). The hold is then blocks of its consecutive steps, of
    seeded lengths from `min_block_s` to the whole stretch and seeded starts, each moved to go on
    where the one before ended (its anchor, the step before it, on the last position) and turned
    about the vertical by the yaw between them (`turn_columns`: positions, velocities, attitude
    and wind turn together), so that position and yaw are continuous. Of two seeded candidate
    blocks, the one that ends nearer the stretch's first position is kept, as a position hold
    keeps the drone near its point: the wander stays bounded over minutes.

    Blocks, not copies of the whole stretch: looping a stretch of 1 to 3 s repeats the motion
    with that period, so that the truth 1, 2 or 3 s ahead is exactly the position at t, which no
    real hover gives and which flatters holding the last position."""
    base = stretch.reset_index(drop=True)
    rows = len(base)
    if rows < 3:
        raise ValueError(f"a hover stretch to hold needs at least 3 steps, got {rows}")
    pos = base[["e", "n", "u"]].to_numpy(np.float64)
    net = pos[-1] - pos[0]
    ramp = np.arange(rows)[:, None] / (rows - 1) * net
    flat = pos - pos[0] - ramp
    bias = net * hz / (rows - 1)
    # the stretch's columns as arrays: a block is a slice of each, turned by `turn_columns`
    # (a DataFrame per candidate block cost about half a minute per training split)
    at_origin = {c: base[c].to_numpy() for c in base.columns if c not in ("lat", "lon")}
    at_origin.update(e=flat[:, 0], n=flat[:, 1], u=flat[:, 2],
                     ve=at_origin["ve"] - bias[0], vn=at_origin["vn"] - bias[1],
                     vu=at_origin["vu"] - bias[2])
    yaw = base["yaw"].to_numpy(np.float64)
    shortest = min(max(int(round(min_block_s * hz)), 1), rows - 1)
    end, end_yaw = pos[0].copy(), float(yaw[0])
    blocks: list[dict[str, np.ndarray]] = []
    filled = 0
    while filled < n_rows:
        candidates = []
        for _ in range(2):
            k = int(rng.integers(shortest, rows))      # steps in the block, after its anchor
            first = int(rng.integers(1, rows - k + 1))  # its first step; first - 1: the anchor
            block = turn_columns({c: v[first - 1:first + k] for c, v in at_origin.items()},
                                 end_yaw - yaw[first - 1])
            p = np.column_stack([block["e"], block["n"], block["u"]])
            p = p - p[0] + end
            block["e"], block["n"], block["u"] = p[:, 0], p[:, 1], p[:, 2]
            candidates.append({c: v[1:] for c, v in block.items()})
        block = min(candidates, key=lambda b: float(np.linalg.norm(
            np.array([b["e"][-1], b["n"][-1]]) - pos[0, :2])))
        end = np.array([block["e"][-1], block["n"][-1], block["u"][-1]])
        end_yaw = float(block["yaw"][-1])
        blocks.append(block)
        filled += len(block["e"])
    out = pd.DataFrame({c: np.concatenate([blk[c] for blk in blocks])[:n_rows]
                        for c in blocks[0]})
    out["height"] = out["u"]
    out["t"] = float(base["t"].iloc[0]) + np.arange(n_rows) / hz
    out["segment"] = int(base["segment"].iloc[0])
    return out


def hover_hold(steps: pd.DataFrame, seed: int, hz: float, hold_s: float = 120.0,
               min_stretch_s: float = 1.0, trim_s: float = 0.2,
               drift_m: Sequence[float] = (0.0, 7.0),
               ) -> tuple[pd.DataFrame, list[dict[str, Any]]]:
    """Each flight's longest airborne hover stretch of at least `min_stretch_s`, held for
    `hold_s` seconds (`held`, seeded), re-referenced at its first step, with a seeded downward
    altitude drift of a size in `drift_m`. Flights without such a stretch are left out."""
    rng = np.random.default_rng(seed)
    parts, done = [], []
    for f, g in _flights(steps):
        # a stretch less its first and last `trim_s` (the edges of the state, where the drone is
        # leaving or entering another)
        cut = int(round(trim_s * hz))
        runs = [(r[0] + cut, r[1] - cut) for r in hover_stretches(g)
                if (r[1] - r[0] - 2 * cut) / hz >= min_stretch_s]
        drift = -float(rng.uniform(*drift_m))
        if not runs:
            continue
        a, b = runs[0]
        stream = held(g.iloc[a:b], int(round(hold_s * hz)), hz, rng)
        parts.append(rereferenced(stream.assign(height=stream["u"]), 0, drift))
        done.append({"flight": f, "stretch_s": round((b - a) / hz, 1),
                     "height_m": round(float(g["height"].iloc[a]), 1),
                     "current_a": round(float(g["battery_current"].iloc[a:b].mean()), 1),
                     "drift_m": round(drift, 2)})
    if not parts:
        raise ValueError(f"no flight has an airborne hover of at least {min_stretch_s} s")
    return pd.concat(parts, ignore_index=True), done


def another_pack(steps: pd.DataFrame, seed: int, current_scale: Sequence[float] = (0.5, 2.0),
                 current_offset_a: Sequence[float] = (-3.0, 3.0),
                 cells: Sequence[int] = (3, 4, 8, 12), own_cells: int = 6,
                 ) -> tuple[pd.DataFrame, list[dict[str, Any]]]:
    """Each flight's battery current scaled (seeded in `current_scale`) and offset (in
    `current_offset_a`), and its voltage that of a pack of another cell count (seeded of
    `cells`; the M100's TB47/TB48 is 6S): v * cells / own_cells."""
    rng = np.random.default_rng(seed)
    parts, done = [], []
    for f, g in _flights(steps):
        scale, offset = float(rng.uniform(*current_scale)), float(rng.uniform(*current_offset_a))
        n = int(rng.choice(list(cells)))
        g = g.copy()
        g["battery_current"] = g["battery_current"] * scale + offset
        g["battery_voltage"] = g["battery_voltage"] * n / own_cells
        parts.append(g)
        done.append({"flight": f, "current_scale": round(scale, 6),
                     "current_offset_a": round(offset, 4), "cells": n})
    return pd.concat(parts, ignore_index=True), done


def cut_climb(flight: pd.DataFrame, cut_m: float, after_s: float, depart_mps: float,
              levelling_m: float = 6.0, min_removed_m: float = 2.0,
              ) -> tuple[pd.DataFrame, dict[str, Any]] | None:
    """One flight's take-off levelling off at `cut_m` metres above the ground, or None when it
    has no such climb to cut (or no `after_s` seconds of flight after its departure).

    The take-off: from the flight's first climbing row (airborne, ASCEND) to its departure,
    the first row after it whose horizontal speed reaches `depart_mps`, in one segment; its
    top, the highest row before the departure. The stream: the flight's rows up to row i, the
    first at `cut_m` above the height it lifted off from; then its own rows from the level-off
    into the top (its last `levelling_m` of climb), from row j, the first there whose vertical
    speed is down to row i's, moved and turned so that row j lies on row i (`turn_columns`, as
    the held hover's blocks are), up to `after_s` seconds after the departure. Position and yaw
    go on at the seam, and the vertical speed does wherever the level-off passes through row
    i's; the climb between the two, at least `min_removed_m`, is left out. Labels, the
    airborne flag, the battery and the attitude stay those of the real rows."""
    g = flight.reset_index(drop=True)
    seg, airborne = g["segment"].to_numpy(), g["airborne"].to_numpy(bool)
    climbing = airborne & g[ASCEND].to_numpy(bool)
    if not climbing.any():
        return None
    a0 = int(np.argmax(climbing))
    rows = np.flatnonzero(seg == seg[a0])
    rows = rows[rows >= a0]
    speed = np.hypot(g["ve"].to_numpy(np.float64), g["vn"].to_numpy(np.float64))
    gone = rows[speed[rows] >= depart_mps]
    if len(gone) == 0:
        return None
    depart = int(gone[0])
    height, vu = g["height"].to_numpy(np.float64), g["vu"].to_numpy(np.float64)
    top = a0 + int(np.argmax(height[a0:depart + 1]))
    grounded = np.flatnonzero(~airborne[:a0])
    ground = float(height[grounded[-1]] if len(grounded) else height[0])
    high = np.flatnonzero(height[a0:top] - ground >= cut_m)
    if len(high) == 0:
        return None
    i = a0 + int(high[0])
    # the level-off: the climb's last `levelling_m` below its top, entered where the vertical
    # speed has fallen to row i's
    below = np.flatnonzero(height[i:top] < height[top] - levelling_m)
    k = i + int(below[-1]) if len(below) else i
    slow = k + np.flatnonzero(vu[k:top + 1] <= vu[i])
    j = int(slow[0]) if len(slow) else top
    t = g["t"].to_numpy(np.float64)
    ends = rows[t[rows] >= t[depart] + after_s]
    if height[j] - height[i] < min_removed_m or len(ends) == 0:
        return None
    end = int(ends[0])
    yaw = g["yaw"].to_numpy(np.float64)
    block = turn_columns({c: g[c].to_numpy()[j:end + 1] for c in g.columns
                          if c not in ("lat", "lon")}, float(yaw[i] - yaw[j]))
    p = np.column_stack([block["e"], block["n"], block["u"]])
    p = p - p[0] + g.loc[i, ["e", "n", "u"]].to_numpy(np.float64)
    lowered = float(p[0, 2] - block["u"][0])
    block["e"], block["n"], block["u"] = p[:, 0], p[:, 1], p[:, 2]
    for col in ("height", "alt"):
        if col in block:
            block[col] = np.asarray(block[col], np.float64) + lowered
    block["t"] = t[i] + (t[j:end + 1] - t[j])
    after = pd.DataFrame({c: np.asarray(v)[1:] for c, v in block.items()})
    before = g.iloc[:i + 1].drop(columns=[c for c in ("lat", "lon") if c in g.columns])
    stream = pd.concat([before, after[before.columns]], ignore_index=True)
    return stream, {"cut_m": round(float(height[i] - ground), 2),
                    "climb_mps": round(float(vu[i]), 2),
                    "top_m": round(float(height[top] - ground), 1),
                    "left_out_m": round(-lowered, 1)}


def low_takeoff(steps: pd.DataFrame, seed: int, cut_m: Sequence[float] = (1.0, 5.0),
                after_s: float = 3.0, depart_mps: float = 1.0,
                ) -> tuple[pd.DataFrame, list[dict[str, Any]]]:
    """Each flight's take-off levelling off at a seeded height in `cut_m` (`cut_climb`).
    Flights without a climb to cut are left out."""
    rng = np.random.default_rng(seed)
    parts, done = [], []
    for f, g in _flights(steps):
        made = cut_climb(g, float(rng.uniform(*cut_m)), after_s, depart_mps)
        if made is None:
            continue
        parts.append(made[0])
        done.append({"flight": f, **made[1]})
    if not parts:
        raise ValueError("no flight has a take-off climb to cut short")
    return pd.concat(parts, ignore_index=True), done
