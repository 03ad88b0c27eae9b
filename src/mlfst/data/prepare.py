"""Stage `prepare`: raw CMU flights to uniform 10 Hz segments in local ENU metres.

Pure core: `prepare_flight` turns one validated flight table into resampled steps. The stage
reads parameters.csv, keeps the configured routes, and writes data/prepared/steps.parquet.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from scipy.ndimage import median_filter
from tqdm import tqdm

from mlfst import atomic
from mlfst.data.plausibility import Limits, glitch_policy
from mlfst.data.schema import DataError

# segment_bounds and uniform_grid live in validate: its length check lays the same grid as the
# resampling here.
from mlfst.data.validate import (
    FlightRules,
    Problem,
    check_flight,
    plan_folder,
    segment_bounds,
    uniform_grid,
)
from mlfst.kinematics import (
    LINEAR_CHANNELS,
    QUAT,
    RESAMPLED,
    sign_continuous,
    step_channels,
    wind_components,
)
from mlfst.paths import repo_root, resolve

log = logging.getLogger(__name__)


def mark_airborne(current: np.ndarray, height: np.ndarray, airborne_cfg: Mapping[str, Any],
                  hz: float, has_current: bool = True, began_in_air: bool = False) -> np.ndarray:
    """Airborne where the motors draw lifting current and the drone is above its take-off
    point; without a current (a log without a battery monitor), above it alone. A log that
    began in the air (`began_in_air`) has no take-off point to be above: there, where the
    current lifts, whatever the height above the first fix."""
    lifting = current >= airborne_cfg["min_current_a"]
    above = height >= airborne_cfg["min_height_m"]
    if not has_current:
        raw = above
    elif began_in_air:
        raw = lifting
    else:
        raw = above & lifting
    size = max(1, int(round(airborne_cfg["smooth_s"] * hz)) | 1)
    return median_filter(raw.astype(np.uint8), size=size, mode="nearest").astype(bool)


def reads_current(current: np.ndarray) -> bool:
    """Whether a log's battery current can tell lift: a log without a battery monitor logs none
    (zeros), and a simulator's monitor one constant value (a PX4 SITL log reads -1 A from take-off
    to landing); for either, airborne is the height alone (`mark_airborne`)."""
    return bool(np.ptp(current) > 0)


def began_in_air(current: np.ndarray, height: np.ndarray, airborne_cfg: Mapping[str, Any]
                 ) -> bool:
    """Whether a log's first fix is in the air, not its take-off point: its motors lift at its
    first row, and while lifting it later flies more than `min_height_m` below that fix, which a
    drone that took off there cannot (GPS drift on the ground stays within it). A hover log that
    starts airborne and whose GPS altitude drifts metres down is one; a log that starts at the
    lift-off (two R1 flights do, drawing 33 A at their first row) is not."""
    lifting = current >= airborne_cfg["min_current_a"]
    return bool(len(current) and lifting[0]
                and np.any(lifting & (height < -airborne_cfg["min_height_m"])))


def prepare_flight(df: pd.DataFrame, flight: int, data_cfg: Mapping[str, Any]) -> pd.DataFrame:
    """Resample one validated flight onto a uniform grid inside its gap-free segments.

    The ENU origin is the flight's first fix, so `height` (u) is height above take-off (above
    the first fix, for a log that began in the air: `began_in_air`).
    Segments shorter than `min_segment_s` are dropped (the stage records them).
    """
    hz = float(data_cfg["resample_hz"])
    t = df["time"].to_numpy()
    lat0, lon0, alt0 = (float(df[c].iloc[0]) for c in ("position_y", "position_x", "position_z"))
    quat = sign_continuous(df[list(QUAT)].to_numpy())
    raw = {"lat": df["position_y"].to_numpy(), "lon": df["position_x"].to_numpy(),
           "alt": df["position_z"].to_numpy(), **{c: df[c].to_numpy() for c in LINEAR_CHANNELS},
           **dict(zip(QUAT, quat.T, strict=True))}
    raw["wind_sin"], raw["wind_cos"] = wind_components(df["wind_angle"].to_numpy())
    current = df["battery_current"].to_numpy()
    has_current = reads_current(current)
    in_air = has_current and began_in_air(current, raw["alt"] - alt0, data_cfg["airborne"])
    parts = []
    for seg, (a, b) in enumerate(segment_bounds(t, float(data_cfg["max_gap_s"]))):
        grid = uniform_grid(t[a], t[b - 1], hz)
        if len(grid) < data_cfg["min_segment_s"] * hz:
            continue
        out = {"flight": np.full(len(grid), flight, dtype=np.int32),
               "segment": np.full(len(grid), seg, dtype=np.int16), "t": grid}
        resampled = {c: np.interp(grid, t[a:b], raw[c][a:b]) for c in RESAMPLED}
        out.update(step_channels(resampled, (lat0, lon0, alt0)))
        out["airborne"] = mark_airborne(out["battery_current"], out["u"],
                                        data_cfg["airborne"], hz, has_current, in_air)
        parts.append(pd.DataFrame(out))
    if not parts:
        return pd.DataFrame()
    return pd.concat(parts, ignore_index=True)


POLICIES = ("skip", "error")


def _rel(file: str) -> str:
    """Relative to the project root when inside it: reports that do not depend on the checkout."""
    try:
        return str(Path(file).resolve().relative_to(repo_root()))
    except (RuntimeError, ValueError):
        return file


@dataclass
class Quality:
    """What prepare did with every flight: reports/data_quality.json. Nothing leaves unrecorded."""

    on_bad_flight: str
    routes: list[str] | None
    on_glitch: str = "drop_row"
    flights_found: int = 0
    flights_selected: int = 0
    flights_used: int = 0
    skipped: list[dict[str, Any]] = field(default_factory=list)
    warnings: list[dict[str, Any]] = field(default_factory=list)
    not_selected: list[int] = field(default_factory=list)   # on other routes: left out by design
    other_problems: list[dict[str, Any]] = field(default_factory=list)  # of flights not selected
    # every glitch row dropped under on_glitch = drop_row: flight, file, row, reason
    dropped_rows: list[dict[str, Any]] = field(default_factory=list)
    error: str | None = None

    def bad(self, problems: list[Problem], flight: int | None, file: str) -> None:
        """Record a flight (or file) as skipped; under `error`, raise its first problem instead.

        A flight whose errors are all glitch rows goes by on_glitch (skip_flight, error), any
        other by on_bad_flight."""
        errors = [p for p in problems if p.severity == "error"]
        glitches = all(p.kind == "glitch" for p in errors)
        setting = "on_glitch" if glitches else "on_bad_flight"
        if (self.on_glitch if glitches else self.on_bad_flight) == "error":
            first, n = errors[0], len(errors) - 1
            more = f"; {n} more problem(s): mlfst validate {first.file}" if n else ""
            raise DataError(first.file, f"{first.problem} (data.{setting} is error{more})",
                            row=first.row, column=first.column)
        log.warning("skipping %s: %s", file, errors[0].describe())
        self.skipped.append({"flight": flight, "file": _rel(file), "reason": errors[0].describe(),
                             "problems": [_record(p) for p in errors]})

    def drop(self, dropped: dict[int, str], flight: int, file: str) -> None:
        """Record the glitch rows dropped from a flight that is used."""
        log.warning("%s: dropped %d glitch row(s) (data.on_glitch = drop_row), first row %d: %s",
                    file, len(dropped), min(dropped), dropped[min(dropped)])
        self.dropped_rows += [{"flight": flight, "file": _rel(file), "row": row, "reason": why}
                              for row, why in sorted(dropped.items())]

    def to_dict(self) -> dict[str, Any]:
        return {"on_bad_flight": self.on_bad_flight, "on_glitch": self.on_glitch,
                "routes": self.routes,
                "flights_found": self.flights_found, "flights_selected": self.flights_selected,
                "flights_used": self.flights_used, "flights_skipped": len(self.skipped),
                "warnings_count": len(self.warnings), "rows_dropped": len(self.dropped_rows),
                "skipped": self.skipped, "dropped_rows": self.dropped_rows,
                "warnings": self.warnings, "not_selected": self.not_selected,
                "other_problems": self.other_problems, "error": self.error}


def _record(p: Problem) -> dict[str, Any]:
    return {**p.to_dict(), "file": _rel(p.file)}


@dataclass
class Prepared:
    steps: pd.DataFrame
    quality: Quality

    @property
    def dropped(self) -> list[dict[str, Any]]:
        return [{"flight": d["flight"], "file": d["file"], "reason": d["reason"]}
                for d in self.quality.skipped]


def prepare_checked(raw_dir: Path, data_cfg: Mapping[str, Any],
                    routes: Sequence[str] | None = None, rules: FlightRules | None = None,
                    progress: bool = True, report: Path | None = None) -> Prepared:
    """All flights of a raw folder (flights/*.csv and parameters.csv, or CSVs directly), checked.

    A bad flight is skipped with a record or raises, as data.on_bad_flight says (default skip);
    a glitch row is dropped with a record, or costs its flight, as data.on_glitch says;
    a folder that cannot be read as a whole (unknown parameters.csv header, no CSV, a route
    filter that selects nothing, no usable flight left) always raises. With `report`, the
    record is written there (reports/data_quality.json) even when it raises.
    """
    policy = str(data_cfg.get("on_bad_flight", "skip"))
    if policy not in POLICIES:
        raise ValueError(f"data.on_bad_flight is {policy!r}: expected one of {', '.join(POLICIES)}")
    on_glitch = glitch_policy(data_cfg)
    rules = rules or FlightRules(float(data_cfg["max_gap_s"]), float(data_cfg["resample_hz"]),
                                 limits=Limits.from_config(data_cfg))
    q = Quality(policy, list(routes) if routes is not None else None, on_glitch)
    try:
        plan = plan_folder(raw_dir, routes)
        q.flights_found, q.flights_selected = len(plan.files), len(plan.selected)
        q.not_selected = plan.not_selected
        # Problems found before reading flights: per flight (duplicated in parameters.csv, file
        # missing, not listed) or per file (a bad file name, a parameters row without an id).
        by_key: dict[tuple[int | None, str], list[Problem]] = {}
        for p in plan.problems:
            if p.flight is not None and p.flight not in plan.selected:
                q.other_problems.append(_record(p))
                continue
            by_key.setdefault((p.flight, p.file), []).append(p)
        for (flight, file), problems in by_key.items():
            q.bad(problems, flight, file)
        frames = []
        for f in tqdm(plan.chosen, desc="prepare", unit="flight", disable=not progress):
            path = plan.files[f]
            checked = check_flight(path, rules, drop_glitches=on_glitch == "drop_row")
            q.warnings += [_record(p) for p in checked.warnings]
            if not checked.ok:
                q.bad(checked.problems, f, str(path))
                continue
            if checked.dropped:
                q.drop(checked.dropped, f, str(path))
            assert checked.table is not None
            steps = prepare_flight(checked.table, f, data_cfg)
            if steps.empty:
                q.bad([Problem(str(path), "no gap-free segment of at least data.min_segment_s = "
                                          f"{data_cfg['min_segment_s']} s", column="time")],
                      f, str(path))
                continue
            if plan.params is not None:
                for col in ("speed", "payload", "altitude"):
                    steps[col] = float(plan.params.loc[f, col])
            frames.append(steps)
        q.flights_used = len(frames)
        if not frames:
            reasons = "; ".join(f"{d['file']}: {d['reason']}" for d in q.skipped[:3])
            raise DataError(raw_dir, f"no usable flight left: all {len(q.skipped)} selected "
                                     f"flight(s) skipped ({reasons}"
                                     + ("; ..." if len(q.skipped) > 3 else "") + ")")
        return Prepared(pd.concat(frames, ignore_index=True), q)
    except DataError as exc:
        q.error = str(exc)
        raise
    finally:
        if report is not None:
            atomic.write_json(report, q.to_dict())


def prepare_folder(raw_dir: Path, data_cfg: Mapping[str, Any], routes: list[str] | None = None,
                   progress: bool = True) -> tuple[pd.DataFrame, list[dict[str, Any]]]:
    """`prepare_checked` with the default rules: the steps and a record per skipped flight."""
    result = prepare_checked(Path(raw_dir), data_cfg, routes=routes, progress=progress)
    return result.steps, result.dropped


def run(cfg: Mapping[str, Any]) -> dict[str, Any]:
    data_cfg = cfg["data"]
    routes = data_cfg.get("routes")   # null: every flight (conf/data/fleet.yaml)
    result = prepare_checked(resolve(data_cfg["raw_dir"]), data_cfg,
                             routes=list(routes) if routes is not None else None,
                             rules=FlightRules.from_config(cfg),
                             report=resolve("reports/data_quality.json"))
    steps = result.steps
    out = resolve("data/prepared/steps.parquet")
    atomic.write_with(out, lambda p: steps.to_parquet(p, index=False))
    summary = {
        "flights": int(steps["flight"].nunique()),
        "segments": int(steps.groupby(["flight", "segment"]).ngroups),
        "steps": len(steps),
        "airborne_fraction": float(steps["airborne"].mean()),
        "skipped_flights": len(result.quality.skipped),
        "dropped": result.dropped,
    }
    atomic.write_json(resolve("reports/prepare.json"), summary)
    log.info("prepared %d flights, %d segments, %d steps; %d skipped (reports/data_quality.json)",
             summary["flights"], summary["segments"], summary["steps"],
             summary["skipped_flights"])
    return summary
