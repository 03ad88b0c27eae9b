"""The human-readable side of an evaluation: the figures, report.md and the console table.

Everything here reads an `Evaluation` (made by `protocols.score.evaluate_windows`) and the
protocols' summaries beside it; nothing is recomputed except what a figure draws. One test, one
set of words everywhere: `verdict` ("better", "within noise", "worse": where the 95 % interval of
the paired model − baseline difference lies). Owns: the display names (NAMES), the paper's
figures, `verdict`, `opening_table`, `summary`, `markdown`, `figures`, `console_table`.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from mlfst import STATES
from mlfst.evaluation.baselines.suite import STATE_BASELINES, TRAJECTORY_BASELINES
from mlfst.evaluation.report import regions_anticipation
from mlfst.evaluation.report.generalise import protocol_verdict, section, side_by_side
from mlfst.evaluation.report.plotting import plt, save_figure
from mlfst.evaluation.result import Evaluation
from mlfst.evaluation.scoring.metrics import best_baselines

# Palamas et al., Dataset-1: Table II (mean Euclidean error, m), Table III, Table IV.
PAPER_TABLE2 = {"1s": 2.5521, "2s": 2.6637, "3s": 3.4412}
PAPER_P90 = {"1s": 2.45, "2s": 2.5, "3s": 3.56}
PAPER_TABLE3 = {
    "IDLE-HOVER": (0.9671, 0.9333, 0.9499), "ASCEND": (0.9561, 0.9186, 0.937),
    "TURN": (0.795, 0.4683, 0.5898), "HMSL": (0.9842, 0.9826, 0.9834),
    "DESCEND": (0.8079, 0.975, 0.8836),
}
PAPER_TABLE4 = {"micro": (0.9877, 0.9825, 0.9851), "macro": (0.9021, 0.8556, 0.8687)}
NAMES = {"model": "MLF-ST (ours)", **TRAJECTORY_BASELINES, **STATE_BASELINES}
# The state-identification target on our labels.


def name(key: str) -> str:
    return NAMES.get(key, key)


def verdict(diff: Mapping[str, float], lower_is_better: bool = True) -> str:
    """'better', 'worse' or 'within noise' from the interval of (model - baseline)."""
    low, high = diff["low"], diff["high"]
    if not (np.isfinite(low) and np.isfinite(high)):
        return "no interval"
    if high < 0:
        return "better" if lower_is_better else "worse"
    if low > 0:
        return "worse" if lower_is_better else "better"
    return "within noise"


def _h(h: str) -> str:
    """"3s" as "3 s"."""
    return f"{h[:-1]} s" if h.endswith("s") else h


def ci(iv: Mapping[str, float], fmt: str = ".2f") -> str:
    return f"{iv['estimate']:{fmt}} [{iv['low']:{fmt}}, {iv['high']:{fmt}}]"


# ------------------------------------------------------------------------------------------
# figures
# ------------------------------------------------------------------------------------------

def _styles(keys: list[str]) -> dict[str, dict[str, Any]]:
    colours = plt.get_cmap("tab10")
    out, i = {}, 0
    for k in keys:
        if k == "model":
            out[k] = {"color": "black", "lw": 2.2, "zorder": 5}
        else:
            out[k] = {"color": colours(i % 10), "lw": 1.1}
            i += 1
    return out


def error_cdf_figure(results: Evaluation, path: Path) -> Path:
    steps, errors = results.horizon_steps, results.per_window.errors_3d
    styles = _styles(list(errors))
    fig, axes = plt.subplots(1, len(steps), figsize=(4.6 * len(steps), 4.0), sharey=True)
    axes = np.atleast_1d(axes)
    for ax, (h, k) in zip(axes, steps.items(), strict=True):
        for key, err in errors.items():
            e = np.sort(err[:, k])
            ax.plot(e, np.linspace(0, 1, len(e)), label=name(key), **styles[key])
            p90 = np.percentile(e, 90)
            ax.plot([p90], [0.9], marker="o", ms=4, color=styles[key]["color"], zorder=6)
        ax.axhline(0.9, color="grey", lw=0.6, ls=":")
        ax.set_title(f"t + {_h(h)}")
        ax.set_xlabel("3-D error (m)")
        ref = errors.get("constant_velocity", errors["model"])
        ax.set_xlim(0, float(np.percentile(ref[:, k], 98)))
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("share of test windows")
    axes[-1].legend(loc="lower right", fontsize=7)
    fig.suptitle("Error CDF per horizon; dots: each predictor's 90th percentile", y=1.02)
    return save_figure(fig, path)


def intervals_figure(results: Evaluation, path: Path) -> Path:
    """Mean 3-D error with its 95 % flight-bootstrap interval, per predictor and horizon."""
    ivs = results.trajectory_intervals["predictors"]
    keys = list(ivs)
    horizons = results.horizons
    styles = _styles(keys)
    fig, axes = plt.subplots(1, len(horizons), figsize=(4.2 * len(horizons), 0.45 * len(keys)
                                                        + 1.2), sharey=True)
    axes = np.atleast_1d(axes)
    y = np.arange(len(keys))[::-1]
    for ax, h in zip(axes, horizons, strict=True):
        for yi, key in zip(y, keys, strict=True):
            m = ivs[key][h]["mean"]
            # clipped: with very few flights rounding can put the estimate a hair outside
            ax.errorbar(m["estimate"], yi, xerr=[[max(0.0, m["estimate"] - m["low"])],
                                                 [max(0.0, m["high"] - m["estimate"])]],
                        fmt="o", color=styles[key]["color"], capsize=3)
        ax.axvspan(ivs["model"][h]["mean"]["low"], ivs["model"][h]["mean"]["high"],
                   color="black", alpha=0.08)
        ax.set_title(f"t + {_h(h)}")
        ax.set_xlabel("mean 3-D error (m, log scale)")
        ax.set_xscale("log")   # hold-last-position is an order of magnitude off the rest
        ax.grid(alpha=0.3, axis="x", which="both")
    axes[0].set_yticks(y, [name(k) for k in keys])
    fig.suptitle("Mean error and 95 % interval (test flights resampled); shaded: MLF-ST",
                 y=1.03)
    return save_figure(fig, path)


def confusion_figure(results: Evaluation, path: Path) -> Path:
    fig, axes = plt.subplots(1, len(STATES), figsize=(3.0 * len(STATES), 3.0))
    for ax, s in zip(axes, STATES, strict=True):
        cm = np.asarray(results.states["per_class"][s]["confusion"])
        ax.imshow(cm, cmap="Blues")
        for (i, j), v in np.ndenumerate(cm):
            ax.text(j, i, f"{v}", ha="center", va="center",
                    color="white" if v > cm.max() / 2 else "black")
        ax.set_xticks([0, 1], ["off", "on"])
        ax.set_yticks([0, 1], ["off", "on"])
        ax.set_xlabel("predicted")
        ax.set_title(f"{s}\nF1 {results.states['per_class'][s]['f1']:.3f}")
    axes[0].set_ylabel("actual")
    fig.suptitle("Multilabel confusion matrices of MLF-ST (test windows)", y=1.06)
    return save_figure(fig, path)


def typical_flight(results: Evaluation) -> int:
    """The test flight whose mean 3-s model error is the median over flights (a typical one)."""
    k = results.horizon_steps[results.horizons[-1]]
    flights, errors = results.per_window.flights, results.per_window.errors_3d["model"]
    ids = np.unique(flights)
    per_flight = np.array([errors[flights == f, k].mean() for f in ids])
    return int(ids[np.argsort(per_flight)[len(ids) // 2]])


def flight_figure(results: Evaluation, path: Path, every: int = 10) -> Path:
    """3-D and top-down views of one test flight with the model's predicted 3-s positions."""
    per_window = results.per_window
    h = results.horizons[-1]
    k = results.horizon_steps[h]
    flight = typical_flight(results)
    sel = np.flatnonzero(per_window.flights == flight)
    ends = per_window.ends[sel]
    pos = np.asarray(per_window.pos)
    flown = pos[ends[0]:ends[-1] + k + 2]
    shown = sel[::every]
    origin = pos[per_window.ends[shown]]
    predicted = origin + per_window.predictions["model"][shown, k]
    actual = origin + per_window.true[shown, k]
    err = np.linalg.norm(predicted - actual, axis=1)

    fig = plt.figure(figsize=(14, 5.6))
    fig.subplots_adjust(wspace=0.35)   # room between the 3-D z label and the map
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    ax3.plot(*flown.T, color="grey", lw=1.0, label="flown path")
    sc = ax3.scatter(*predicted.T, c=err, cmap="viridis", s=9, label=f"predicted t + {_h(h)}")
    ax3.set_xlabel("east (m)")
    ax3.set_ylabel("north (m)")
    ax3.set_zlabel("up (m)")
    ax3.legend(loc="upper left", fontsize=8)
    ax2 = fig.add_subplot(1, 2, 2)
    ax2.plot(flown[:, 0], flown[:, 1], color="grey", lw=1.0, label="flown path")
    for o, p in zip(origin, predicted, strict=True):
        ax2.plot([o[0], p[0]], [o[1], p[1]], color="tab:orange", lw=0.4, alpha=0.6)
    ax2.scatter(predicted[:, 0], predicted[:, 1], c=err, cmap="viridis", s=9,
                label=f"predicted t + {_h(h)} (line from t)")
    ax2.set_aspect("equal", adjustable="datalim")
    ax2.set_xlabel("east (m)")
    ax2.set_ylabel("north (m)")
    ax2.legend(loc="best", fontsize=8)
    ax2.grid(alpha=0.3)
    fig.colorbar(sc, ax=ax2, label=f"error at t + {_h(h)} (m)")
    fig.suptitle(f"Test flight {flight} (median 3-s error of the test flights): every "
                 f"{every}th window's prediction", y=0.98)
    return save_figure(fig, path)


