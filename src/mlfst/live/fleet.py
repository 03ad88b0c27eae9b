"""What the page shows, kept from the monitor's own records: `LiveFleet`.

The monitor's records come in (`ingest`, from each source's thread, as the arrays its JSON lines
are printed from) and become, per drone, a
summary (where it is in metres east and north of the fleet's origin, the first position the
page saw; state and probability; speed; height above its first fix; the predicted points with
their region radii; errors against the radius given for them; its last alert), its recent
track and a ring of its last minutes (the followed drone's timeline and error plot). The web
side takes the drones changed since its last look (`changes`) a few times a second, or all of
them (`snapshot`) for a page that connects. Everything is bounded: the track and the ring by
time, the lists of messages by count.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
import orjson
import pymap3d

from mlfst import STATES
from mlfst.monitor.records import Steps

N_STATES = len(STATES)
MESSAGES = 30  # bad-row and warning messages kept for the page


def _r(x: float, nd: int) -> float | None:
    return round(x, nd) if math.isfinite(x) else None


class Drone:
    """One drone's summary, track and ring of recent steps (see the module docstring)."""

    def __init__(self, drone_id: str, source: str, n_h: int, track_n: int, ring_n: int,
                 ) -> None:
        self.id, self.source = drone_id, source
        self.summary: dict[str, Any] | None = None
        self.latest: tuple[Any, ...] | None = None
        self.track: deque[tuple[float, float, float, float]] = deque(maxlen=track_n)
        self.ring_t = np.full(ring_n, np.nan)                       # flight time of each row
        self.ring = np.full((ring_n, N_STATES + 2 * n_h), np.nan, np.float32)
        self.ring_at = 0                                            # rows written in all
        self.alerts = 0
        self.last_alert: dict[str, Any] | None = None
        self.first_alt = math.nan                 # altitude of its first fix
        self.records = 0
        self.sent = 0                             # records whose track points went out

    def ring_rows(self, after: float = -math.inf) -> list[list[float | None]]:
        """The ring's rows (t, 5 probabilities, errors, radii given) with t after `after`,
        oldest first."""
        n = len(self.ring_t)
        k = min(self.ring_at, n)
        idx = (np.arange(self.ring_at - k, self.ring_at) % n)
        t = self.ring_t[idx]
        keep = idx[t > after]
        if not len(keep):
            return []
        block = np.column_stack([self.ring_t[keep], np.round(self.ring[keep].astype(np.float64),
                                                             3)])
        return np.where(np.isnan(block), None, block).tolist()


