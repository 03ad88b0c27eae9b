"""The monitor's records: one per drone and 10 Hz step whose window is full.

`Steps` holds a push's records as arrays; `RecordFormat` turns them into dicts (`Monitor.push`)
or JSON lines (the stream): position, state probabilities and the states that are on, the
predicted positions 1, 2, 3 s ahead, the error of what was predicted for now, and an alert when
the 1-s error is over the threshold.
"""

from __future__ import annotations

import json
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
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

    def __len__(self) -> int:
        return len(self.t)

    @classmethod
    def empty(cls, n_horizons: int) -> Steps:
        return cls(np.zeros(0, np.int64), np.zeros(0), np.zeros((0, 3)),
                   np.zeros((0, len(STATES))), np.zeros((0, n_horizons, 3)),
                   np.zeros((0, n_horizons)))


_JSON = json.JSONEncoder(separators=(",", ":"), check_circular=False)
_HOLE = re.compile(r'"@(\w+)@"')


class RecordFormat:
    """What a step's record holds, as a dict (`Monitor.push`) and as a JSON line (the stream).

    The line is the dict's JSON without building the dict: a template made once by encoding a
    record of placeholders, filled with the numbers that orjson formats for the whole batch in
    one call: the shortest decimal that reads back as the same float, as json's (though spelled
    0.00001 where json writes 1e-05), and NaN as null.
    """

    def __init__(self, horizons_s: Sequence[float], threshold: float,
                 alert_m: float | None) -> None:
        self.in_s, self.threshold, self.alert_m = list(horizons_s), threshold, alert_m
        self.names = [f"{h:g}s" for h in self.in_s]
        h = range(len(self.in_s))
        # the numbers of a line, in the order of `_numbers`
        self.numeric = ["t", "lat", "lon", "alt", *(f"p{i}" for i in range(len(STATES))),
                        *(f"{c}{j}" for c in ("pt", "plat", "plon", "palt") for j in h),
                        *(f"err{j}" for j in h)]
        holes = self.record(
            "@drone@", "@t@", "@lat@", "@lon@", "@alt@", [f"@p{i}@" for i in range(len(STATES))],
            "@on@", [[f"@{c}{j}@" for c in ("pt", "plat", "plon", "palt")] for j in h],
            [f"@err{j}@" for j in h])
        text = _JSON.encode(holes).replace("%", "%%")
        self._order = _HOLE.findall(text)
        self._template = _HOLE.sub("%s", text).encode()
        self._on = [_JSON.encode([s for b, s in enumerate(STATES) if mask >> b & 1]).encode()
                    for mask in range(1 << len(STATES))]
        self._bits = 1 << np.arange(len(STATES))

    def record(self, drone: str, t: float, lat: float, lon: float, alt: float,
               probs: Sequence[Any], on: Any, pred: Sequence[Sequence[Any]],
               errors: Sequence[Any]) -> dict[str, Any]:
        """The layout of a record (pred: time, latitude, longitude, altitude per horizon)."""
        return {
            "drone": drone, "t": t, "lat": lat, "lon": lon, "alt": alt,
            "states": dict(zip(STATES, probs, strict=True)), "on": on,
            "pred": [{"in_s": h, "t": p[0], "lat": p[1], "lon": p[2], "alt": p[3]}
                     for h, p in zip(self.in_s, pred, strict=True)],
            "error_m": dict(zip(self.names, errors, strict=True)),
        }

    def alert(self, error_m: float, first: float) -> dict[str, Any]:
        """The `alert` of a record whose 1-s error (rounded; unrounded) is over the threshold."""
        return {"error_m": error_m, "threshold_m": self.alert_m, "in_s": self.in_s[0],
                "message": f"{first:.1f} m from where it was predicted {self.in_s[0]:g} s "
                           "earlier"}

    def alerting(self, s: Steps) -> np.ndarray:
        """(B,) bool: the steps that carry an alert."""
        if self.alert_m is None or not self.in_s:
            return np.zeros(len(s), bool)
        with np.errstate(invalid="ignore"):
            return s.errors[:, 0] > self.alert_m  # False for NaN

    def _numbers(self, s: Steps) -> np.ndarray:
        """(B, len(numeric)) float64: the rounded numbers (k / 10^d prints as the decimal)."""
        pt = s.t[:, None] + np.array(self.in_s, dtype=np.float64)[None, :]
        return np.column_stack([
            np.round(s.t, 6), np.round(s.geo[:, :2], 8), np.round(s.geo[:, 2], 3),
            np.round(s.probs.astype(np.float64), 4), np.round(pt, 6),
            np.round(s.pred[..., 0], 8), np.round(s.pred[..., 1], 8),
            np.round(s.pred[..., 2], 3), np.round(s.errors, 3)])

    def dicts(self, s: Steps, drones: Sequence[str]) -> list[dict[str, Any]]:
        """The records as dicts, NaN errors as None."""
        nums = self._numbers(s).tolist()
        on = (s.probs >= self.threshold).tolist()
        n_p, h = len(STATES), len(self.in_s)
        alerts = self.alerting(s)
        out = []
        for i, (drone, row, bits) in enumerate(zip(drones, nums, on, strict=True)):
            err = [None if e != e else e for e in row[4 + n_p + 4 * h:]]
            rec = self.record(drone, *row[:4], row[4:4 + n_p],
                              [name for name, b in zip(STATES, bits, strict=True) if b],
                              [row[4 + n_p + j::h][:4] for j in range(h)], err)
            if alerts[i]:
                rec["alert"] = self.alert(err[0], float(s.errors[i, 0]))
            out.append(rec)
        return out

    def lines(self, s: Steps, drones_json: Sequence[bytes]) -> bytes:
        """The records as JSON lines (each the dict's JSON), one per step."""
        if not len(s):
            return b""
        b = len(s)
        nums = self._numbers(s)
        # one orjson call formats every number; no number holds a comma
        tokens = orjson.dumps(np.ascontiguousarray(nums.T.ravel()),
                              option=orjson.OPT_SERIALIZE_NUMPY)[1:-1].split(b",")
        cols = {name: tokens[c * b:(c + 1) * b] for c, name in enumerate(self.numeric)}
        cols["drone"] = list(drones_json)
        mask = ((s.probs >= self.threshold) * self._bits).sum(axis=1).tolist()
        cols["on"] = [self._on[m] for m in mask]
        rows = zip(*(cols[n] for n in self._order), strict=True)
        lines = list(map(self._template.__mod__, rows))
        for i in np.flatnonzero(self.alerting(s)).tolist():
            alert = self.alert(float(nums[i, -len(self.in_s)]), float(s.errors[i, 0]))
            lines[i] = lines[i][:-1] + b',"alert":' + orjson.dumps(alert) + b"}"
        lines.append(b"")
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
