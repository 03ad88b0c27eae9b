"""The report's "Generalisation" section: each protocol, what it can and cannot show, and the
model against constant velocity and against the best baseline on its windows, gaps plainly.

A protocol's figures are `protocols.base.summary` dicts (the leave-one-value-out stage's come
from JSON), so their keys are the horizons ("1s", ...). The verdicts are the report's one set of
words: "better", "within noise", "worse" (the paired interval of model − baseline). Owns: ABOUT
(what each protocol can and cannot show), `section`, `block`, `protocol_verdict`,
`side_by_side`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from mlfst.evaluation.baselines.suite import TRAJECTORY_BASELINES
from mlfst.evaluation.protocols.base import title

CV = "constant_velocity"

# protocol -> (what it is, what it can show, what it cannot show)
ABOUT: dict[str, tuple[str, str, str]] = {
    "joined_midair": (
        "Every test flight's stream starts at a seeded airborne point with at least a minute of "
        "flight after it, as when the monitor or a log starts in the air: the first fix, and "
        "with it the origin of `height`, moves there (height 0 in the air, below 0 on the way "
        "down), and a linear altitude drift of 3 to 7 m (seeded sign) is added over the stream, "
        "as GPS altitude drifts.",
        "whether a predictor reads height above the first fix as R1's mission phase (low = "
        "about to climb to cruise), and how much a few metres of altitude drift move it.",
        "a real mid-air start: the flights are R1's, the drift is linear, and the motion after "
        "the join is R1's mission."),
    "hover_hold": (
        "R1 has no airborne hover long enough for a window whose input and future are both "
        "hover (the longest of all 182 flights is 4.3 s; an input and its future span 6 s), so "
        "the streams are built: each test flight's longest real airborne hover stretch "
        "(IDLE-HOVER alone, its edges trimmed; most are just after take-off at about 0.5 m) "
        "held for two minutes: seeded blocks of its steps, each moved and turned to go on "
        "where the one before ended (its net drift taken out; of two candidate blocks the one "
        "ending nearer the hold point, as a position hold keeps the drone near it), the stream "
        "starting in the air (height 0 there) with a downward altitude drift of up to 7 m, as "
        "a log that starts airborne with lifting current and holds a low hover.",
        "whether a predictor announces a departure that never comes when nothing in the window "
        "announces one (the truth is a hold that wanders by centimetres: holding the last "
        "position is close to exact here, and constant velocity extrapolates the logged "
        "velocity's wander).",
        "real minutes of hover: the blocks come from one stretch of 1 to 4 s (seams in battery "
        "and attitude), so wind gusts, drift and battery sag over minutes are not those of a "
        "real long hover; and only flights with such a stretch take part. The model is trained "
        "with held hovers of the training flights built the same way "
        "(windows.augment.hold_s), so on the model this checks what that teaches rather than "
        "testing it blind; and in most of these windows the model's prediction is its "
        "still-window fallback (windows.still: the last second's drift held on), so they test "
        "that rule as much as the network."),
    "another_pack": (
        "Each test flight's battery current scaled by a seeded factor of 0.5 to 2 plus an "
        "offset of up to 3 A, and its voltage that of a pack of 3, 4, 8 or 12 cells instead "
        "of the M100's 6, as another airframe's battery would read.",
        "how much a predictor's trajectory hangs on the battery's absolute level (hover current "
        "read as the take-off of R1's script).",
        "another airframe's dynamics: the motion is still the M100's on R1."),
    "low_takeoff": (
        "Every R1 take-off climbs on to a cruise altitude of 21 m or more, so the streams are "
        "built: each test flight's take-off cut at a seeded height of 1 to 5 m above the "
        "ground, where it goes on with the same flight's real level-off into the top of its "
        "climb (its last 6 m of climb, from where the vertical speed has fallen to the cut's), "
        "moved down and turned to start at the cut, up to 3 s after the drone flies off.",
        "whether a predictor reads a lift-off as the start of R1's climb to cruise (it is the "
        "motion that says so here, no absolute input), as on another autopilot's take-off to a "
        "few metres (BENCHMARKS: a PX4 SITL take-off to 2 m).",
        "a real low take-off: the seam joins two real pieces of one flight (position and yaw "
        "continuous, the vertical speed where the level-off passes through the cut's; the "
        "battery and attitude as they were at each), the level-off is the M100's from cruise "
        "climb speed, and the flight after it is R1's departure. Most windows are on the ground "
        "before the take-off; the airborne columns are the take-offs. The model is trained "
        "with low take-offs of the training flights built the same way "
        "(windows.augment.low_takeoffs), so on the model this checks what that teaches rather "
        "than testing it blind."),
    "leave_out": (
        "A model trained with every flight of one planned value held out (stages "
        "`leave-out-train`, `leave-out`; `make studies` holds out more), scored on those "
        "flights with every baseline fitted on the same split.",
        "whether the model extrapolates to a plan value it never flew (at an edge of the grid, "
        "beyond anything in training), where a memorised mission script breaks.",
        "other routes, sites or airframes: it is still R1's triangle from one site."),
}


def _name(key: str) -> str:
    return "MLF-ST (ours)" if key == "model" else TRAJECTORY_BASELINES.get(key, key)


def _h(h: str) -> str:
    return f"{h[:-1]} s" if h.endswith("s") else h


def _verdict(d: Mapping[str, float]) -> str:
    """The report's words for a model − baseline error interval (lower is better)."""
    if d["high"] < 0:
        return "better"
    if d["low"] > 0:
        return "worse"
    return "within noise"


