"""State anticipation, scored: the targets (the labels 1 to 3 s ahead), transition windows and
onset detection. The anticipation baselines (persistence, the rule held, the forest) are in
`mlfst.evaluation.baselines.predictors`.

Pure numpy, no I/O. `labels` is a split's (N, 5) multi-hot step array (columns
in the order of STATES), `ends` the windows' last input steps t (indices into it), and a
horizon is a number of steps k ahead of t (t+1, t+2, t+3 s are k = 10, 20, 30 at 10 Hz). The
target at horizon k is the offline label at t + k, made by the same labelling rule.

Onset detection, for one state's per-step series inside contiguous groups (runs of equal group
id: segments of consecutive windows, stride 1; nothing is matched across a group boundary).
With L = round(max_lead_s * hz) and D = round(late_s * hz) steps:

- onset at step i: on[i] and not on[i - 1]; a group's first step is never an onset (what came
  before it is unseen);
- alarm episode: a maximal run of steps with prob >= threshold; its first step is the alarm
  time, `start`;
- an onset i is detected by the episode that contains i, if that episode started at most L
  steps before i (lead (i - start) / hz in [0, max_lead_s]); else by the first episode that
  starts within D steps after i (lead (i - start) / hz in [-late_s, 0), late); otherwise it is
  missed. The lead is positive when the alarm came before the onset;
- false alarm: an episode during which the state is not on at any step from its start through
  start + L (clipped to the group), i.e. the state is neither on already nor comes on within
  max_lead_s of the alarm; an episode cut off by the group's end counts as false if the state
  is not on in what is seen (conservative);
- false alarms per flight-hour = false alarms / (n steps / hz / 3600); precision = 1 - false
  alarms / alarms; recall = detected / onsets.

Why the lead and the false-alarm test are both anchored at the alarm's start (not at its end):
an alarm held on for minutes is not an announcement of the onset that ends it. Counted from the
end, a threshold of 0 (one alarm per group, always on) would detect every onset with a lead of
minutes and never be false, so the precision-recall curve and the threshold choice would both
reward it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

# --------------------------------------------------------------------------------------------
# Targets
# --------------------------------------------------------------------------------------------


def check_steps(labels: np.ndarray, ends: np.ndarray, steps: Sequence[int] | np.ndarray,
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    labels = np.asarray(labels)
    if labels.ndim != 2:
        raise ValueError(f"labels must be (N, states), got shape {labels.shape}")
    ends = np.asarray(ends)
    if ends.ndim != 1 or (len(ends) and not np.issubdtype(ends.dtype, np.integer)):
        raise ValueError(f"ends must be a 1-D integer array, got {ends.dtype} {ends.shape}")
    steps = np.asarray(steps)
    if steps.ndim != 1 or len(steps) == 0 or not np.issubdtype(steps.dtype, np.integer) or (
            steps < 1).any():
        raise ValueError(f"steps must be positive integers (steps ahead of t), got {steps}")
    if len(ends) and (ends.min() < 0 or ends.max() + steps.max() >= len(labels)):
        raise ValueError(f"ends + {int(steps.max())} steps run outside the {len(labels)} label "
                         f"rows (ends span {int(ends.min())}..{int(ends.max())})")
    return labels, ends.astype(np.int64), steps.astype(np.int64)


def future_labels(labels: np.ndarray, ends: np.ndarray,
                  steps: Sequence[int] | np.ndarray) -> np.ndarray:
    """The labels (n, A, 5) uint8 at t + k for each window end t and each of the A `steps` k.

    The caller keeps t + max(steps) inside the window's segment (window_ends does, for
    max(steps) <= hs); only the array bounds are checked here.
    """
    labels, ends, steps = check_steps(labels, ends, steps)
    return labels[ends[:, None] + steps[None, :]].astype(np.uint8)


def transition_windows(labels: np.ndarray, ends: np.ndarray, k: int) -> np.ndarray:
    """(n,) bool: the multi-hot label at some step in (t, t + k] differs from the label at t."""
    labels, ends, ahead = check_steps(labels, ends, np.arange(1, int(k) + 1))
    future = labels[ends[:, None] + ahead[None, :]]                   # (n, k, 5)
    return (future != labels[ends][:, None, :]).any(axis=(1, 2))


# --------------------------------------------------------------------------------------------
# Onset detection (definitions in the module docstring)
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class OnsetScore:
    """Onsets, alarms and their matching at one threshold; indices are into the step series."""

    onset_index: np.ndarray      # (n_onsets,) steps i of the onsets
    onset_lead_s: np.ndarray     # (n_onsets,) lead of each onset, NaN where missed
    alarm_index: np.ndarray      # (n_alarms,) start steps of the alarm episodes
    alarm_false: np.ndarray      # (n_alarms,) bool: the episode is a false alarm
    hours: float                 # flight-hours of the series

    @property
    def leads_s(self) -> np.ndarray:
        """Leads (s) of the detected onsets."""
        return self.onset_lead_s[np.isfinite(self.onset_lead_s)]

    @property
    def n_onsets(self) -> int:
        return len(self.onset_index)

    @property
    def n_detected(self) -> int:
        return len(self.leads_s)

    @property
    def n_alarms(self) -> int:
        return len(self.alarm_index)

    @property
    def n_false_alarms(self) -> int:
        return int(self.alarm_false.sum())

    @property
    def median_lead_s(self) -> float:
        return float(np.median(self.leads_s)) if self.n_detected else float("nan")

    @property
    def false_per_hour(self) -> float:
        return self.n_false_alarms / self.hours if self.hours > 0 else float("nan")

    @property
    def recall(self) -> float:
        return self.n_detected / self.n_onsets if self.n_onsets else float("nan")

    @property
    def precision(self) -> float:
        return 1.0 - self.n_false_alarms / self.n_alarms if self.n_alarms else float("nan")


def _group_bounds(group: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per step: is it its group's first step, and the index of its group's last step."""
    group = np.asarray(group)
    first = np.r_[True, group[1:] != group[:-1]]
    n_runs = int(first.sum())
    if n_runs != len(np.unique(group)):
        raise ValueError(f"group ids must each form one contiguous run: {n_runs} runs of "
                         f"{len(np.unique(group))} ids")
    starts = np.flatnonzero(first)
    stops = np.r_[starts[1:], len(group)] - 1
    return first, np.repeat(stops, np.diff(np.r_[starts, len(group)]))


