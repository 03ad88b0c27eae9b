"""A fleet's state as rows of arrays, and the rounds that advance many drones at once.

`FleetBuffers` holds, for every drone (a slot), its last WS steps, its predictions awaiting their
time (position and region radius) and the state of its resampler. A push of rows is handled in
rounds (`occurrence`, `rounds`): every drone's first row at once, then every second, ...; within
a round no drone is twice, so a round is a few array operations whatever the fleet's size.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from mlfst.kinematics import RESAMPLED


def occurrence(keys: np.ndarray) -> np.ndarray:
    """(N,): for each entry, how many earlier entries have the same key (0 for the first)."""
    n = len(keys)
    if n < 2:
        return np.zeros(n, np.int64)
    order = np.argsort(keys, kind="stable")
    sorted_keys = keys[order]
    starts = np.r_[True, sorted_keys[1:] != sorted_keys[:-1]]
    first = np.maximum.accumulate(np.where(starts, np.arange(n), 0))
    out = np.empty(n, np.int64)
    out[order] = np.arange(n) - first
    return out


def rounds(occ: np.ndarray) -> list[np.ndarray]:
    """Indices by `occurrence`: the first entry of every key, then the second, ...; each round
    ascending and without a repeated key, so a round can be handled as one array operation."""
    if not occ.any():  # the usual case: every key once
        return [np.arange(len(occ))] if len(occ) else []
    order = np.argsort(occ, kind="stable")
    return np.split(order, np.cumsum(np.bincount(occ))[:-1])


class FleetBuffers:
    """Every drone's last WS steps, its predictions awaiting their time and its resampler
    state, as arrays (a slot per drone).

    Steps go into a mirrored ring of 2*WS per drone (written at j and j + WS), so the last WS
    steps are always one contiguous slice and a batch of windows is one fancy index. Pending
    predictions: per drone and horizon, a ring indexed by target step. Arrays rather than Python
    objects, so a whole fleet advances in a few array operations and costs the garbage
    collector nothing.
    """

    def __init__(self, ws: int, n_step: int, horizon_steps: Sequence[int],
                 n_chan: int = len(RESAMPLED), n_local: int = 0, n_cells: int = 1) -> None:
        self.ws, self.n_step, self.n_chan, self.n_local = ws, n_step, n_chan, n_local
        self.n_cells = n_cells
        self.h = np.asarray(horizon_steps, dtype=np.int64)
        self.ring = int(self.h.max(initial=0)) + 1
        self.n = 0
        # (drones, 2 WS, n_step) mirrored ring: the step channels that the features relative to
        # a window's last step are made of, unscaled
        self.steps: np.ndarray
        self.pos: np.ndarray       # (drones, 2 WS, 3) ENU, likewise
        # (drones, 2 WS, n_local) likewise: the scaled step-local features, each in its column
        # of the model's input (the monitor fills the other columns per window)
        self.local: np.ndarray
        self.origin: np.ndarray    # (drones, 3) first fix: lat, lon, alt
        self.pend_k: np.ndarray    # (drones, H, ring) target step of a pending prediction
        self.pend_pos: np.ndarray  # (drones, H, ring, 3) its ENU position
        self.pend_rad: np.ndarray  # (drones, H, ring) its region's radius (NaN: none)
        self.pend_cell: np.ndarray  # (drones, H, ring) its window's calibration cell
        # (drones, cells, H) the online regions' log scale on the radius
        self.log_scale: np.ndarray
        # the resampler, per drone: its last accepted row (time, channels with the quaternion
        # sign-continuous, the quaternion as logged and the sign the chain gave it), the last
        # grid step emitted, its segment; where its window run and yaw unwrapping stand
        self.t: np.ndarray
        self.v: np.ndarray
        self.q_raw: np.ndarray
        self.sign: np.ndarray
        self.last_k: np.ndarray
        self.segment: np.ndarray
        self.buf_segment: np.ndarray
        self.seg_steps: np.ndarray
        self.yaw_segment: np.ndarray
        self.yaw_raw: np.ndarray
        self.yaw_fix: np.ndarray
        self._grow(16)

    def _grow(self, cap: int) -> None:
        """Room for `cap` drones, keeping what is there."""
        f64, i64 = np.float64, np.int64
        # a new drone: no row yet (time -inf, so its first row starts segment 0)
        layout = {"steps": ((2 * self.ws, self.n_step), np.float32, 0.0),
                  "pos": ((2 * self.ws, 3), f64, 0.0), "origin": ((3,), f64, 0.0),
                  "local": ((2 * self.ws, self.n_local), np.float32, 0.0),
                  "pend_k": ((len(self.h), self.ring), i64, -1),
                  "pend_pos": ((len(self.h), self.ring, 3), f64, 0.0),
                  "pend_rad": ((len(self.h), self.ring), f64, np.nan),
                  "pend_cell": ((len(self.h), self.ring), i64, 0),
                  "log_scale": ((self.n_cells, len(self.h)), f64, 0.0),
                  "t": ((), f64, -np.inf), "v": ((self.n_chan,), f64, 0.0),
                  "q_raw": ((4,), f64, 0.0), "sign": ((), f64, 1.0),
                  "last_k": ((), i64, -(1 << 62)), "segment": ((), i64, -1),
                  "buf_segment": ((), i64, -1), "seg_steps": ((), i64, 0),
                  "yaw_segment": ((), i64, -1), "yaw_raw": ((), f64, 0.0),
                  "yaw_fix": ((), f64, 0.0)}
        for name, (shape, dtype, fill) in layout.items():
            new = np.full((cap, *shape), fill, dtype=dtype)
            old = getattr(self, name, None)
            if old is not None:
                new[:len(old)] = old
            setattr(self, name, new)

    def add(self, origin: Sequence[float], q_raw: Sequence[float] | None = None) -> int:
        """A new drone's slot; its first fix is its ENU origin, its first quaternion (as
        logged) where its sign chain starts."""
        if self.n == len(self.steps):
            self._grow(2 * self.n)
        slot, self.n = self.n, self.n + 1
        self.origin[slot] = origin
        if q_raw is not None:
            self.q_raw[slot] = q_raw
        return slot

    def write(self, slots: np.ndarray, p: np.ndarray, steps: np.ndarray, pos: np.ndarray,
              local: np.ndarray | None = None) -> None:
        """The p-th step of each drone's current window run (one step per drone), with its
        step-local features (scaled) when the buffers keep them."""
        j = p % self.ws
        self.steps[slots, j] = self.steps[slots, j + self.ws] = steps
        self.pos[slots, j] = self.pos[slots, j + self.ws] = pos
        if local is not None:
            self.local[slots, j] = self.local[slots, j + self.ws] = local

    def _index(self, slots: np.ndarray, p: np.ndarray) -> np.ndarray:
        """(B, WS) rows of the buffers flattened to (drones * 2 WS, ...) of the windows ending at
        step p: np.take gathers them faster than a two-array fancy index."""
        return (slots * 2 * self.ws + (p + 1) % self.ws)[:, None] + np.arange(self.ws)[None, :]

    @staticmethod
    def _take(ring: np.ndarray, idx: np.ndarray) -> np.ndarray:
        if not ring.shape[-1]:
            return np.zeros((*idx.shape, 0), ring.dtype)
        return np.take(ring.reshape(-1, ring.shape[-1]), idx, axis=0)

    def local_windows(self, slots: np.ndarray, p: np.ndarray) -> np.ndarray:
        """(B, WS, n_local) the step-local features of the windows ending at step p."""
        return self._take(self.local, self._index(slots, p))

    def windows(self, slots: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(B, WS, F) scaled steps and (B, WS, 3) ENU of the windows ending at step p."""
        idx = self._index(slots, p)
        return self._take(self.steps, idx), self._take(self.pos, idx)

    def score(self, slots: np.ndarray, k: np.ndarray, pos: np.ndarray,
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(B, H) each: the distance from `pos` to what was predicted for step k, the radius of
        the region predicted with it (NaN where nothing was predicted) and its window's cell."""
        h, r = np.arange(len(self.h))[None, :], (k % self.ring)[:, None]
        where = (slots[:, None], h, r)
        dist = np.linalg.norm(self.pend_pos[where] - pos[:, None, :], axis=-1)
        due = self.pend_k[where] == k[:, None]
        return (np.where(due, dist, np.nan), np.where(due, self.pend_rad[where], np.nan),
                self.pend_cell[where])

    def expect(self, slots: np.ndarray, k: np.ndarray, at: np.ndarray, radius: np.ndarray,
               cells: np.ndarray | None = None) -> None:
        """Predicted ENU positions (B, H, 3), their regions' radii (B, H) for the steps
        k + horizon steps, and their windows' cells (B,)."""
        targets = k[:, None] + self.h[None, :]
        where = (slots[:, None], np.arange(len(self.h))[None, :], targets % self.ring)
        self.pend_k[where], self.pend_pos[where], self.pend_rad[where] = targets, at, radius
        if cells is not None:
            self.pend_cell[where] = np.asarray(cells)[:, None]