class LiveFleet:
    """The fleet as the page shows it; thread-safe (the sources write, the web side reads)."""

    def __init__(self, horizons_s: Sequence[float], hz: float, level: float,
                 stale_s: float = 2.0, track_s: float = 30.0, history_s: float = 180.0,
                 alert_hold_s: float = 5.0, options: dict[str, Any] | None = None) -> None:
        self.horizons_s, self.hz, self.level = list(horizons_s), hz, level
        self.track_n, self.ring_n = max(2, round(track_s * hz)), max(2, round(history_s * hz))
        self.config = {"states": list(STATES), "horizons_s": self.horizons_s, "hz": hz,
                       "level": level, "stale_s": stale_s, "track_s": track_s,
                       "history_s": history_s, "alert_hold_s": alert_hold_s,
                       **(options or {})}
        self.lock = threading.Lock()
        self.origin: tuple[float, float, float] | None = None
        self.drones: dict[str, Drone] = {}
        self._changed: set[str] = set()
        self.counts = {"rows": 0, "bad": 0, "records": 0, "alerts": 0}
        self.sources: dict[str, dict[str, Any]] = {}
        self.messages: deque[dict[str, Any]] = deque(maxlen=MESSAGES)
        self.row_wall: dict[str, float] = {}   # drone -> server time of its last row
        self.first_alt: dict[str, float] = {}  # drone -> altitude of its first fix
        self.version = 0                       # bumped by every change

    # the sources' side

    def add_source(self, name: str) -> None:
        with self.lock:
            self.sources[name] = {"name": name, "rows": 0, "bad": 0, "done": False,
                                  "error": None}

    def rows_arrived(self, source: str, drones: Iterable[str], n: int,
                     first_alt: dict[str, float]) -> None:
        """`n` rows of `drones` handed to the monitor now; the first fixes of new drones."""
        now = time.time()
        with self.lock:
            self.counts["rows"] += n
            self.sources[source]["rows"] += n
            self.row_wall.update(dict.fromkeys(drones, now))
            for d, alt in first_alt.items():
                self.first_alt[d] = alt
                if d in self.drones:
                    self.drones[d].first_alt = alt
            self.version += 1

    def note(self, source: str, text: str, kind: str, bad: int = 0) -> None:
        """A message for the page: a bad row skipped (`bad` of them) or a warning."""
        with self.lock:
            self.messages.append({"wall": round(time.time(), 3), "source": source,
                                  "kind": kind, "text": text})
            if bad:
                self.counts["bad"] += bad
                self.sources[source]["bad"] += bad
            self.version += 1

    def source_done(self, source: str, error: str | None = None) -> None:
        with self.lock:
            self.sources[source].update(done=True, error=error)
            self.version += 1

    def ingest(self, source: str, steps: Steps, drones: Sequence[str], lines: bytes = b"",
               alerting: np.ndarray | None = None) -> None:
        """One push's records, as the monitor's arrays (`Steps`: the numbers its JSON lines
        print) with the drone of each; `lines`, the JSON lines, are read only where a record
        carries an alert (`alerting`), for its message."""
        b = len(steps)
        if not b:
            return
        geo, pred = steps.geo, steps.pred
        with self.lock:
            if self.origin is None:
                self.origin = (float(geo[0, 0]), float(geo[0, 1]), float(geo[0, 2]))
            o = self.origin
        e, n, u = pymap3d.geodetic2enu(geo[:, 0], geo[:, 1], geo[:, 2], *o)
        pe, pn, _ = pymap3d.geodetic2enu(pred[..., 0], pred[..., 1], pred[..., 2], *o)
        messages: dict[int, str] = {}
        if alerting is not None and alerting.any():
            text = lines.split(b"\n")
            for i in np.flatnonzero(alerting).tolist():
                messages[i] = orjson.loads(text[i]).get("alert", {}).get("message", "")
        cols = (steps.t.tolist(), e.tolist(), n.tolist(), u.tolist(), geo.tolist(),
                steps.probs.astype(np.float64).tolist(), np.stack([pe, pn], -1).tolist(),
                pred.tolist(), steps.radius.tolist(), steps.errors.tolist(),
                steps.given.tolist())
        now = time.time()
        with self.lock:
            for i, row in enumerate(zip(*cols, strict=True)):
                self._one(source, drones[i], row, messages.get(i), now)
            self.version += 1

    def _one(self, source: str, drone: str, row: tuple[Any, ...], alert: str | None,
             now: float) -> None:
        d = self.drones.get(drone)
        if d is None:
            d = self.drones[drone] = Drone(drone, source, len(self.horizons_s), self.track_n,
                                           self.ring_n)
            d.first_alt = self.first_alt.get(drone, math.nan)
        t, e, n, u, geo, probs, pred_en, pred_geo, radius, errors, given = row
        d.track.append((t, e, n, u))
        at = d.ring_at % self.ring_n
        d.ring_t[at] = t
        d.ring[at] = probs + errors + given
        d.ring_at += 1
        d.records += 1
        self.counts["records"] += 1
        if alert is not None:
            d.alerts += 1
            self.counts["alerts"] += 1
            d.last_alert = {"t": t, "wall": round(now, 3), "message": alert}
        # the page's summary is made when it is asked for, from the latest record only
        d.latest = (source, geo, e, n, pred_en, pred_geo, probs, radius, errors, given)
        d.summary = None
        self._changed.add(d.id)

    # the web side

    def _summary(self, d: Drone) -> dict[str, Any]:
        if d.summary is not None:
            return d.summary
        source, geo, e, n, pred_en, pred_geo, probs, radius, errors, given = d.latest
        t = d.track[-1][0]
        speed = None
        if len(d.track) > 1:   # over the last second
            back = d.track[0] if len(d.track) < 11 else d.track[-11]
            if t > back[0]:
                speed = round(math.dist(d.track[-1][1:], back[1:]) / (t - back[0]), 2)
        top = max(range(N_STATES), key=probs.__getitem__)
        d.summary = {
            "id": d.id, "source": source, "t": round(t, 6), "lat": round(geo[0], 8),
            "lon": round(geo[1], 8), "alt": round(geo[2], 3), "e": round(e, 2),
            "n": round(n, 2), "height": _r(geo[2] - d.first_alt, 2),
            "probs": [round(p, 4) for p in probs], "state": STATES[top],
            "p": round(probs[top], 4),
            "speed": speed,
            "pred": [[round(en[0], 2), round(en[1], 2), _r(rad, 3), round(g[0], 8),
                      round(g[1], 8), h]
                     for en, g, rad, h in zip(pred_en, pred_geo, radius, self.horizons_s,
                                              strict=True)],
            "errors": [_r(x, 3) for x in errors], "given": [_r(x, 3) for x in given],
            "alerts": d.alerts, "alert": d.last_alert, "records": d.records,
        }
        return d.summary

    def _drone(self, d: Drone, track: list[list[float]]) -> dict[str, Any]:
        return {**self._summary(d), "row_wall": round(self.row_wall.get(d.id, math.nan), 3),
                "track": track}

    def _head(self) -> dict[str, Any]:
        return {"now": round(time.time(), 3), "counts": dict(self.counts),
                "drones_seen": len(self.row_wall), "sources": list(self.sources.values()),
                "messages": list(self.messages), "origin": self.origin}

    def snapshot(self, follow: str | None = None) -> dict[str, Any]:
        """Everything the page shows, for a page that connects: every drone with its whole
        track, and the ring of the followed drone."""
        with self.lock:
            out = self._head()
            out["config"] = self.config
            out["drones"] = [self._drone(d, [[t, round(e, 2), round(n, 2)]
                                             for t, e, n, _ in d.track])
                             for d in self.drones.values() if d.latest is not None]
            out["follow"] = self._follow(follow)
            return out

    def changes(self) -> dict[str, Any]:
        """The drones changed since the last call, each with the track points since (a page
        keeps the points after the last it has, so a snapshot between two calls is no harm)."""
        with self.lock:
            out = self._head()
            changed, self._changed = self._changed, set()
            drones = []
            for i in sorted(changed):
                d = self.drones[i]
                new, d.sent = d.records - d.sent, d.records
                tail = list(d.track)[-min(new, len(d.track)):] if new > 0 else []
                drones.append(self._drone(d, [[t, round(e, 2), round(n, 2)]
                                              for t, e, n, _ in tail]))
            out["drones"] = drones
            # every drone's row time, for the time since its last row even when no record came
            out["row_wall"] = {i: round(self.row_wall.get(i, math.nan), 3)
                               for i in self.drones}
            return out

    def follow_rows(self, follow: str | None, after: float) -> dict[str, Any] | None:
        with self.lock:
            return self._follow(follow, after)

    def _follow(self, follow: str | None, after: float = -math.inf) -> dict[str, Any] | None:
        d = self.drones.get(follow) if follow else None
        if d is None:
            return None
        return {"id": d.id, "rows": d.ring_rows(after)}