def figures(results: Evaluation, out_dir: Path) -> list[Path]:
    paths = [error_cdf_figure(results, out_dir / "error_cdf.png"),
             intervals_figure(results, out_dir / "intervals.png"),
             confusion_figure(results, out_dir / "confusion.png")]
    if len(results.per_window.ends):
        paths.append(flight_figure(results, out_dir / "flight.png"))
    return paths + regions_anticipation.figures(results, out_dir)


# ------------------------------------------------------------------------------------------
# report.md
# ------------------------------------------------------------------------------------------

def opening_table(results: Evaluation) -> list[str]:
    """The report's first lines: the model against the best baseline at each horizon, all and
    airborne windows, with the paired interval and its verdict."""
    traj, ivs = results.trajectory, results.trajectory_intervals
    lines = ["| windows | horizon | model (m) | best baseline (m) | model − it, 95 % interval "
             "(paired) | verdict | baselines the model does not beat |",
             "|---|---|---|---|---|---|---|"]
    for subset, key in (("all", "model_minus"), ("airborne", "model_minus_airborne")):
        best = best_baselines(traj, subset)
        for h in results.horizons:
            b = best[h]
            d = ivs[key][b][h]
            unbeaten = [name(k) for k, per_h in ivs[key].items()
                        if verdict(per_h[h]) != "better"]
            lines.append(
                f"| {subset} | {_h(h)} | {traj['model'][subset]['3d'][h]['mean']:.3f} | "
                f"{name(b)} {traj[b][subset]['3d'][h]['mean']:.3f} | {d['estimate']:+.3f} "
                f"[{d['low']:+.3f}, {d['high']:+.3f}] | {verdict(d)} | "
                f"{', '.join(unbeaten) or 'none'} |")
    return lines


