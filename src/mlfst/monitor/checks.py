"""The monitor's plausibility checks on live rows (data.plausibility), and its warnings.

A glitch row (`mlfst.data.plausibility`) is skipped with its reason, and the drone's state stays
as the last good row left it. The checks a row passes on its own run before it can become a
drone's first fix; the height above the first fix and the jump from the last good fix need the
drone's state. No site check: a drone the monitor watches may fly anywhere.

A glitch in a drone's first fix would make every later row look like a jump from it: when the
next rows agree with each other and not with it (FIRST_FIX_ROWS of them), the first fix was the
glitch, and the drone's stream starts again from the latest row, its new first fix. Likewise,
when RELOCATE_ROWS rows in a row agree with each other but not with the last good fix, the
drone is where they say (a GNSS receiver that re-converged): a new segment starts there.

Time follows validate's rule (`plausibility.time_glitches`): a row not after the drone's last
good row, or more than data.plausibility.max_time_jump_s after it, is skipped and the drone's
clock stays where its good rows left it; RESYNC_ROWS skipped rows in a row that follow each
other move the clock to them (a new segment).

Height is judged against the ground (`plausibility.height_bounds`): the drone's ground altitude
when known (`grounds`: a ground_alt column, `--ground-alt`), else its first fix when that is
on the ground, else a first fix in the air with the ground up to height_m[1] below it; so a
monitor that joins a drone in the air follows it down to its landing.

A stream that starts in the air makes its first fix, the ENU origin, a point above ground;
`StartCheck` says so when the model's inputs depend on that origin.
"""

from __future__ import annotations

from collections.abc import Collection, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mlfst.data.plausibility import (
    QUATERNION,
    RANGES,
    RESYNC_ROWS,
    VECTORS,
    Limits,
    airborne_start,
    bounds_message,
    failing,
    first_failure,
    follow_run,
    for_pack,
    height_bounds,
    height_outside,
    jump_column,
    jump_speed,
    row_checks,
    time_verdict,
)
from mlfst.data.schema import FLIGHT_COLUMNS
from mlfst.data.units import MAX_ALTITUDE_M
from mlfst.kinematics import ORIGIN_RELATIVE

_COL = {c: i for i, c in enumerate(FLIGHT_COLUMNS)}
FIRST_FIX_ROWS = 2    # rows that disagree with a drone's first fix, and not with each other
RELOCATE_ROWS = 10    # rows (1 to 2 s) that disagree with the last good fix, not each other


@dataclass
class Restarts:
    """The rows of a round where a drone's stream starts again, and why."""

    first: np.ndarray                  # (R,) bool: a new first fix (the ENU origin moves)
    text: list[tuple[int, str]] = field(default_factory=list)


