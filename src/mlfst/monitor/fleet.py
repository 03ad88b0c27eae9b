"""The monitor's core: a fleet's telemetry rows in, one record per drone and 10 Hz step out.

`Monitor.push(rows)` takes raw CMU-format telemetry rows of any drones, in arrival order, and
returns one record per grid step whose input window is full (`push_lines`: the same records as
JSON lines). Per drone it does the offline preparation incrementally, calling the functions that
`prepare.prepare_flight` and the windows stage call, so that streaming equals offline by
construction. Every drone's state is a row of arrays (`FleetBuffers`), so a fleet's batch is
handled in rounds of array operations: every drone's first row of the batch, then every second,
... (the order-dependent steps are per drone, never across drones):

- rows come parsed (`rows.RowParser`: a CSV line's fields to a `RowBatch`; a log's or a MAVLink
  link's rows through `rows.table_rows`) and are judged by `checks.RowChecks` (the limits of
  `data.plausibility`, as validate and prepare apply them; a skipped row is said with its line);
- a rolling resampler: each raw row emits the grid steps since the previous one (validate's
  `grid_ranges`), interpolated between the two rows as np.interp does; a gap over
  data.max_gap_s starts a new segment and empties the drone's window (nothing is interpolated
  across it);
- the quaternion's sign chain carried on per drone (`kinematics.sign_steps`), then the step
  channels of `kinematics.step_channels`: ENU with the origin at the drone's first fix, body
  velocity rotated to ENU, yaw unwrapped within the segment (`kinematics.unwrap_steps`);
- the windows of every drone that advanced become the model's features
  (`kinematics.window_features`), are scaled with the checkpoint's scaler and run in one
  forward pass (`backends.Predictor`: torch or onnxruntime); predictions go back to latitude,
  longitude and altitude, each with its region's radius (the spread head's output times the
  conformal factor of `level` for the window's cell, as `WindowForecast.radius` offline, times
  the drone's online scale) and the anticipated
  states at its horizon; each is scored against where the drone is when its time comes (1, 2,
  3 s later), beside the radius given with it (`--alert`: outside it), and that pair moves the
  drone's online scale for the horizon in the cell of the window it was predicted from
  (`regions.online_step`, step `gamma`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from typing import Any, TypeVar

import numpy as np
import pymap3d

from mlfst import STATES
from mlfst.data.validate import grid_ranges
from mlfst.kinematics import (
    LINEAR_CHANNELS,
    QUAT,
    RESAMPLED,
    STEP_CHANNELS,
    channels_for,
    constant_velocity,
    from_target,
    sign_steps,
    step_channels,
    steps_ahead,
    unwrap_steps,
    wind_components,
    window_features,
    with_still_fallback,
)
from mlfst.monitor.backends import ForwardPipe, Predictor
from mlfst.monitor.buffers import FleetBuffers, occurrence, rounds
from mlfst.monitor.checks import RowChecks, StartCheck
from mlfst.monitor.records import RecordFormat, Steps, drone_json
from mlfst.monitor.rows import COL, Row, RowBatch
from mlfst.regions import Regions, change_score, horizontal_speed, online_step

_I = {c: i for i, c in enumerate(RESAMPLED)}
_FROM_ROW = np.array([COL[c] for c in ("position_y", "position_x", "position_z",
                                       *LINEAR_CHANNELS, *QUAT)])
_QI = np.array([_I[c] for c in QUAT])
# Step columns the streaming preparation computes; the airborne flag (a centred filter) and
# per-flight parameters are not known live.
STREAMABLE = frozenset(STEP_CHANNELS)
T = TypeVar("T")


def step_local(channels: Sequence[str], features: Sequence[str], ws: int) -> np.ndarray:
    """(F,) bool: the features whose value at a step depends on that step alone (attitude,
    battery, rates, ...), not on the window's last step (positions relative to t, the heading
    frame): found by `window_features` itself on random windows, so that a feature added there
    is classified without a list here. The monitor computes those once per step, not once per
    window they are in."""
    rng = np.random.default_rng(0)
    x = rng.normal(size=(2, ws, len(channels))).astype(np.float32)
    pos = rng.normal(size=(2, ws, 3))
    whole = window_features(x, pos, channels, features)
    alone = window_features(x.reshape(-1, 1, len(channels)), pos.reshape(-1, 1, 3), channels,
                            features).reshape(whole.shape)
    return (whole == alone).all(axis=(0, 1))


def interp_channels(values: np.ndarray) -> np.ndarray:
    """(N, 21) rows to their (N, len(RESAMPLED)) channels, the wind angle as sine and cosine."""
    return np.column_stack([values[:, _FROM_ROW], *wind_components(values[:, COL["wind_angle"]])])


def interpolate(g: np.ndarray, t0: np.ndarray, v0: np.ndarray, t1: np.ndarray,
                v1: np.ndarray) -> np.ndarray:
    """(S, C): sample s between rows (t0[s], v0[s]) and (t1[s], v1[s]), as np.interp does it:
    its formula, and the end values exactly at and beyond the ends."""
    slope = (v1 - v0) / (t1 - t0)[:, None]
    out = slope * (g - t0)[:, None] + v0
    out = np.where((g >= t1)[:, None], v1, out)
    return np.where((g <= t0)[:, None], v0, out)



@dataclass
class Accepted:
    """The rows one push accepts, in arrival order, with the interval each interpolates over."""

    rows: np.ndarray         # (A,) index in the batch
    slots: np.ndarray
    segment: np.ndarray      # the drone's segment after the row
    k0: np.ndarray           # the grid steps the row emits: k0..k1 (none when k1 < k0)
    k1: np.ndarray
    t0: np.ndarray           # the previous row (time, channels); for a first fix or the row
    v0: np.ndarray           # after a gap, the row itself one second earlier (slope zero)
    t1: np.ndarray
    v1: np.ndarray

    @classmethod
    def joined(cls, parts: Sequence[Accepted]) -> Accepted:
        """The rounds' rows back in arrival order."""
        if len(parts) == 1:
            return parts[0]
        names = [f.name for f in fields(cls)]
        cat = {f: np.concatenate([getattr(p, f) for p in parts]) for f in names}
        order = np.argsort(cat["rows"], kind="stable")
        return cls(**{f: v[order] for f, v in cat.items()})