def summary(results: Evaluation) -> str:
    """At most five plain sentences under the opening table: what was scored, whether the
    model beats every baseline (by the paired intervals: the report's one test), state
    identification and the regions."""
    ivs = results.trajectory_intervals
    flights, horizons = results.flights, results.horizons
    parts = [f"Every predictor is scored on the same {results.windows:,} windows of {flights} "
             f"test flight{'s' if flights != 1 else ''}; \"better\" means the 95 % interval of "
             "the paired difference (resampling flights) lies below zero."]
    lost = [f"{name(k)} at {_h(h)} ({subset})"
            for subset, key in (("all", "model_minus"), ("airborne", "model_minus_airborne"))
            for k, per_h in ivs[key].items() for h in horizons
            if verdict(per_h[h]) != "better"]
    parts.append("The model is better than every trajectory baseline at every horizon, on all "
                 "and on airborne windows." if not lost else
                 "The model is better than every trajectory baseline except "
                 + "; ".join(lost) + " (within noise or worse there).")
    sivs = results.state_intervals
    macro = sivs["predictors"]["model"]["macro"]
    against = []
    for key in results.state_baselines:
        v = verdict(sivs["model_minus"][key]["macro"], lower_is_better=False)
        against.append(f"{v} than the {name(key)}" if v != "within noise"
                       else f"within noise of the {name(key)}")
    parts.append(f"State identification: macro F1 {ci(macro, '.3f')}, "
                 + ", ".join(against) + ".")
    regions = regions_anticipation.verdict(results)
    if regions:
        parts.append(regions[0])
    parts.append("Each generalisation protocol, the regions' conditional coverage, "
                 "anticipation and onsets have one line each in the next section.")
    return " ".join(parts)


