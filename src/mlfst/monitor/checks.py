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

A stream that starts in the air makes its first fix, the ENU origin, a point above ground;
`StartCheck` says so when the model's inputs depend on that origin.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mlfst.data.plausibility import (
    QUATERNION,
    RANGES,
    VECTORS,
    Limits,
    failing,
    first_failure,
    height_glitches,
    jump_column,
    jump_speed,
    row_checks,
)
from mlfst.data.schema import FLIGHT_COLUMNS
from mlfst.kinematics import ORIGIN_RELATIVE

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
        self.first_only: set[int] = set()   # slots whose only good row is their first fix
        # slot -> (time, fix, count) of its latest rejected fixes that agree with each other
        self._runs: dict[int, tuple[float, np.ndarray, int]] = {}

    def positions(self, slots: np.ndarray, prev_t: np.ndarray, prev_fix: np.ndarray,
                  origin: np.ndarray, t: np.ndarray, fix: np.ndarray, live: np.ndarray,
                  ) -> tuple[np.ndarray, list[tuple[int, str]], np.ndarray, Restarts]:
        """One round (no slot twice) of fixes (lat, lon, alt) checked against each drone's
        state: the glitch rows with their reasons, and the rows where a drone starts again.
        `live`: rows still in play (not late)."""
        seen = np.isfinite(prev_t) & live
        speed = self.jumps(prev_t, prev_fix, t, fix)
        jump = seen & ~(speed <= self.limits.max_jump_speed_mps)
        high = seen & ~jump & self.height(fix[:, 2], origin[:, 2])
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
                reasons.append((i, self.height_reason(float(fix[i, 2]), float(origin[i, 2]))))
        for slot in slots[restart].tolist():
            self._runs.pop(slot, None)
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
        checks = row_checks(cols, self.limits)
        bad = failing(checks, len(values))
        return ~bad, [(int(i), f"{first_failure(checks, int(i))}; the drone's state is kept")
                      for i in np.flatnonzero(bad)]

    def height(self, alt: np.ndarray, alt0: np.ndarray) -> np.ndarray:
        """(N,) bool: altitudes outside data.plausibility.height_m of the first fixes alt0."""
        return height_glitches(alt, alt0, self.limits.height_m)

    def height_reason(self, alt: float, alt0: float) -> str:
        lo, hi = self.limits.height_m
        return (f"column 'position_z': altitude {alt:.6g} m is {alt - alt0:.4g} m from the "
                f"drone's first fix ({alt0:.6g} m), outside data.plausibility.height_m "
                f"[{lo:g}, {hi:g}] m: a glitch; the drone's state is kept")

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
