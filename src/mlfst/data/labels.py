"""Stage `label`: the paper's annotation rule, made concrete, as multi-hot states per step.

Paper, section IV-B: horizontal position changing is horizontal movement, altitude rising or
falling is ASCEND or DESCEND, yaw changing is TURN, none of these is IDLE-HOVER. Here "changing"
is a smoothed speed or rate over a threshold (conf/labels/). The smoother is centred by default
(`labels.centred`), since the labels are offline ground truth: the label at t then sees a little
of the future (`label_lookahead_s`). A window's state target is the label at its last input step;
the anticipation targets are the labels `windows.anticipate_s` later.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from typing import Any

import numpy as np
import pandas as pd

from mlfst import STATES, atomic
from mlfst.paths import resolve

log = logging.getLogger(__name__)

LABEL_COLUMNS = [f"state_{s}" for s in STATES]


def moving_mean(x: np.ndarray, size: int, centred: bool = True) -> np.ndarray:
    """Moving average over `size` rows, centred on each row or trailing (ending at it); the
    edges average over the rows that exist."""
    if size <= 1:
        return np.asarray(x, dtype=float)
    return pd.Series(x).rolling(size, center=centred, min_periods=1).mean().to_numpy()


def smoothing_rows(cfg: Mapping[str, Any], hz: float) -> int:
    return max(1, int(round(cfg["smooth_s"] * hz)))


def label_lookahead_s(cfg: Mapping[str, Any], hz: float) -> dict[str, float]:
    """How far past t (seconds) the label at t looks, per state.

    A centred mean of n rows at t covers rows t - n // 2 ... t + (n - 1) // 2 (pandas' centring);
    TURN's yaw rate is a central difference before smoothing, one row more. Trailing smoothing
    uses a backward difference and looks at nothing after t.
    """
    if not cfg.get("centred", True):
        return dict.fromkeys(STATES, 0.0)
    ahead = (smoothing_rows(cfg, hz) - 1) // 2
    return {s: round((ahead + (1 if s == "TURN" else 0)) / hz, 6) for s in STATES}


def states_from_signals(vu_s: np.ndarray, speed: np.ndarray, yaw_rate_dps: np.ndarray,
                        airborne: np.ndarray, cfg: Mapping[str, Any]) -> np.ndarray:
    """Multi-hot states (n, 5) in the order of STATES from already smoothed signals.

    `vu_s` is the smoothed vertical speed (m/s), `speed` the smoothed horizontal speed (m/s),
    `yaw_rate_dps` the smoothed yaw rate (deg/s), `airborne` a bool per row: all shape (n,).
    The one place the thresholds are applied, by the offline labels (centred smoothing) and by
    the causal rule baseline (trailing smoothing, mlfst.evaluation.baselines.causal_rule_states).
    """
    ascend = vu_s > cfg["ascend_min_vu_mps"]
    descend = vu_s < cfg["descend_max_vu_mps"]
    turn = (np.abs(yaw_rate_dps) > cfg["turn_min_yaw_rate_dps"]) & airborne
    hmsl = speed > cfg["hmsl_min_speed_mps"]
    if cfg["hmsl_excludes_turn"]:
        hmsl &= ~turn
    idle = ~(ascend | descend | turn | hmsl)
    by_name = {"IDLE-HOVER": idle, "ASCEND": ascend, "TURN": turn, "HMSL": hmsl,
               "DESCEND": descend}
    return np.column_stack([by_name[s] for s in STATES]).astype(np.uint8)


def label_segment(vu: np.ndarray, ve: np.ndarray, vn: np.ndarray, yaw: np.ndarray,
                  airborne: np.ndarray, hz: float, cfg: Mapping[str, Any]) -> np.ndarray:
    """Multi-hot states (n, 5) in the order of STATES for one gap-free segment.

    `yaw` must be continuous (unwrapped, as mlfst.data.prepare writes it): the yaw rate is its plain
    gradient, so a jump at +-pi would read as a spurious turn.
    """
    size, centred = smoothing_rows(cfg, hz), bool(cfg.get("centred", True))
    vu_s = moving_mean(vu, size, centred)
    speed = moving_mean(np.hypot(ve, vn), size, centred)
    if len(yaw) < 2:
        yaw_rate = np.zeros_like(yaw)
    elif centred:
        yaw_rate = moving_mean(np.rad2deg(np.gradient(yaw) * hz), size)
    else:   # backward differences: nothing after t
        yaw_rate = moving_mean(np.rad2deg(np.diff(yaw, prepend=yaw[0]) * hz), size, False)
    return states_from_signals(vu_s, speed, yaw_rate, airborne, cfg)


def label_steps(steps: pd.DataFrame, hz: float, cfg: Mapping[str, Any]) -> pd.DataFrame:
    """The steps with one 0/1 column per state, computed segment by segment."""
    labels = np.zeros((len(steps), len(STATES)), dtype=np.uint8)
    for _, idx in steps.groupby(["flight", "segment"], sort=False).indices.items():
        seg = steps.iloc[idx]
        labels[idx] = label_segment(seg["vu"].to_numpy(), seg["ve"].to_numpy(),
                                    seg["vn"].to_numpy(), seg["yaw"].to_numpy(),
                                    seg["airborne"].to_numpy(), hz, cfg)
    out = steps.copy()
    out[LABEL_COLUMNS] = labels
    return out


def prevalence(labelled: pd.DataFrame) -> dict[str, Any]:
    """Share of steps in each state, overall and while airborne, and multi-label combinations."""
    air = labelled["airborne"].astype(bool)
    # each step's combination as a bit mask (a row-wise string join takes minutes on 300k rows)
    bits = labelled[LABEL_COLUMNS].to_numpy(dtype=np.int64) @ (1 << np.arange(len(STATES)))
    combos = pd.Series(bits).value_counts(normalize=True)
    return {
        "steps": len(labelled),
        "share": {s: float(labelled[c].mean()) for s, c in zip(STATES, LABEL_COLUMNS,
                                                               strict=True)},
        "share_airborne": {s: float(labelled.loc[air, c].mean())
                           for s, c in zip(STATES, LABEL_COLUMNS, strict=True)},
        "multi_label_share": float((labelled[LABEL_COLUMNS].sum(axis=1) > 1).mean()),
        "top_combinations": {
            "+".join(s for j, s in enumerate(STATES) if int(k) >> j & 1): float(v)
            for k, v in combos.head(8).items()
        },
    }


def run(cfg: Mapping[str, Any]) -> dict[str, Any]:
    steps = pd.read_parquet(resolve("data/prepared/steps.parquet"))
    labelled = label_steps(steps, float(cfg["data"]["resample_hz"]), cfg["labels"])
    atomic.write_with(resolve("data/labelled/steps.parquet"),
                      lambda p: labelled.to_parquet(p, index=False))
    report = prevalence(labelled)
    atomic.write_json(resolve("reports/labels.json"), report)
    log.info("label prevalence: %s", report["share"])
    return report