def details(results: Evaluation, protocols: Mapping[str, Any] | None) -> list[str]:
    """The section under the opening: one line per protocol and per forecast, each with its
    verdict, and how every figure is scored."""
    lines = [f"- {protocol_verdict(k, s)}" for k, s in (protocols or {}).items()
             if k != "default"]
    lines += [f"- {v}" for v in regions_anticipation.verdict(results)[1:]]
    iv = results.intervals
    return [
        "## The other tests, one line each",
        "",
        *lines, *([""] if lines else []),
        f"Every predictor is scored on exactly the same {results.windows:,} windows. Errors "
        "are Euclidean distances in metres between the predicted and the flown position. "
        f"Intervals are {iv['level']:.0%} percentile intervals from {iv['resamples']} bootstrap "
        "resamples of the test flights (not of windows: windows of one flight are strongly "
        "correlated). \"Better\"/\"worse\" means the interval of the paired difference "
        "excludes zero; otherwise the two are within noise. The paper's figures are on its own "
        "split, targets and unpublished labels, so they are context, not a like-for-like match.",
        "",
    ]


def _trajectory_table(results: Evaluation) -> list[str]:
    ivs = results.trajectory_intervals["predictors"]
    horizons = results.horizons
    best = set(results.best_baseline.values())
    head = ("| predictor | " + " | ".join(f"t+{_h(h)} mean [95 % CI] | t+{_h(h)} p90 / p95"
                                          for h in horizons) + " |")
    lines = [head, "|---|" + "---|---|" * len(horizons)]
    for key, per_h in ivs.items():
        label = f"**{name(key)}**" if key == "model" else name(key) + (
            " (best at some horizon)" if key in best else "")
        cells = [f"{ci(v['mean'])} | {v['p90']['estimate']:.2f} / {v['p95']['estimate']:.2f}"
                 for v in per_h.values()]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    lines.append("| paper, MLF-ST (Table II; p90 from its text) | " + " | ".join(
        f"{PAPER_TABLE2.get(h, float('nan')):.2f} | {PAPER_P90.get(h, float('nan')):.2f} / –"
        for h in horizons) + " |")
    return lines


def _difference_table(results: Evaluation) -> list[str]:
    diffs = results.trajectory_intervals["model_minus"]
    horizons = results.horizons
    lines = ["| baseline | " + " | ".join(f"t+{_h(h)}: model − baseline (m)" for h in horizons)
             + " |", "|---|" + "---|" * len(horizons)]
    for key, per_h in diffs.items():
        lines.append(f"| {name(key)} | " + " | ".join(
            f"{d['estimate']:+.3f} [{d['low']:+.3f}, {d['high']:+.3f}] {verdict(d)}"
            for d in per_h.values()) + " |")
    return lines


def _kind_table(results: Evaluation, subset: str, kind: str) -> list[str]:
    horizons = results.horizons
    lines = ["| predictor | " + " | ".join(f"t+{_h(h)} mean / p90 / p95" for h in horizons) + " |",
             "|---|" + "---|" * len(horizons)]
    for key, tm in results.trajectory.items():
        lines.append(f"| {name(key)} | " + " | ".join(
            f"{s['mean']:.2f} / {s['p90']:.2f} / {s['p95']:.2f}"
            for s in tm[subset][kind].values()) + " |")
    return lines


