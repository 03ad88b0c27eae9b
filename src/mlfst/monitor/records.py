"""The monitor's records: one per drone and 10 Hz step whose window is full.

`Steps` holds a push's records as arrays; `RecordFormat` turns them into dicts (`Monitor.push`)
or JSON lines (the stream): position, state probabilities and the states that are on; per
horizon (1, 2, 3 s) the predicted position, the radius of its prediction region and the state
probabilities the anticipation head gives for then; the error of what was predicted for now; and
an alert when the drone is outside a region predicted earlier (`--alert`) or its 1-s error is
over a threshold (`--alert-m`).
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
import orjson

from mlfst import STATES


@dataclass
class Steps:
    """One push's records as arrays, before they become dicts or JSON lines."""

    slots: np.ndarray        # (B,) the drone of each
    t: np.ndarray            # (B,)
    geo: np.ndarray          # (B, 3) latitude, longitude, altitude at t
    probs: np.ndarray        # (B, 5) state probabilities
    pred: np.ndarray         # (B, H, 3) latitude, longitude, altitude predicted ahead
    errors: np.ndarray       # (B, H) metres from what was predicted for t (NaN: nothing was)
    radius: np.ndarray       # (B, H) metres: the region about each prediction (NaN: none)
    ahead: np.ndarray        # (B, H, 5) state probabilities at t + h (NaN: not anticipated)
    given: np.ndarray        # (B, H) the radius given with what `errors` scores (NaN: none)

    def __len__(self) -> int:
        return len(self.t)

    @classmethod
    def joined(cls, parts: Sequence[Steps]) -> Steps:
        """The parts' steps, one after the other."""
        return cls(*(np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(cls)))

    @classmethod
    def empty(cls, n_horizons: int) -> Steps:
        h, n = n_horizons, len(STATES)
        return cls(np.zeros(0, np.int64), np.zeros(0), np.zeros((0, 3)), np.zeros((0, n)),
                   np.zeros((0, h, 3)), np.zeros((0, h)), np.zeros((0, h)),
                   np.zeros((0, h, n)), np.zeros((0, h)))


_JSON = json.JSONEncoder(separators=(",", ":"), check_circular=False)
_HOLE = re.compile(r'"@(\w+)@"')
_PRED = ("pt", "plat", "plon", "palt", "prad")   # a horizon's numbers: t, lat, lon, alt, radius