@dataclass
class Samples:
    """The grid steps that one push's rows emit, in arrival order."""

    slots: np.ndarray        # (S,) the drone's slot
    segment: np.ndarray      # (S,) the drone's segment when the step was emitted
    k: np.ndarray            # (S,) grid index: the step's time is k / hz
    values: np.ndarray       # (S, len(RESAMPLED)) interpolated channels

    def __len__(self) -> int:
        return len(self.k)


@dataclass
class Windows:
    """The full windows of one push, in step order, with what their records need."""

    slots: np.ndarray
    occurrence: np.ndarray   # 0 for a drone's first step in the push, 1 for its second, ...
    k: np.ndarray            # grid step index (t * hz)
    t: np.ndarray
    x: np.ndarray            # (B, WS, C) the channels of `Monitor._window_channels`, unscaled
    local: np.ndarray        # (B, WS, F) the step-local features, scaled, in their columns
    pos: np.ndarray          # (B, WS, 3) ENU
    vel: np.ndarray          # (B, 3) ENU velocity at t, float32 as in the step arrays
    yaw: np.ndarray          # (B,) yaw at t, the heading frame's angle
    geo: np.ndarray          # (B, 3) lat, lon, alt at t

    def __len__(self) -> int:
        return len(self.k)

    def part(self, a: int, b: int) -> Windows:
        """Windows a..b-1 (views)."""
        return Windows(**{f.name: getattr(self, f.name)[a:b] for f in fields(self)})