def _breakdown_table(results: Evaluation) -> list[str]:
    bd = results.breakdowns
    horizons = results.horizons
    last = horizons[-1]
    best = results.best_baseline[last]
    lines = ["| group | windows | " + " | ".join(f"t+{_h(h)} mean" for h in horizons)
             + f" | t+{_h(last)} p90 / p95 | t+{_h(last)} horizontal / vertical mean | "
             f"{name(best)} t+{_h(last)} mean |",
             "|---|---|" + "---|" * len(horizons) + "---|---|---|"]
    for group, members in bd["model"].items():
        for member, m in members.items():
            if m["windows"] == 0:
                continue
            b = bd.get(best, bd["model"])[group][member]["3d"][last]["mean"]
            lines.append(
                f"| {group}: {member} | {m['windows']:,} | "
                + " | ".join(f"{m['3d'][h]['mean']:.2f}" for h in horizons)
                + f" | {m['3d'][last]['p90']:.2f} / {m['3d'][last]['p95']:.2f} | "
                f"{m['horizontal'][last]['mean']:.2f} / {m['vertical'][last]['mean']:.2f} | "
                f"{b:.2f} |")
    return lines


def _state_tables(results: Evaluation) -> list[str]:
    st = results.states
    baselines = results.state_baselines
    sivs = results.state_intervals["predictors"]
    lines = ["| class | precision | recall | F1 [95 % CI] | support | paper P / R / F1 | "
             + " | ".join(f"{name(k)} F1" for k in baselines) + " |",
             "|---|---|---|---|---|---|" + "---|" * len(baselines)]
    for s in STATES:
        c = st["per_class"][s]
        pp = PAPER_TABLE3[s]
        lines.append(
            f"| {s} | {c['precision']:.3f} | {c['recall']:.3f} | {ci(sivs['model'][s], '.3f')} | "
            f"{c['support']} | {pp[0]:.3f} / {pp[1]:.3f} / {pp[2]:.3f} | "
            + " | ".join(f"{sb['per_class'][s]['f1']:.3f}" for sb in baselines.values())
            + " |")
    lines += ["", "Averages (paper Table IV):", "",
              "| predictor | micro P / R / F1 | macro P / R / F1 | macro F1 [95 % CI] | "
              "model − it, macro F1 | model − it, TURN F1 |",
              "|---|---|---|---|---|---|"]
    diffs = results.state_intervals["model_minus"]
    rows = [("model", st), *baselines.items()]
    for key, m in rows:
        d = diffs.get(key)
        dcells = ("– | –" if d is None else
                  " | ".join(f"{d[c]['estimate']:+.3f} [{d[c]['low']:+.3f}, {d[c]['high']:+.3f}] "
                             f"{verdict(d[c], lower_is_better=False)}" for c in ("macro", "TURN")))
        lines.append(
            f"| {name(key)} | {m['micro']['precision']:.3f} / {m['micro']['recall']:.3f} / "
            f"{m['micro']['f1']:.3f} | {m['macro']['precision']:.3f} / {m['macro']['recall']:.3f}"
            f" / {m['macro']['f1']:.3f} | {ci(sivs[key]['macro'], '.3f')} | {dcells} |")
    pp, pm = PAPER_TABLE4["micro"], PAPER_TABLE4["macro"]
    lines.append(f"| paper, MLF-ST | {pp[0]:.3f} / {pp[1]:.3f} / {pp[2]:.3f} | {pm[0]:.3f} / "
                 f"{pm[1]:.3f} / {pm[2]:.3f} | – | – | – |")
    return lines