class RecordFormat:
    """What a step's record holds, as a dict (`Monitor.push`) and as a JSON line (the stream).

    The line is the dict's JSON without building the dict: a template made once by encoding a
    record of placeholders, filled with the numbers that orjson formats for the whole batch in
    one call: the shortest decimal that reads back as the same float, as json's (though spelled
    0.00001 where json writes 1e-05), and NaN as null. A horizon that the anticipation head does
    not predict has `"states": null` in the template itself. The batch's lines are filled in one
    `%` over one template of them all: each line's template with its drone and `on` already in
    it, the numbers in the order they appear.

    `anticipated[j]`: whether horizon j has anticipated states; `region_alert`: alert when a
    step's error at any horizon is over the radius given with that prediction (`--alert`);
    `level`: the regions' level, for the alert's message.
    """

    def __init__(self, horizons_s: Sequence[float], threshold: float,
                 alert_m: float | None, anticipated: Sequence[bool] | None = None,
                 region_alert: bool = False, level: float = 0.9) -> None:
        self.in_s, self.threshold, self.alert_m = list(horizons_s), threshold, alert_m
        self.region_alert, self.level = region_alert, level
        self.names = [f"{h:g}s" for h in self.in_s]
        h = range(len(self.in_s))
        self.anticipated = [bool(a) for a in (anticipated or [False] * len(self.in_s))]
        self._ahead = np.flatnonzero(self.anticipated)
        n = len(STATES)
        # the numbers of a line, in the order of `_numbers`
        self.numeric = ["t", "lat", "lon", "alt", *(f"p{i}" for i in range(n)),
                        *(f"{c}{j}" for c in _PRED for j in h), *(f"err{j}" for j in h),
                        *(f"a{j}_{i}" for j in self._ahead for i in range(n))]
        col = {name: c for c, name in enumerate(self.numeric)}
        self._cols = col
        holes = self.record(
            "@drone@", "@t@", "@lat@", "@lon@", "@alt@", [f"@p{i}@" for i in range(n)], "@on@",
            [[f"@{c}{j}@" for c in _PRED] for j in h],
            [[f"@a{j}_{i}@" for i in range(n)] if self.anticipated[j] else None for j in h],
            [f"@err{j}@" for j in h])
        # the line's template: constant text (with % escaped) between the holes that are
        # filled per line (the drone, `on`), each with the numbers' holes (%s) in it
        pieces = _HOLE.split(_JSON.encode(holes))   # text, hole, text, hole, ..., text
        segments, self._fills, line_cols = [], [], []
        text = pieces[0].replace("%", "%%")
        for name, after in zip(pieces[1::2], pieces[2::2], strict=True):
            if name in col:
                text += "%s"
                line_cols.append(col[name])
            else:
                segments.append(text.encode())
                self._fills.append(name)
                text = ""
            text += after.replace("%", "%%")
        self._segments = [*segments, (text + "\n").encode()]
        self._line_cols = np.array(line_cols, dtype=np.int64)   # numbers in the line's order
        # the `on` list of each combination of states, as it goes into a line's template
        self._on = [_JSON.encode([s for b, s in enumerate(STATES) if mask >> b & 1]).replace(
            "%", "%%").encode() for mask in range(1 << n)]
        self._bits = 1 << np.arange(n)

    def record(self, drone: str, t: float, lat: float, lon: float, alt: float,
               probs: Sequence[Any], on: Any, pred: Sequence[Sequence[Any]],
               ahead: Sequence[Sequence[Any] | None], errors: Sequence[Any]) -> dict[str, Any]:
        """The layout of a record (pred: time, latitude, longitude, altitude and radius per
        horizon; ahead: the five state probabilities per horizon, or None)."""
        return {
            "drone": drone, "t": t, "lat": lat, "lon": lon, "alt": alt,
            "states": dict(zip(STATES, probs, strict=True)), "on": on,
            "pred": [{"in_s": h, "t": p[0], "lat": p[1], "lon": p[2], "alt": p[3],
                      "radius_m": p[4],
                      "states": None if a is None else dict(zip(STATES, a, strict=True))}
                     for h, p, a in zip(self.in_s, pred, ahead, strict=True)],
            "error_m": dict(zip(self.names, errors, strict=True)),
        }

    # alerts

    def outside(self, s: Steps) -> np.ndarray:
        """(B, H) bool: the error at h is over the radius given h earlier, both as the lines
        print them (so a line's alert can be checked from the lines); False where either is
        missing or `--alert` is off."""
        if not self.region_alert:
            return np.zeros(s.errors.shape, bool)
        with np.errstate(invalid="ignore"):
            return np.round(s.errors, 3) > np.round(s.given, 3)

    def _over_m(self, s: Steps) -> np.ndarray:
        if self.alert_m is None or not self.in_s:
            return np.zeros(len(s), bool)
        with np.errstate(invalid="ignore"):
            return s.errors[:, 0] > self.alert_m  # False for NaN

    def alerting(self, s: Steps) -> np.ndarray:
        """(B,) bool: the steps that carry an alert."""
        return self._over_m(s) | self.outside(s).any(axis=1)

    def _alerts(self, s: Steps) -> dict[int, dict[str, Any]]:
        """The `alert` of every step that has one, by its index in `s`.

        `--alert-m`: error_m, threshold_m and in_s of the 1-s error; `--alert`: `outside`, per
        horizon left, the error, the radius given h earlier and by how much it is exceeded.
        """
        over_m, outside = self._over_m(s), self.outside(s)
        err, given = np.round(s.errors, 3), np.round(s.given, 3)
        out = {}
        for i in np.flatnonzero(over_m | outside.any(axis=1)).tolist():
            alert: dict[str, Any] = {}
            said = []
            if over_m[i]:
                first = float(s.errors[i, 0])
                alert.update(error_m=float(err[i, 0]), threshold_m=self.alert_m,
                             in_s=self.in_s[0])
                said.append(f"{first:.1f} m from where it was predicted {self.in_s[0]:g} s "
                            "earlier")
            left = []
            for j in np.flatnonzero(outside[i]).tolist():
                e, r = float(err[i, j]), float(given[i, j])
                left.append({"in_s": self.in_s[j], "error_m": e, "radius_m": r,
                             "by_m": round(e - r, 3)})
                said.append(f"outside the {self.level * 100:g} % region predicted "
                            f"{self.in_s[j]:g} s earlier by {e - r:.2f} m (error {e:.2f} m, "
                            f"radius {r:.2f} m)")
            if left:
                alert["outside"] = left
            alert["message"] = "; ".join(said)
            out[i] = alert
        return out

    # the records

    def _numbers(self, s: Steps) -> np.ndarray:
        """(B, len(numeric)) float64: the rounded numbers (k / 10^d prints as the decimal)."""
        pt = s.t[:, None] + np.array(self.in_s, dtype=np.float64)[None, :]
        return np.column_stack([
            np.round(s.t, 6), np.round(s.geo[:, :2], 8), np.round(s.geo[:, 2], 3),
            np.round(s.probs.astype(np.float64), 4), np.round(pt, 6),
            np.round(s.pred[..., 0], 8), np.round(s.pred[..., 1], 8),
            np.round(s.pred[..., 2], 3), np.round(s.radius, 3), np.round(s.errors, 3),
            np.round(s.ahead[:, self._ahead].astype(np.float64), 4).reshape(
                len(s), len(self._ahead) * len(STATES))])

    def dicts(self, s: Steps, drones: Sequence[str]) -> list[dict[str, Any]]:
        """The records as dicts, NaN numbers as None."""
        nums = self._numbers(s)
        nums = np.where(np.isnan(nums), None, nums).tolist()   # NaN: null, as in the lines
        on = (s.probs >= self.threshold).tolist()
        n_p, h, c = len(STATES), len(self.in_s), self._cols
        alerts = self._alerts(s)
        out = []
        for i, (drone, row, bits) in enumerate(zip(drones, nums, on, strict=True)):
            pred = [[row[c[f"{f}{j}"]] for f in _PRED] for j in range(h)]
            ahead = [[row[c[f"a{j}_{k}"]] for k in range(n_p)] if self.anticipated[j] else None
                     for j in range(h)]
            rec = self.record(drone, *row[:4], row[4:4 + n_p],
                              [name for name, b in zip(STATES, bits, strict=True) if b],
                              pred, ahead, [row[c[f"err{j}"]] for j in range(h)])
            if i in alerts:
                rec["alert"] = alerts[i]
            out.append(rec)
        return out

    def lines(self, s: Steps, drones_json: Sequence[bytes]) -> bytes:
        """The records as JSON lines (each the dict's JSON), one per step."""
        if not len(s):
            return b""
        b = len(s)
        # one orjson call formats every number, in the order of the lines; no number holds a
        # comma
        nums = np.ascontiguousarray(self._numbers(s)[:, self._line_cols])
        tokens = orjson.dumps(nums.ravel(), option=orjson.OPT_SERIALIZE_NUMPY)[1:-1].split(b",")
        mask = ((s.probs >= self.threshold) * self._bits).sum(axis=1).tolist()
        fills = {"drone": [d.replace(b"%", b"%%") for d in drones_json],
                 "on": [self._on[m] for m in mask]}
        # every line's template, one after the other: constant text and each line's fills
        width = 2 * len(self._fills) + 1
        parts: list[bytes] = [b""] * (width * b)
        for j, segment in enumerate(self._segments):
            parts[2 * j::width] = [segment] * b
        for j, name in enumerate(self._fills):
            parts[2 * j + 1::width] = fills[name]
        text = b"".join(parts) % tuple(tokens)
        alerts = self._alerts(s)
        if not alerts:
            return text
        lines = text.split(b"\n")   # JSON escapes a newline in a drone id
        for i, alert in alerts.items():
            lines[i] = lines[i][:-1] + b',"alert":' + orjson.dumps(alert) + b"}"
        return b"\n".join(lines)


def flat_record(record: Mapping[str, Any]) -> dict[str, Any]:
    """A record as one flat row (the served model's output): nested dicts joined with "_"
    (`states_TURN`, `error_m_1s`), each horizon's entry of `pred` under its name (`pred_3s_lat`:
    `in_s` is in the name), other lists (`on`) kept as they are. Whatever a record holds, so a
    field added to the records is a column here without a change."""
    out: dict[str, Any] = {}

    def put(prefix: str, value: Any) -> None:
        if isinstance(value, Mapping):
            for k, v in value.items():
                put(f"{prefix}_{k}" if prefix else str(k), v)
        elif (isinstance(value, list) and value
              and all(isinstance(v, Mapping) and "in_s" in v for v in value)):
            for v in value:
                put(f"{prefix}_{v['in_s']:g}s", {k: x for k, x in v.items() if k != "in_s"})
        else:
            out[prefix] = value

    put("", record)
    return out


def drone_json(drone: str) -> bytes:
    """A drone id as it appears in a JSON line (escaped to ASCII)."""
    return _JSON.encode(drone).encode()