class Monitor:
    """Per-drone streaming preparation and batched prediction; see the module docstring."""

    def __init__(self, model: Predictor, alert_m: float | None = None,
                 level: float | None = None, alert: bool = False,
                 gamma: float | None = None, chunk: int | None = None) -> None:
        """`chunk`: run a push of many windows in chunks of that many, their forward passes on
        a worker thread (`backends.ForwardPipe`); None (the default): every push in one pass."""
        meta = model.meta
        # the regions' level: the model's evaluate.region_level unless asked for another
        level = float(meta.config["evaluate"]["region_level"] if level is None else level)
        self.model, self.meta, self.alert_m, self.level = model, meta, alert_m, level
        self.ws, self.hs, self.hz = meta.ws, meta.hs, meta.hz
        self.scaling = meta.scaling
        self.channels = list(self.scaling.channels)
        unknown = [c for c in self.channels if c not in STREAMABLE]
        if unknown:
            raise ValueError(f"feature channel(s) {unknown} cannot be computed from live "
                             f"telemetry; the monitor computes {sorted(STREAMABLE)}")
        data = meta.config["data"]
        self.max_gap_s = float(data["max_gap_s"])
        self.checks = RowChecks(data)
        self.start_check = StartCheck(list(self.scaling.features), meta.target, data)
        # (line, text) of warnings that are not about a skipped row; the caller reports them
        self.warnings: list[tuple[int, str]] = []
        horizons = meta.config["evaluate"]["horizons_s"]
        # (seconds ahead, as an int when whole; steps ahead), those the model predicts
        self.horizons = [(int(h) if float(h).is_integer() else float(h), steps_ahead(h, self.hz))
                         for h in horizons if 1 <= steps_ahead(h, self.hz) <= self.hs]
        self.h_idx = np.array([s - 1 for _, s in self.horizons], dtype=int)
        self.regions = meta.regions
        self.factor = self._factor(meta.regions, level, alert)
        # the online regions' step (0: the calibrated radii as they are)
        self.gamma = float(meta.config["evaluate"]["online_gamma"] if gamma is None else gamma)
        if self.gamma < 0:
            raise ValueError(f"the online regions' gamma must be >= 0, got {self.gamma}")
        # each horizon's anticipation head output (the one for the same step), or none
        ahead = [steps_ahead(a, self.hz) for a in meta.anticipate_s]
        self.ahead_idx = [ahead.index(s) if s in ahead else None for _, s in self.horizons]
        self.format = RecordFormat([h for h, _ in self.horizons], meta.threshold, alert_m,
                                   [a is not None for a in self.ahead_idx], alert, level)
        self.drones: dict[str, int] = {}    # drone id -> slot
        self.names: list[str] = []          # slot -> drone id
        self._ids: list[bytes] = []         # slot -> drone id as JSON (ASCII)
        # the buffers hold each step's channels that the features relative to the window's
        # last step need, unscaled, as the windows stage stores them (those features are
        # computed per window), and each step's step-local features, scaled, in their columns of
        # the model's input (computed once per step)
        features = list(self.scaling.features)
        self.local = step_local(self.channels, features, self.ws)
        self._local_names = [f for f, keep in zip(features, self.local, strict=True) if keep]
        self._window_names = [f for f, keep in zip(features, self.local, strict=True) if not keep]
        self._window_channels = [c for c in channels_for(self._window_names,
                                                         self.scaling.frame)
                                 if c in self.channels] if self._window_names else []
        self._local_cols = np.flatnonzero(self.local)
        self._window_cols = np.flatnonzero(~self.local)
        mean = np.asarray(self.scaling.feature_mean, np.float32)
        scale = np.asarray(self.scaling.feature_scale, np.float32)
        self._local_scale = (mean[self.local], scale[self.local])
        self._window_scale = (mean[~self.local], scale[~self.local])
        self.buffers = FleetBuffers(self.ws, len(self._window_channels),
                                    [s for _, s in self.horizons], n_local=len(features),
                                    n_cells=1 if self.factor is None else len(self.factor))
        self._pipe = ForwardPipe(model, chunk)

    def _factor(self, regions: Regions | None, level: float, alert: bool) -> np.ndarray | None:
        """(G, H) the conformal factor at `level` of each cell for each horizon's step (radius =
        factor * spread); None for a model without regions. ValueError for an uncalibrated
        level."""
        if regions is None:
            if alert:
                raise ValueError("--alert compares the drone with the regions predicted "
                                 "earlier, and this model carries none (it was trained before "
                                 "regions were calibrated: retrain it with the train stage)")
            return None
        factor = regions.cell_factors(level)   # names the calibrated levels when not one
        if factor.shape[1] != self.hs:
            raise ValueError(f"the model's regions cover {factor.shape[1]} future steps, its "
                             f"trajectory {self.hs}")
        return factor[:, self.h_idx]

    @property
    def has_regions(self) -> bool:
        return self.factor is not None

    # the public steps

    def push(self, rows: RowBatch | Sequence[Row]) -> tuple[list[dict[str, Any]],
                                                            list[tuple[int, str]]]:
        """Records for every step whose window filled, and (line, reason) of rows skipped."""
        steps, bad = self.advance(rows)
        return self.format.dicts(steps, [self.names[i] for i in steps.slots.tolist()]), bad

    def push_lines(self, rows: RowBatch | Sequence[Row]) -> tuple[bytes, Steps,
                                                                  list[tuple[int, str]]]:
        """As `push`, the records as JSON lines (and as arrays, for counting)."""
        parts, bad = self._advance(rows, self._lines)
        if len(parts) == 1:
            return *parts[0], bad
        return b"".join(t for t, _ in parts), Steps.joined([s for _, s in parts]), bad

    def advance(self, rows: RowBatch | Sequence[Row]) -> tuple[Steps, list[tuple[int, str]]]:
        """The rows through resampling, the buffers and the model: the steps as arrays."""
        parts, bad = self._advance(rows, lambda s: s)
        return (parts[0] if len(parts) == 1 else Steps.joined(parts)), bad

    def _lines(self, steps: Steps) -> tuple[bytes, Steps]:
        ids = self._ids
        return self.format.lines(steps, [ids[i] for i in steps.slots.tolist()]), steps

    def _advance(self, rows: RowBatch | Sequence[Row], each: Callable[[Steps], T],
                 ) -> tuple[list[T], list[tuple[int, str]]]:
        """`each` of the steps, in step order: of them all, or of each chunk of a push big
        enough to be cut (`backends.ForwardPipe`: while the worker thread runs the chunks'
        forward passes, this one builds the later chunks' inputs, then makes each chunk's
        records as its pass is done)."""
        batch = rows if isinstance(rows, RowBatch) else RowBatch.of(rows)
        samples, bad = self._resample(batch)
        windows = self._windows(samples) if len(samples) else None
        if windows is None or not len(windows):
            return [each(Steps.empty(len(self.horizons)))], bad
        cuts = self._pipe.cuts(len(windows))
        if cuts is None:
            return [each(self._predict(windows))], bad
        parts = [windows.part(a, b) for a, b in cuts]
        # every chunk's inputs first: the worker runs their forward passes back to back
        futures = [self._pipe.submit(self._inputs(p)) for p in parts]
        return [each(self._predict(p, f.result())) for p, f in zip(parts, futures, strict=True)
                ], bad

    # resampling

    def _slots(self, batch: RowBatch, chans: np.ndarray) -> np.ndarray:
        """Each row's drone slot; a drone seen for the first time gets one at its first row."""
        drones, get = batch.drones, self.drones.get
        slots = [get(d, -1) for d in drones]
        if -1 in slots:
            for i, d in enumerate(drones):
                if slots[i] < 0:
                    slots[i] = self.drones[d] if d in self.drones else self._add(
                        d, chans[i], batch.values[i], batch.lines[i])
        return np.array(slots, dtype=np.int64)

    def _add(self, drone: str, chans: np.ndarray, row: np.ndarray, line: int) -> int:
        # the ENU origin is the drone's first fix; its sign chain starts at its first row
        warning = self.start_check.warning(drone, float(row[COL["battery_current"]]))
        if warning:
            self.warnings.append((line, warning))
        slot = self.buffers.add(chans[:3], chans[_QI])
        self.warnings += [(line, text) for text in self.checks.start(slot, drone, row)]
        self.drones[drone] = slot
        self.names.append(drone)
        self._ids.append(drone_json(drone))
        return slot

    def _resample(self, batch: RowBatch) -> tuple[Samples, list[tuple[int, str]]]:
        """The grid steps the rows emit, per drone, as prepare_flight lays them.

        The order-dependent part (times, gaps, grid indices, the quaternion's sign chain) runs
        in rounds: every drone's first row in the batch at once, then every second, ...; the
        interpolation of every step at once.
        """
        # a glitch row is skipped before it can become a drone's first fix
        plausible, skipped = self.checks.on_their_own(batch.values)
        bad = [(batch.lines[i], why) for i, why in skipped]
        if skipped:
            batch = batch.take(np.flatnonzero(plausible))
        chans = interp_channels(batch.values)
        slots = self._slots(batch, chans)
        times = batch.values[:, COL["time"]]
        parts, late, notes = [], [], []
        for rows in rounds(occurrence(slots)):
            part, skipped_rows, restarts = self._accept(rows, slots[rows], times[rows],
                                                        chans[rows])
            parts.append(part)
            late += skipped_rows
            notes += restarts
        bad += [(batch.lines[i], why.format(drone=batch.drones[i])) for i, why in sorted(late)]
        self.warnings += [(batch.lines[i], why.format(drone=batch.drones[i]))
                          for i, why in sorted(notes)]
        if not parts:
            return Samples(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.int64),
                           np.zeros((0, len(RESAMPLED)))), bad
        a = Accepted.joined(parts)
        counts = np.maximum(a.k1 - a.k0 + 1, 0)
        which = np.repeat(np.arange(len(a.rows)), counts)
        k = np.repeat(a.k0, counts) + (np.arange(len(which))
                                       - np.repeat(np.cumsum(counts) - counts, counts))
        values = interpolate(k / self.hz, a.t0[which], a.v0[which], a.t1[which], a.v1[which])
        return Samples(a.slots[which], a.segment[which], k, values), bad

    def _accept(self, rows: np.ndarray, slots: np.ndarray, t: np.ndarray, chans: np.ndarray,
                ) -> tuple[Accepted, list[tuple[int, str]], list[tuple[int, str]]]:
        """One round (no drone twice): the rows whose time is after their drone's last and
        whose fix is plausible from its state (`RowChecks.positions`), the interval each
        interpolates over, and the drones' state moved on to them; (row, reason with a {drone}
        to fill in) of the others, and of the rows where a drone's stream starts again."""
        b = self.buffers
        prev_t = b.t[slots]
        late, why, resynced = self.checks.times(slots, prev_t, t)
        skipped = [(int(rows[i]), text) for i, text in why]
        glitch, reasons, restart, notes = self.checks.positions(
            slots, prev_t, b.v[slots, :3], b.origin[slots], t, chans[:, :3], ~late)
        skipped += [(int(rows[i]), why) for i, why in reasons]
        restarts = [(int(rows[i]), text) for i, text in notes.text + resynced]
        if restart.any():  # the stream starts again at these rows: a new segment
            prev_t = np.where(restart, -np.inf, prev_t)
            b.origin[slots[notes.first]] = chans[notes.first, :3]
        late |= glitch
        if late.any():
            ok = ~late
            rows, slots, t, chans, prev_t = rows[ok], slots[ok], t[ok], chans[ok], prev_t[ok]
        # a first row (previous time -inf) or a gap: a new segment starts, nothing is
        # interpolated across it
        between = t - prev_t <= self.max_gap_s
        k0, k1 = grid_ranges(np.where(between, prev_t, t), t, self.hz)
        k0 = np.where(between, np.maximum(k0, b.last_k[slots] + 1), k0)
        b.segment[slots] += ~between
        # the quaternion's sign chain, one row on (`kinematics.sign_continuous`)
        q = chans[:, _QI]
        sign = sign_steps(q, b.q_raw[slots], b.sign[slots])
        fixed = chans.copy()
        fixed[:, _QI] *= sign[:, None]
        out = Accepted(rows, slots, b.segment[slots], k0, k1,
                       np.where(between, prev_t, t - 1.0),
                       np.where(between[:, None], b.v[slots], fixed), t, fixed)
        b.t[slots], b.v[slots], b.q_raw[slots], b.sign[slots] = t, fixed, q, sign
        b.last_k[slots] = np.where(k1 >= k0, k1, b.last_k[slots])
        return out, skipped, restarts

    # the step channels, as prepare_flight computes them

    def _columns(self, samples: Samples, by_round: list[np.ndarray]) -> dict[str, np.ndarray]:
        cols = {name: samples.values[:, i] for i, name in enumerate(RESAMPLED)}
        origin = self.buffers.origin[samples.slots]
        cols.update(step_channels(cols, origin.T,
                                  lambda raw: self._unwrapped_yaw(samples, by_round, raw)))
        return cols

    def _unwrapped_yaw(self, samples: Samples, by_round: list[np.ndarray],
                       raw: np.ndarray) -> np.ndarray:
        """Yaw unwrapped within each drone's segment, as yaw_enu does over a whole segment."""
        b, out = self.buffers, raw.copy()
        for m in by_round:
            slots, seg, r = samples.slots[m], samples.segment[m], raw[m]
            fix = np.where(seg == b.yaw_segment[slots],
                           unwrap_steps(b.yaw_raw[slots], r, b.yaw_fix[slots]), 0.0)
            b.yaw_segment[slots], b.yaw_raw[slots], b.yaw_fix[slots] = seg, r, fix
            out[m] = np.where(fix != 0, r + fix, r)
        return out

    def _windows(self, samples: Samples) -> Windows:
        """Write the samples into the buffers and gather the windows that are full."""
        occ = occurrence(samples.slots)
        by_round = rounds(occ)
        cols = self._columns(samples, by_round)
        steps = np.column_stack([cols[c] for c in self.channels]).astype(np.float32)
        pos = np.column_stack([cols["e"], cols["n"], cols["u"]])
        b = self.buffers
        # the step-local features, each step once (scaled as `scale_inputs` scales them), in
        # their columns of the model's input
        mean, scale = self._local_scale
        local = np.zeros((len(samples), len(self.local)), np.float32)
        local[:, self._local_cols] = (window_features(
            steps[:, None, :], pos[:, None, :], self.channels, self._local_names)[:, 0, :]
            - mean) / scale
        steps = np.column_stack([cols[c] for c in self._window_channels]).astype(
            np.float32) if self._window_channels else np.zeros((len(samples), 0), np.float32)
        got, xs, ps, ls = [], [], [], []
        # a drone's second step in this push must not overwrite its first window before it
        # is gathered: write and gather one step per drone at a time
        for m in by_round:
            slots, seg = samples.slots[m], samples.segment[m]
            fresh = seg != b.buf_segment[slots]   # a gap: the window starts again
            b.seg_steps[slots] = np.where(fresh, 0, b.seg_steps[slots])
            b.buf_segment[slots] = seg
            p = b.seg_steps[slots]
            b.seg_steps[slots] = p + 1
            b.write(slots, p, steps[m], pos[m], local[m])
            full = p >= self.ws - 1
            x, w_pos = b.windows(slots[full], p[full])
            got.append(m[full])
            xs.append(x)
            ps.append(w_pos)
            ls.append(b.local_windows(slots[full], p[full]))
        which = np.concatenate(got)
        x, w_pos, w_local = ((xs[0], ps[0], ls[0]) if len(xs) == 1 else
                             (np.concatenate(xs), np.concatenate(ps), np.concatenate(ls)))
        if len(xs) > 1:   # back in step order
            order = np.argsort(which, kind="stable")
            which, x, w_pos, w_local = which[order], x[order], w_pos[order], w_local[order]
        k = samples.k[which]
        return Windows(
            slots=samples.slots[which], occurrence=occ[which], k=k, t=k / self.hz, x=x,
            local=w_local, pos=w_pos,
            vel=np.column_stack([cols["ve"], cols["vn"], cols["vu"]])[which].astype(np.float32),
            yaw=cols["yaw"][which],
            geo=np.column_stack([cols["lat"], cols["lon"], cols["alt"]])[which])

    # prediction

    def _inputs(self, w: Windows) -> np.ndarray:
        """(B, WS, F) scaled model inputs: the windows stage's own arithmetic, the step-local
        features from the buffers (already in their columns) and the others (relative to the
        window's last step) now."""
        out = w.local   # a fresh array, gathered from the buffers
        if self._window_names:
            mean, scale = self._window_scale
            rel = window_features(w.x, w.pos, self._window_channels, self._window_names)
            # (rel - mean) / scale, in place: the same float32 arithmetic
            np.subtract(rel, mean, out=rel)
            np.divide(rel, scale, out=rel)
            out[..., self._window_cols] = rel
        return out

    def _outputs(self, out: np.ndarray, b: int) -> tuple[np.ndarray, ...]:
        """The network's output for b windows in blocks (`ExportedMLFST`): state probabilities
        (B, 5), the trajectory in the target space (B, HS, 3), the anticipated states (B, A, 5)
        and the spread (B, HS)."""
        out = np.asarray(out)
        n, hs = len(STATES), self.hs
        if out.shape != (b, self.meta.output_width):
            raise ValueError(f"the model gave outputs of shape {out.shape}, expected "
                             f"({b}, {self.meta.output_width}): state probabilities, {hs} "
                             f"trajectory steps, {len(self.meta.anticipate_s)} anticipation "
                             f"horizons and {hs} spreads (export it again with this version)")
        a0 = n + 3 * hs
        a1 = a0 + n * len(self.meta.anticipate_s)
        return (out[:, :n], out[:, n:a0].reshape(b, hs, 3).astype(np.float64),
                out[:, a0:a1].reshape(b, -1, n), out[:, a1:].astype(np.float64))

    def _displacement(self, traj: np.ndarray, past_pos: np.ndarray, vel: np.ndarray,
                      yaw: np.ndarray, change: np.ndarray) -> np.ndarray:
        """(B, H, 3) ENU displacements from t at the horizons' steps: `to_displacement` of the
        (B, HS, 3) predictions (`kinematics.from_target`), on those steps only, with the same
        arithmetic for each (the turn back to ENU is per step; constant velocity is added as
        `from_target` adds it), then the still-window fallback as `forecast_windows` applies
        it; `past_pos` (B, WS, 3): the windows' positions, `change` (B,) the expected change
        of state (`regions.change_score`)."""
        past_pos = np.asarray(past_pos, np.float64)
        pos, vel = past_pos[:, -1], np.asarray(vel, np.float64)
        yaw, target = np.asarray(yaw, np.float64), self.meta.target
        at = traj[:, self.h_idx]
        if target != "cv_residual":
            disp = from_target(at, pos, vel, yaw, self.hz, target, self.scaling.frame)
        else:
            disp = from_target(at, pos, vel, yaw, self.hz, "displacement", self.scaling.frame)
            disp = disp + constant_velocity(vel, self.hs, self.hz)[:, self.h_idx]
        return with_still_fallback(disp, past_pos, change, self.h_idx + 1, self.hz,
                                   self.meta.still)

    def _predict(self, w: Windows, out: np.ndarray | None = None) -> Steps:
        """The windows' records; `out`: the network's output for them, when already run."""
        b, n_h = len(w), len(self.horizons)
        if out is None:
            out = self.model.run(self._inputs(w))
        probs, traj, ahead_all, spread = self._outputs(out, b)
        pos_t = w.pos[:, -1]
        change = change_score(probs, ahead_all)
        at = pos_t[:, None, :] + self._displacement(traj, w.pos, w.vel, w.yaw, change)
        origin = self.buffers.origin[w.slots][:, None, :]
        lat, lon, alt = pymap3d.enu2geodetic(at[..., 0], at[..., 1], at[..., 2], origin[..., 0],
                                             origin[..., 1], origin[..., 2])
        if self.factor is not None:
            cells = self.regions.cells(horizontal_speed(w.vel), change)
            base = spread[:, self.h_idx] * self.factor[cells]
        else:
            cells, base = np.zeros(b, np.int64), np.full((b, n_h), np.nan)
        radius = base.copy()
        ahead = np.full((b, n_h, len(STATES)), np.nan, np.float32)
        for j, a in enumerate(self.ahead_idx):
            if a is not None:
                ahead[:, j] = ahead_all[:, a]
        # a drone's later steps in this push are scored against predictions made in it: one
        # step per drone at a time, in order
        errors, given = np.empty((b, n_h)), np.empty((b, n_h))
        alpha, online = 1.0 - self.level, self.gamma > 0 and self.factor is not None
        bufs = self.buffers
        h = np.arange(n_h)[None, :]
        for m in rounds(w.occurrence):
            slots = w.slots[m]
            errors[m], given[m], given_cell = bufs.score(slots, w.k[m], pos_t[m])
            if online:
                # each error paired with the radius given h earlier moves the drone's scale in
                # the cell of the window that radius came from
                paired = np.isfinite(errors[m]) & np.isfinite(given[m])
                at_given = (slots[:, None], given_cell, h)
                scale = bufs.log_scale[at_given]
                bufs.log_scale[at_given] = np.where(
                    paired, online_step(scale, errors[m] > given[m], alpha, self.gamma), scale)
                radius[m] = base[m] * np.exp(bufs.log_scale[slots[:, None], cells[m][:, None], h])
            bufs.expect(slots, w.k[m], at[m], radius[m], cells[m])
        return Steps(w.slots, w.t, w.geo, probs, np.stack([lat, lon, alt], axis=-1), errors,
                     radius, ahead, given)