def markdown(results: Evaluation, title: str,
             protocols: Mapping[str, Any] | None = None) -> str:
    """report.md: the opening (the table and at most five sentences), one line per other test,
    then every table and figure; `protocols` (the evaluate stage's) in its Generalisation
    section."""
    fitted = results.baselines_fitted
    lines = [
        f"# MLF-ST evaluation: {title}",
        "",
        "## In short: does the model beat every baseline, on which windows",
        "",
        *opening_table(results),
        "",
        summary(results),
        "",
        *details(results, protocols),
        "## Headline: mean 3-D error, all windows and airborne windows (m)",
        "",
        "About a quarter of the windows are on the ground, where every predictor is nearly "
        "perfect: the airborne columns are the harder test.",
        "",
        *side_by_side({k: {s: {h: v["mean"] for h, v in tm[s]["3d"].items()}
                            for s in ("all", "airborne")}
                        for k, tm in results.trajectory.items()}, results.horizons),
        "",
        *section(protocols),
        "## Trajectory: every predictor, all windows (paper Table II)",
        "",
        *_trajectory_table(results),
        "",
        "![mean error with intervals](figures/intervals.png)",
        "",
        "## The model against each baseline (paired, same windows)",
        "",
        *_difference_table(results),
        "",
        "## Horizontal and vertical error, all windows (m)",
        "",
        "Horizontal:",
        "",
        *_kind_table(results, "all", "horizontal"),
        "",
        "Vertical (absolute):",
        "",
        *_kind_table(results, "all", "vertical"),
        "",
        "## Airborne windows only, 3-D (m)",
        "",
        *_kind_table(results, "airborne", "3d"),
        "",
        "## Where the model errs: 3-D error by state, airborne, planned speed and altitude",
        "",
        "States overlap (a window is in every state that is on at its last step t); the "
        "planned speed, altitude and payload are the flight's parameters.csv values.",
        "",
        *_breakdown_table(results),
        "",
        "![error CDF](figures/error_cdf.png)",
        "",
        "![a test flight](figures/flight.png)",
        "",
        "## Current state (paper Tables III and IV)",
        "",
        *_state_tables(results),
        "",
        f"Exact-match accuracy of the model (every state right): "
        f"{results.states['exact_match']:.3f}.",
        "",
        "![confusion matrices](figures/confusion.png)",
        "",
        *regions_anticipation.section(results),
        "## How the baselines were fitted",
        "",
        "Hold, constant velocity (the measured ENU velocity at t), the finite-difference "
        "velocity over the last second and the constant-acceleration quadratic fit over the "
        "last 2 s need no fitting. The Kalman filter's process-to-measurement noise ratio, "
        "ridge (on the model's own inputs, learning the model's target in the model's frame) "
        "and the random forest are fitted on a seeded sample of training windows; kNN "
        "remembers training windows and its k is chosen on validation windows. The labelling "
        "rule on the window is the rule that made the labels, with trailing instead of centred "
        "smoothing, so that it sees only the input window."
        + (f" Fitted here: Kalman noise ratio {fitted['kalman_noise_ratio']:.3g}, kNN k = "
           f"{fitted['knn_k']} over {fitted.get('knn_windows', 0):,} training windows, ridge "
           f"alpha {fitted['ridge_alpha']:g}, "
           f"{fitted['forest_trees']} trees." if fitted else ""),
        "",
        "The single-task models (same trunk, one loss) and the spread over split seeds are in "
        "[studies/report.md](studies/report.md) (`make studies`).",
        "",
        "Data: Rodrigues et al. (2021), \"Data Collected with Package Delivery Quadcopter "
        "Drone\", Carnegie Mellon University, DOI 10.1184/R1/12683453, CC BY 4.0.",
        "",
    ]
    return "\n".join(lines)


def console_table(results: Evaluation) -> str:
    hs = results.horizons
    width = 34
    ivs = results.trajectory_intervals["predictors"]
    out = [f"\nTest: {results.windows} windows, {results.flights} flights; mean 3-D error "
           "(m) [95 % interval, flights resampled]",
           f"{'predictor':<{width}}" + "".join(f"{'t+' + h:>22}" for h in hs)]
    for key in results.trajectory:
        out.append(f"{name(key):<{width}}" + "".join(
            f"{ivs[key][h]['mean']['estimate']:>8.3f} [{ivs[key][h]['mean']['low']:5.2f},"
            f"{ivs[key][h]['mean']['high']:5.2f}]" for h in hs))
    out.append("\nAirborne windows only, mean 3-D error (m): " + ", ".join(
        f"{name(k)} " + " / ".join(f"{tm['airborne']['3d'][h]['mean']:.3f}" for h in hs)
        for k, tm in results.trajectory.items()))
    st = results.states
    out.append("\nState identification: " + ", ".join(
        f"{s} F1 {st['per_class'][s]['f1']:.3f}" for s in STATES))
    out.append(f"macro F1 {st['macro']['f1']:.3f}, micro F1 {st['micro']['f1']:.3f}, "
               f"exact match {st['exact_match']:.3f}")
    for key, sb in results.state_baselines.items():
        out.append(f"  {name(key)}: macro F1 {sb['macro']['f1']:.3f}, TURN F1 "
                   f"{sb['per_class']['TURN']['f1']:.3f}")
    return "\n".join(out)