def _gap(d: Mapping[str, float]) -> str:
    return (f"{d['estimate']:+.3f} m [{d['low']:+.3f}, {d['high']:+.3f}], "
            f"{_verdict(d)}")


def best_baseline(s: Mapping[str, Any], subset: str, h: str) -> str:
    fde = s["fde_m"]
    return min((b for b in fde if b != "model"), key=lambda b: fde[b][subset][h])


def side_by_side(fde: Mapping[str, Mapping[str, Mapping[str, float]]],
                 horizons: list[str]) -> list[str]:
    """Rows of mean 3-D error, all windows then airborne windows, per predictor."""
    lines = ["| predictor | " + " | ".join(f"all, t+{_h(h)}" for h in horizons) + " | "
             + " | ".join(f"airborne, t+{_h(h)}" for h in horizons) + " |",
             "|---|" + "---|" * 2 * len(horizons)]
    for key, subsets in fde.items():
        label = f"**{_name(key)}**" if key == "model" else _name(key)
        lines.append(f"| {label} | " + " | ".join(
            f"{subsets[sub][h]:.3f}" for sub in ("all", "airborne") for h in horizons) + " |")
    return lines


def _table(s: Mapping[str, Any]) -> list[str]:
    return side_by_side(s["fde_m"], list(s["fde_m"]["model"]["all"]))


def _gaps(s: Mapping[str, Any]) -> list[str]:
    """Per subset and horizon: the model minus constant velocity and minus the best baseline."""
    horizons = list(s["fde_m"]["model"]["all"])
    out = []
    for subset, key in (("all", "model_minus"), ("airborne", "model_minus_airborne")):
        diffs = s.get(key) or {}
        if CV in diffs:
            out.append(f"- model − constant velocity, {subset} windows: " + "; ".join(
                f"t+{_h(h)} {_gap(diffs[CV][h])}" for h in horizons))
        cells = []
        for h in horizons:
            b = best_baseline(s, subset, h)
            if b in diffs:
                cells.append(f"t+{_h(h)} {_name(b)} {_gap(diffs[b][h])}")
        if cells:
            out.append(f"- model − best baseline, {subset} windows: " + "; ".join(cells))
    return out