def _runs(flag: np.ndarray, first: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Start and last step of each maximal run of True, never crossing a group's first step."""
    begins = flag & (first | ~np.r_[False, flag[:-1]])
    last = flag & (np.r_[first[1:], True] | ~np.r_[flag[1:], False])
    return np.flatnonzero(begins), np.flatnonzero(last)


def _steps_of(seconds: float, hz: float, what: str) -> int:
    if not np.isfinite(seconds) or seconds < 0:
        raise ValueError(f"{what} must be a finite number of seconds >= 0, got {seconds}")
    return int(round(seconds * hz))


def onset_detection(on: np.ndarray, prob: np.ndarray, group: np.ndarray, hz: float,
                    threshold: float, max_lead_s: float, late_s: float) -> OnsetScore:
    """Score the alarms prob >= threshold against the onsets of `on`: see the module docstring.

    on (n,) bool is the labelled state at each step, prob (n,) the predicted probability that
    alarms on it, group (n,) the id of each step's contiguous run, at `hz` steps per second.
    """
    on = np.asarray(on, dtype=bool)
    prob = np.asarray(prob, dtype=np.float64)
    group = np.asarray(group)
    if not (on.ndim == prob.ndim == group.ndim == 1 and len(on) == len(prob) == len(group)):
        raise ValueError(f"on, prob and group must be (n,) of one length, got {on.shape}, "
                         f"{prob.shape}, {group.shape}")
    if np.isnan(prob).any():
        raise ValueError(f"prob has NaN at step(s) {np.flatnonzero(np.isnan(prob))[:5]}")
    if not hz > 0:
        raise ValueError(f"hz must be > 0, got {hz}")
    lead_steps = _steps_of(max_lead_s, hz, "max_lead_s")
    late_steps = _steps_of(late_s, hz, "late_s")
    n = len(on)
    if n == 0:
        empty = np.zeros(0, dtype=np.int64)
        return OnsetScore(empty, np.zeros(0), empty, np.zeros(0, dtype=bool), 0.0)
    first, group_last = _group_bounds(group)

    onsets = np.flatnonzero(on & ~first & ~np.r_[False, on[:-1]])
    starts, stops = _runs(prob >= threshold, first)

    # The episode at or before each onset (by start), and the one after it.
    before = np.searchsorted(starts, onsets, side="right") - 1
    lead = np.full(len(onsets), np.nan)
    has_before = before >= 0
    b = before[has_before]
    i = onsets[has_before]
    contains = (stops[b] >= i) & (i - starts[b] <= lead_steps)
    lead[np.flatnonzero(has_before)[contains]] = (i[contains] - starts[b[contains]]) / hz
    after = before + 1
    late = np.isnan(lead) & (after < len(starts))
    a = after[late]
    i = onsets[late]
    # an episode starting after i lies in i's group when it starts before the group's end
    in_time = (starts[a] - i <= late_steps) & (starts[a] <= group_last[i])
    lead[np.flatnonzero(late)[in_time]] = (i[in_time] - starts[a[in_time]]) / hz

    # False alarm: no on step in [start, min(start + L, group's last step)].
    cum = np.r_[0, np.cumsum(on)]
    until = np.minimum(starts + lead_steps, group_last[starts]) if len(starts) else starts
    false = (cum[until + 1] - cum[starts]) == 0
    return OnsetScore(onsets, lead, starts, false, n / hz / 3600.0)


@dataclass(frozen=True, eq=False)
class OnsetCurve:
    """`onset_detection` figures over a grid of thresholds (ascending): the PR curve."""

    thresholds: np.ndarray
    precision: np.ndarray
    recall: np.ndarray
    median_lead_s: np.ndarray
    false_per_hour: np.ndarray
    n_onsets: int

    def to_dict(self) -> dict[str, list[float] | int]:
        return {"thresholds": self.thresholds.tolist(), "precision": self.precision.tolist(),
                "recall": self.recall.tolist(), "median_lead_s": self.median_lead_s.tolist(),
                "false_per_hour": self.false_per_hour.tolist(), "n_onsets": self.n_onsets}


def onset_curve(on: np.ndarray, prob: np.ndarray, group: np.ndarray, hz: float,
                thresholds: Sequence[float] | np.ndarray, max_lead_s: float,
                late_s: float) -> OnsetCurve:
    """Precision, recall, median lead and false alarms per hour at each threshold."""
    grid = np.unique(np.asarray(thresholds, dtype=np.float64))
    if len(grid) == 0 or not np.isfinite(grid).all():
        raise ValueError(f"thresholds must be a non-empty set of finite numbers, got {thresholds}")
    scores = [onset_detection(on, prob, group, hz, float(t), max_lead_s, late_s) for t in grid]
    return OnsetCurve(grid, np.array([s.precision for s in scores]),
                      np.array([s.recall for s in scores]),
                      np.array([s.median_lead_s for s in scores]),
                      np.array([s.false_per_hour for s in scores]),
                      scores[0].n_onsets)


def choose_threshold(curve: OnsetCurve, max_false_per_hour: float) -> float | None:
    """The threshold with the highest recall among those with at most `max_false_per_hour`
    false alarms per flight-hour; of equal recalls the lowest threshold (the earliest alarms).
    None when no threshold keeps to the limit. Chosen on validation flights, applied on test.

    Not simply the lowest threshold under the limit: low thresholds merge the alarms into few
    long episodes, which can keep under the limit while detecting nothing.
    """
    ok = curve.false_per_hour <= max_false_per_hour
    if not ok.any():
        return None
    recall = np.where(ok, np.nan_to_num(curve.recall, nan=0.0), -1.0)
    return float(curve.thresholds[int(np.argmax(recall))])   # argmax: first of ties