class RowChecks:
    """data.plausibility of a model's configuration, on arrays of rows (the 21 FLIGHT_COLUMNS),
    and, per drone slot, the run of rejected fixes that agree with each other."""

    def __init__(self, data_cfg: Mapping[str, Any]) -> None:
        self.limits = lim = Limits.from_config(data_cfg)
        self._config_limits = lim   # what `adapt` scales from: a second log is not scaled twice
        # the usual batch, all plausible, in a few array operations (squared norms, a hair
        # inside the limits so that only `row_checks` decides a row at a limit)
        col = {c: i for i, c in enumerate(FLIGHT_COLUMNS)}
        inside = 1.0 - 1e-9
        self._vec = np.array([[col[c] for c in names] for names, _, _, _ in VECTORS])
        self._vec_max = np.array([getattr(lim, f) ** 2 * inside for _, f, _, _ in VECTORS])
        self._quat = np.array([col[c] for c in QUATERNION])
        self._quat_range = (lim.quaternion_norm[0] ** 2 / inside,
                            lim.quaternion_norm[1] ** 2 * inside)
        self._ranged = np.array([col[c] for c, _, _, _ in RANGES])
        bounds = np.array([getattr(lim, f) for _, f, _, _ in RANGES], dtype=float)
        self._lo, self._hi = bounds[:, 0], bounds[:, 1]
        self.unchecked: set[str] = set()    # columns a log lacks (`adapt`)
        self.first_only: set[int] = set()   # slots whose only good row is their first fix
        # drone -> its ground altitude (m), when known; `default_ground` for the others
        self.grounds: dict[str, float] = {}
        self.default_ground: float | None = None
        # per slot: the altitudes its rows may have, what they are relative to, and whether its
        # first row was in the air
        self._alt_lo = np.zeros(0)
        self._alt_hi = np.zeros(0)
        self._alt_what: list[str] = []
        self._airborne = np.zeros(0, dtype=bool)
        self._ground_known = np.zeros(0, dtype=bool)
        # slot -> (time, count) of its latest skipped stamps that follow each other
        self._clock_runs: dict[int, tuple[float, int]] = {}
        # slot -> (time, fix, count) of its latest rejected fixes that agree with each other
        self._runs: dict[int, tuple[float, np.ndarray, int]] = {}

    def adapt(self, unchecked: Collection[str], cells: int | None) -> None:
        """A log's own battery, for every drone of this monitor: the voltage range scaled to
        its pack's cells, and no range check of the columns it lacks (zeros: no battery
        monitor, no anemometer)."""
        self.limits = for_pack(self._config_limits, cells)
        self.unchecked = self.unchecked | set(unchecked)
        for k, (column, name, _, _) in enumerate(RANGES):
            lo, hi = getattr(self.limits, name)
            self._lo[k], self._hi[k] = ((-np.inf, np.inf) if column in self.unchecked
                                        else (lo, hi))

    def start(self, slot: int, drone: str, row: np.ndarray) -> list[str]:
        """A drone's first row (the 21 FLIGHT_COLUMNS): the altitudes its rows may have; a
        warning when its altitude looks like millimetres."""
        self.first_only.add(slot)
        if slot >= len(self._alt_lo):
            n = max(2 * len(self._alt_lo), slot + 1, 16)
            for name in ("_alt_lo", "_alt_hi", "_airborne", "_ground_known"):
                old = getattr(self, name)
                new = np.zeros(n, dtype=old.dtype)
                new[:len(old)] = old
                setattr(self, name, new)
            self._alt_what += [""] * (n - len(self._alt_what))
        ground = self.grounds.get(drone, self.default_ground)
        speed = float(np.linalg.norm(row[[_COL["velocity_x"], _COL["velocity_y"],
                                          _COL["velocity_z"]]]))
        self._airborne[slot] = airborne_start(float(row[_COL["battery_current"]]), speed,
                                              self.limits)
        self._ground_known[slot] = ground is not None
        alt = float(row[_COL["position_z"]])
        self._set_bounds(slot, alt, ground)
        if abs(alt) > 10 * MAX_ALTITUDE_M and abs(alt) / 1000 <= MAX_ALTITUDE_M:
            return [f"drone {drone}'s altitude {alt:.6g} is higher than any drone flies "
                    f"({MAX_ALTITUDE_M:g} m); as millimetres it would be {alt / 1000:.6g} m: "
                    "the altitude looks like millimetres; expected metres"]
        return []

    def _set_bounds(self, slot: int, alt0: float, ground: float | None) -> None:
        lo, hi, what = height_bounds(alt0, bool(self._airborne[slot]), ground, self.limits)
        self._alt_lo[slot], self._alt_hi[slot], self._alt_what[slot] = lo, hi, what

    def times(self, slots: np.ndarray, prev_t: np.ndarray, t: np.ndarray,
              ) -> tuple[np.ndarray, list[tuple[int, str]], list[tuple[int, str]]]:
        """One round (no slot twice): (N,) bool of the rows whose time does not follow their
        drone's last good row, (index, reason) of them, and (index, note) of the rows where a
        drone's clock moves to a run of skipped rows (RESYNC_ROWS of them)."""
        max_ahead = self.limits.max_time_jump_s
        with np.errstate(invalid="ignore"):
            late = ~((t > prev_t) & ((t - prev_t <= max_ahead) | ~np.isfinite(prev_t)))
        if not late.any() and not self._clock_runs:
            return late, [], []
        reasons, notes = [], []
        for i in np.flatnonzero(late).tolist():
            slot, now, prev = int(slots[i]), float(t[i]), float(prev_t[i])
            if time_verdict(prev, now, max_ahead) == "ahead":
                # only a run ahead can move the clock: going back, the grid would run backwards
                run = follow_run(self._clock_runs.get(slot), now, max_ahead)
                if run[1] >= RESYNC_ROWS:
                    late[i] = False
                    self._clock_runs.pop(slot, None)
                    notes.append((i, f"drone {{drone}}'s clock moves to {now:g}: {run[1]} rows "
                                     f"in a row follow each other, {now - prev:.6g} s after its "
                                     f"last good row ({prev:g}); a new segment starts here"))
                    continue
                self._clock_runs[slot] = run
                # a step about 1000x a log's 0.06 to 0.2 s: the time is in milliseconds
                ms = (" (a step of about 100 where rows are 0.1 s apart: is the time in "
                      "milliseconds? expected seconds)" if 60 < now - prev <= 500 else "")
                reasons.append((i, f"time {now} is {now - prev:.6g} s after drone {{drone}}'s "
                                   f"last good row ({prev}), over data.plausibility."
                                   f"max_time_jump_s = {max_ahead:g} s: a stamp far ahead, a "
                                   f"glitch; the drone's clock stays{ms}"))
            else:
                self._clock_runs.pop(slot, None)
                reasons.append((i, f"time {now} is not after drone {{drone}}'s previous row "
                                   f"({prev})"))
        if self._clock_runs:
            for slot in slots[~late].tolist():
                self._clock_runs.pop(slot, None)
        return late, reasons, notes

    def positions(self, slots: np.ndarray, prev_t: np.ndarray, prev_fix: np.ndarray,
                  origin: np.ndarray, t: np.ndarray, fix: np.ndarray, live: np.ndarray,
                  ) -> tuple[np.ndarray, list[tuple[int, str]], np.ndarray, Restarts]:
        """One round (no slot twice) of fixes (lat, lon, alt) checked against each drone's
        state: the glitch rows with their reasons, and the rows where a drone starts again.
        `live`: rows still in play (not late)."""
        seen = np.isfinite(prev_t) & live
        speed = self.jumps(prev_t, prev_fix, t, fix)
        jump = seen & ~(speed <= self.limits.max_jump_speed_mps)
        high = seen & ~jump & height_outside(fix[:, 2], self._alt_lo[slots],
                                             self._alt_hi[slots])
        bad = jump | high
        restart = np.zeros(len(slots), dtype=bool)
        first = np.zeros(len(slots), dtype=bool)
        notes = Restarts(first)
        reasons = []
        for i in np.flatnonzero(bad).tolist():
            slot, n = int(slots[i]), self._agreeing(int(slots[i]), float(t[i]), fix[i])
            if slot in self.first_only and n >= FIRST_FIX_ROWS:
                restart[i] = first[i] = True
                notes.text.append((i, f"drone {{drone}}'s first fix was a glitch: {n} rows "
                                      "agree with each other and not with it; its stream starts "
                                      "again here, this row its first fix"))
            elif jump[i] and n >= RELOCATE_ROWS:
                restart[i] = True
                notes.text.append((i, f"drone {{drone}} is {n} rows in a row away from its "
                                      "last good fix, and they agree with each other: it is "
                                      "there; a new segment starts here"))
            elif jump[i]:
                reasons.append((i, self.jump_reason(float(speed[i]), float(t[i] - prev_t[i]),
                                                    prev_fix[i], fix[i])))
            else:
                reasons.append((i, self.height_reason(float(fix[i, 2]), slot)))
        for slot in slots[restart].tolist():
            self._runs.pop(slot, None)
        for i in np.flatnonzero(first).tolist():  # a new first fix: new bounds, unless grounded
            if not self._ground_known[slots[i]]:
                self._set_bounds(int(slots[i]), float(fix[i, 2]), None)
        good = seen & ~bad  # a first row (nothing seen before) leaves its slot first-only
        if self._runs or self.first_only:
            for slot in slots[good].tolist():
                self._runs.pop(slot, None)
                self.first_only.discard(slot)
        return bad & ~restart, reasons, restart, notes

    def _agreeing(self, slot: int, t: float, fix: np.ndarray) -> int:
        """How many rejected fixes in a row, this one included, agree with each other."""
        run = self._runs.get(slot)
        n = 1
        if run is not None:
            t0, fix0, count = run
            agrees = self.jumps(np.array([t0]), fix0[None], np.array([t]), fix[None])[0]
            n = count + 1 if agrees <= self.limits.max_jump_speed_mps else 1
        self._runs[slot] = (t, fix.copy(), n)
        return n

    def on_their_own(self, values: np.ndarray) -> tuple[np.ndarray, list[tuple[int, str]]]:
        """(N,) bool of the rows that pass the checks needing nothing else, and (index,
        reason) of those that do not."""
        with np.errstate(over="ignore", invalid="ignore"):
            v = values[:, self._vec]
            q = values[:, self._quat]
            qq = np.einsum("ij,ij->i", q, q)
            r = values[:, self._ranged]
            ok = ((np.einsum("ijk,ijk->ij", v, v) <= self._vec_max).all(axis=1)
                  & (qq >= self._quat_range[0]) & (qq <= self._quat_range[1])
                  & ((r >= self._lo) & (r <= self._hi)).all(axis=1))
        if ok.all():
            return ok, []
        cols = {c: values[:, i] for i, c in enumerate(FLIGHT_COLUMNS)}
        checks = row_checks(cols, self.limits, unchecked=self.unchecked)
        bad = failing(checks, len(values))
        return ~bad, [(int(i), f"{first_failure(checks, int(i))}; the drone's state is kept")
                      for i in np.flatnonzero(bad)]

    def height_reason(self, alt: float, slot: int) -> str:
        text = bounds_message(alt, float(self._alt_lo[slot]), float(self._alt_hi[slot]),
                              f"the drone's {self._alt_what[slot]}", self.limits)
        return f"column 'position_z': {text}; the drone's state is kept"

    def jumps(self, t0: np.ndarray, fix0: np.ndarray, t1: np.ndarray, fix1: np.ndarray,
              ) -> np.ndarray:
        """(N,) the speed from the last good fixes (lat, lon, alt rows) to the new ones."""
        return jump_speed(t0, fix0[:, 0], fix0[:, 1], fix0[:, 2], t1, fix1[:, 0], fix1[:, 1],
                          fix1[:, 2])

    def jump_reason(self, speed: float, dt: float, fix0: np.ndarray, fix1: np.ndarray) -> str:
        column = jump_column(*fix0.tolist(), *fix1.tolist())
        return (f"column '{column}': the fix jumps {speed * dt:.4g} m in {dt:.3g} s from the "
                f"drone's last good row ({speed:.4g} m/s, over "
                f"data.plausibility.max_jump_speed_mps = {self.limits.max_jump_speed_mps:g} "
                "m/s): a position glitch; the drone's state is kept")


class StartCheck:
    """Whether a drone's first row is in the air, when that matters to the model's inputs."""

    def __init__(self, features: list[str], target: str, data_cfg: Mapping[str, Any]) -> None:
        # inputs relative to the first fix (height above take-off, e/n/u); an absolute target
        # is a position relative to it too
        self.depends = [f for f in features if f in ORIGIN_RELATIVE] + (
            ["the trajectory target (absolute)"] if target == "absolute" else [])
        self.lift_a = float(data_cfg.get("airborne", {}).get("min_current_a", 10.0))

    def warning(self, drone: str, current_a: float) -> str | None:
        """The warning for a drone whose first row draws lifting current, else None."""
        if not self.depends or not current_a >= self.lift_a:
            return None
        return (f"drone {drone}'s stream starts with the motors lifting (battery current "
                f"{current_a:.3g} A >= data.airborne.min_current_a = {self.lift_a:g} A): it is "
                "in the air or taking off, and its first fix, the ENU origin, may be above the "
                f"ground; the model's {', '.join(self.depends)} "
                f"{'is' if len(self.depends) == 1 else 'are'} relative to that origin, so "
                "its predictions may be off")