def _streams(key: str, s: Mapping[str, Any]) -> list[str]:
    done = s.get("streams") or []
    if key == "hover_hold" and done:
        lengths = sorted(d["stretch_s"] for d in done)
        return [f"{len(done)} test flights have a hover stretch to hold (stretches "
                f"{lengths[0]:g} to {lengths[-1]:g} s, at {min(d['height_m'] for d in done):g} to "
                f"{max(d['height_m'] for d in done):g} m, mean current "
                f"{min(d['current_a'] for d in done):g} to "
                f"{max(d['current_a'] for d in done):g} A).", ""]
    if key == "joined_midair" and done:
        return [f"Joined {min(d['joined_s'] for d in done):g} to "
                f"{max(d['joined_s'] for d in done):g} s into the flight, at "
                f"{min(d['height_there_m'] for d in done):g} to "
                f"{max(d['height_there_m'] for d in done):g} m; drift "
                f"{min(d['drift_m'] for d in done):+g} to {max(d['drift_m'] for d in done):+g} m.",
                ""]
    if key == "another_pack" and done:
        return [f"Current x{min(d['current_scale'] for d in done):.2f} to "
                f"x{max(d['current_scale'] for d in done):.2f}; cells "
                + ", ".join(str(c) for c in sorted({d['cells'] for d in done})) + ".", ""]
    if key == "low_takeoff" and done:
        return [f"{len(done)} test flights, cut at {min(d['cut_m'] for d in done):g} to "
                f"{max(d['cut_m'] for d in done):g} m climbing at "
                f"{min(d['climb_mps'] for d in done):g} to "
                f"{max(d['climb_mps'] for d in done):g} m/s; "
                f"{min(d['left_out_m'] for d in done):g} to "
                f"{max(d['left_out_m'] for d in done):g} m of climb left out.", ""]
    if key == "leave_out" and "held" in s:
        sp = s.get("splits", {})
        return [f"Held out: every flight with {s['held'].replace('=', ' = ')} "
                f"({sp.get('test', '?')} test flights; {sp.get('train', '?')} training, "
                f"{sp.get('val', '?')} validation flights without it).", ""]
    return []


def section(protocols: Mapping[str, Any] | None) -> list[str]:
    """The Generalisation section's lines."""
    lines = [
        "## Generalisation: what was tested, and what it can and cannot show",
        "",
        "R1 is one triangle flown from one site on one airframe; every log starts on the "
        "ground, and every test flight of the default split has a training flight of the same "
        "plan. Each protocol below takes one of those away. Every predictor is scored on the "
        "same windows of each protocol, with paired flight-bootstrap intervals (\"better\" / "
        "\"worse\": the interval of model − baseline excludes 0). The learned baselines are "
        "fitted on the training flights (mirror-augmented where the inputs allow). These are "
        "R1's own flights, transformed: none is another route, site or airframe, so passing "
        "them is necessary for generalisation, not proof of it. Turning or mirroring flights "
        "is not a protocol here: the heading-frame inputs make the model invariant to a turn "
        "by construction (the test suite checks it).",
        "",
    ]
    for key, s in (protocols or {}).items():
        if key != "default":
            lines += block(key, s)
    return lines


def block(key: str, s: Mapping[str, Any], heading: str | None = None) -> list[str]:
    """One protocol's lines: what it is, what it can and cannot show, its table and gaps."""
    what, can, cannot = ABOUT.get(key, ("", "", ""))
    return [f"### {heading or title(key).capitalize()}", "", what, "",
            f"It can show {can} It cannot show {cannot}", "", *_streams(key, s),
            f"{s['windows']:,} windows of {s['flights']} flights; mean 3-D error (m).", "",
            *_table(s), "", *_gaps(s), "",
            f"State macro F1: model {s['f1_macro']['model']:.3f}; " + ", ".join(
                f"{_name(k)} {v:.3f}" for k, v in s["f1_macro"].items() if k != "model")
            + ".", ""]


def protocol_verdict(key: str, s: Mapping[str, Any]) -> str:
    """One sentence: the model's error under a protocol against constant velocity and the best
    baseline at each horizon."""
    fde = s["fde_m"]
    horizons = list(fde["model"]["all"])
    head = (f"{title(key).capitalize()}: the model's mean error is "
            + " / ".join(f"{fde['model']['all'][h]:.2f}" for h in horizons) + " m")
    parts = []
    diffs = s.get("model_minus", {})
    if CV in diffs:
        parts.append("against constant velocity " + ", ".join(
            _verdict(diffs[CV][h]) for h in horizons))
    best = [best_baseline(s, "all", h) for h in horizons]
    parts.append("against the best baseline (" + ", ".join(_name(b) for b in dict.fromkeys(best))
                 + ") " + ", ".join(_verdict(diffs[b][h]) if b in diffs else "?"
                                    for b, h in zip(best, horizons, strict=True)))
    return head + " (" + "; ".join(parts) + f", at {' / '.join(_h(h) for h in horizons)})."
