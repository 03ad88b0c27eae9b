"""The report's part on what an operator acts on: the regions and state anticipation.

Read from an `Evaluation`'s `regions` and `anticipation`
(mlfst.evaluation.scoring.regions_anticipation); the main report
(mlfst.evaluation.report.markdown) places the section, its verdict and its figures.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from mlfst.evaluation.report.plotting import plt, save_figure
from mlfst.evaluation.result import Evaluation

REGION_NAMES = {"model": "model (spread head, per cell)",
                "model_online": "model, online (as the monitor)",
                "model_constant": "model, constant radius",
                "constant_velocity": "constant velocity, constant radius"}
MAIN_SUBSETS = ("all", "airborne", "TURN")   # every predictor; the rest: the model's only
TARGET = 0.85   # the issue's floor for every conditional subset at the 90 % level
ANTICIPATION_NAMES = {"model": "model (anticipation head)", "persistence": "persistence",
                      "causal_rule": "causal rule, held", "forest": "forest (future labels)"}


def _ci(iv: Mapping[str, float], fmt: str = ".3f") -> str:
    return f"{iv['estimate']:{fmt}} [{iv['low']:{fmt}}, {iv['high']:{fmt}}]"


def _sign(iv: Mapping[str, float]) -> str:
    """The report's words for a model − baseline F1 interval (higher is better)."""
    if iv["low"] > 0:
        return "better"
    if iv["high"] < 0:
        return "worse"
    return "within noise"


def _against(sign: str, name: str) -> str:
    """"better than X", "within noise of X", "worse than X"."""
    return f"within noise of {name}" if sign == "within noise" else f"{sign} than {name}"


def verdict(results: Evaluation) -> list[str]:
    """Plain sentences for the report's opening."""
    out = []
    reg = results.regions
    if reg:
        m = reg["predictors"]["model"]["all"]
        cov = ", ".join(f"{m[h]['coverage']['estimate']:.3f} at {h}" for h in m)
        ratio = ", ".join(f"{m[h]['radius_over_error']:.2f}" for h in m)
        out.append(f"The model's {reg['level']:.0%} regions hold the drone {cov} of the time "
                   f"on all test windows; their mean radius is {ratio} times the mean error.")
        out += _conditional_verdict(reg)
    ant = results.anticipation
    if ant and "model" in ant["predictors"]:
        tr = ant["predictors"]["model"].get("transition", {})
        first = next(iter(tr), None)
        if first is not None:
            parts = [_against(_sign(d["transition"][first]), ANTICIPATION_NAMES.get(n, n))
                     for n, d in ant["model_minus"].items() if first in d.get("transition", {})]
            out.append(f"Anticipating the states {first} ahead on transition windows (macro F1 "
                       f"{tr[first]['f1_macro']['estimate']:.3f}), the model is "
                       + "; ".join(parts) + ".")
        for state, o in ant.get("onsets", {}).get("states", {}).items():
            if o.get("threshold") is None:
                out.append(f"No alarm threshold keeps {state} false alarms to "
                           f"{ant['onsets']['max_false_per_hour']:g} per hour on validation "
                           "flights.")
            elif state == "TURN":
                low, high = o["false_per_hour_interval"]
                out.append(f"TURN onset alarms: {o['false_per_hour']:.1f} false per flight-hour, "
                           f"95 % interval {low:.1f} to {high:.1f} ({o['false_alarms']} in "
                           f"{o['hours']:.2f} h: few events, a wide interval); they announce "
                           f"{o['detected']} of {o['onsets']} onsets a median "
                           f"{o['median_lead_s']:.2f} s ahead.")
    return out


def worst_subset(per_sub: Mapping[str, Any]) -> tuple[str, str, float]:
    """(subset, horizon, coverage) of the lowest coverage over subsets and horizons."""
    cells = [(sub, h, v["coverage"]["estimate"]) for sub, per_h in per_sub.items()
             for h, v in per_h.items() if v["windows"]]
    return min(cells, key=lambda c: c[2])


def _conditional_verdict(reg: Mapping[str, Any]) -> list[str]:
    out = []
    for name in ("model", "model_online"):
        if name not in reg["predictors"]:
            continue
        sub, h, cov = worst_subset(reg["predictors"][name])
        flights = reg.get("per_flight", {}).get(name, {})
        last = list(flights)[-1] if flights else None
        spread = (f"; across flights the {last} coverage runs from {flights[last]['min']:.3f} "
                  f"(flight {flights[last]['worst_flight']}) to {flights[last]['max']:.3f}, "
                  f"{flights[last]['below_0.85']} of {flights[last]['flights']} flights below "
                  f"{TARGET:.2f}" if last else "")
        what = ("Conditionally calibrated" if name == "model"
                else f"Online (gamma {reg.get('online_gamma', 0):g}, as the monitor)")
        out.append(f"{what}, the lowest coverage over the subsets is {cov:.3f} ({sub}, {h})"
                   f"{spread}.")
    return out


def _region_table(reg: Mapping[str, Any]) -> list[str]:
    horizons = list(reg["predictors"]["model"]["all"])
    lines = ["| predictor | windows | " + " | ".join(
        f"coverage {h} | radius {h} (m) | radius / error {h}" for h in horizons) + " |",
        "|---|---|" + "---|---|---|" * len(horizons)]
    for sub in MAIN_SUBSETS:
        for name, subs in reg["predictors"].items():
            if sub not in subs:
                continue
            per = subs[sub]
            cells = [f"{_ci(per[h]['coverage'])} | {_ci(per[h]['radius_m'], '.2f')} | "
                     f"{per[h]['radius_over_error']:.2f}" for h in horizons]
            lines.append(f"| {REGION_NAMES.get(name, name)}, {sub} | "
                         f"{per[horizons[0]]['windows']:,} | " + " | ".join(cells) + " |")
    return lines


def _conditional_table(reg: Mapping[str, Any]) -> list[str]:
    """The model's regions, calibrated and online, on every subset."""
    horizons = list(reg["predictors"]["model"]["all"])
    lines = ["| subset | windows | " + " | ".join(
        f"coverage {h} | online {h} | radius {h} (m) | radius / error {h}" for h in horizons)
        + " |", "|---|---|" + "---|---|---|---|" * len(horizons)]
    online = reg["predictors"].get("model_online", {})
    for sub, per in reg["predictors"]["model"].items():
        cells = []
        for h in horizons:
            on = online.get(sub, {}).get(h)
            mark = " (below)" if per[h]["coverage"]["estimate"] < TARGET else ""
            cells.append(f"{_ci(per[h]['coverage'])}{mark} | "
                         + (f"{on['coverage']['estimate']:.3f}" if on else "n/a")
                         + f" | {per[h]['radius_m']['estimate']:.2f} | "
                         f"{per[h]['radius_over_error']:.2f}")
        lines.append(f"| {sub} | {per[horizons[0]]['windows']:,} | " + " | ".join(cells) + " |")
    return lines


def _flight_table(reg: Mapping[str, Any]) -> list[str]:
    lines = ["| regions | horizon | flights | worst (flight) | 10th percentile | median | best | "
             f"below {TARGET:.2f} |", "|---|---|---|---|---|---|---|---|"]
    for name, per_h in reg.get("per_flight", {}).items():
        for h, v in per_h.items():
            lines.append(f"| {REGION_NAMES.get(name, name)} | {h} | {v['flights']} | "
                         f"{v['min']:.3f} ({v['worst_flight']}) | {v['p10']:.3f} | "
                         f"{v['median']:.3f} | {v['max']:.3f} | {v['below_0.85']} |")
    return lines


def band_words(sub: str) -> str:
    """airborne_3-9mps -> 3-9 m/s; airborne_9mps_up -> 9 m/s and faster."""
    band = sub.removeprefix("airborne_")
    return band.replace("mps_up", " m/s and faster").replace("mps", " m/s")


def radius_by_speed(reg: Mapping[str, Any]) -> str:
    """What the figures say about the radius against speed (airborne, the last horizon)."""
    per = reg["predictors"]["model"]
    bands = [s for s in per if s.startswith("airborne_") and "mps" in s]
    if not bands:
        return ""
    h = list(per["all"])[-1]
    parts = [f"{per[b][h]['radius_m']['estimate']:.2f} m at {band_words(b)}"
             for b in bands if per[b][h]["windows"]]
    return (f"In airborne flight the model's mean {h} radius is " + ", ".join(parts)
            + " (the error: " + ", ".join(f"{per[b][h]['error_m']['estimate']:.2f} m"
                                          for b in bands if per[b][h]["windows"]) + ").")


def _score_table(reg: Mapping[str, Any]) -> list[str]:
    horizons = list(reg["predictors"]["model"]["all"])
    lines = ["| model minus | " + " | ".join(f"interval score {h} | NLL {h}" for h in horizons)
             + " |", "|---|" + "---|---|" * len(horizons)]
    for name, subs in reg["model_minus"].items():
        per = subs["all"]
        lines.append(f"| {REGION_NAMES.get(name, name)} | " + " | ".join(
            f"{_ci(per[h]['interval_score'], '.2f')} | {_ci(per[h]['nll'], '.2f')}"
            for h in horizons) + " |")
    return lines


def _anticipation_table(ant: Mapping[str, Any]) -> list[str]:
    horizons = [f"{h:g}s" for h in ant["horizons_s"]]
    lines = ["| predictor | " + " | ".join(f"all {h} | transition {h}" for h in horizons)
             + " |", "|---|" + "---|---|" * len(horizons)]
    for name, subs in ant["predictors"].items():
        cells = []
        for h in horizons:
            for sub in ("all", "transition"):
                v = subs.get(sub, {}).get(h)
                cells.append(_ci(v["f1_macro"]) if v else "n/a")
        lines.append(f"| {ANTICIPATION_NAMES.get(name, name)} | " + " | ".join(cells) + " |")
    lines += ["", "| model minus (macro F1, transition windows) | " + " | ".join(horizons)
              + " |", "|---|" + "---|" * len(horizons)]
    for name, subs in ant["model_minus"].items():
        tr = subs.get("transition", {})
        lines.append(f"| {ANTICIPATION_NAMES.get(name, name)} | " + " | ".join(
            f"{_ci(tr[h])} ({_sign(tr[h])})" if h in tr else "n/a" for h in horizons) + " |")
    windows = {h: ant["predictors"]["model"].get("transition", {}).get(h, {}).get("windows", 0)
               for h in horizons}
    lines += ["", "Transition windows (the label changes within the horizon): " + ", ".join(
        f"{n:,} at {h}" for h, n in windows.items()) + "."]
    return lines


def _onset_table(onsets: Mapping[str, Any]) -> list[str]:
    lines = ["| state | threshold | onsets | detected | median lead (s) | lead p25-p75 (s) | "
             "false alarms (flight-hours) | false alarms / h [95 % Poisson] | precision |",
             "|---|---|---|---|---|---|---|---|---|"]
    for state, o in onsets["states"].items():
        if o.get("threshold") is None:
            lines.append(f"| {state} | none within the limit | | | | | | | |")
            continue
        lines.append(f"| {state} | {o['threshold']:.2f} | {o['onsets']} | {o['detected']} | "
                     f"{o['median_lead_s']:.2f} | {o['lead_p25_s']:.2f} to "
                     f"{o['lead_p75_s']:.2f} | {o['false_alarms']} ({o['hours']:.2f} h) | "
                     f"{o['false_per_hour']:.2f} [{o['false_per_hour_interval'][0]:.2f}, "
                     f"{o['false_per_hour_interval'][1]:.2f}] | {o['precision']:.3f} |")
    return lines


def section(results: Evaluation) -> list[str]:
    """The markdown section; empty when the evaluation has neither regions nor anticipation."""
    reg, ant = results.regions, results.anticipation
    lines: list[str] = []
    if reg:
        lines += [
            f"## Prediction regions: a {reg['level']:.0%} ball about each predicted point",
            "",
            "Split-conformal on the calibration flights (validation flights that did not "
            "choose the checkpoint): the model's radius is its spread head's output times the "
            "conformal quantile of error / spread over the calibration windows of the window's "
            "cell (horizontal speed band at t, and whether the anticipation head expects the "
            "state to change: Mondrian calibration, nominal coverage per cell); the online "
            "rows scale it per flight, cell and horizon as `mlfst monitor` does, from the errors "
            "already paired with earlier radii, never below the calibrated radius; the "
            "baselines' is the plain conformal quantile of their calibration errors, the same "
            "for every window. Coverage is the share of windows whose flown position lies "
            "inside; it should be near the level in every calibrated row, and at or above it in "
            "the online rows (above it where the calibrated radius over-covers). "
            + radius_by_speed(reg),
            "",
            *_region_table(reg),
            "",
            "The model's regions on every subset (airborne by speed band at t; transition: the "
            "state changes within the longest horizon; steady: the rest); (below): under "
            f"{TARGET:.2f}:",
            "",
            *_conditional_table(reg),
            "",
            "Coverage per test flight:",
            "",
            *_flight_table(reg),
            "",
            "Interval score (radius + excess / alpha; lower is better) and the NLL of the error "
            "under the Gaussian whose ball the region is, model minus baseline (paired; below "
            "zero, the model's regions are better):",
            "",
            *_score_table(reg),
            "",
            "![regions](figures/regions.png)",
            "",
        ]
    if ant:
        ahead = ant.get("label_lookahead_s", {})
        lines += [
            "## State anticipation: the states 1, 2 and 3 s ahead",
            "",
            "The label at t is the offline rule on smoothed signals; its smoothing looks "
            + (", ".join(f"{s} {v:g} s" for s, v in ahead.items()) if ahead else "ahead")
            + " past t (labels.smooth_s, labels.centred), so the state at t is already a short "
            "forecast. The anticipation targets are those labels 1, 2, 3 s later. Macro F1, "
            "all windows and transition windows:",
            "",
            *_anticipation_table(ant),
            "",
        ]
        if "onsets" in ant:
            o = ant["onsets"]
            lines += [
                f"### Onsets, alarmed {o['horizon_s']:g} s ahead",
                "",
                f"An onset is announced by an alarm (the anticipation probability over the "
                f"threshold) that started at most {o['max_lead_s']:g} s before it, or at most "
                f"{o['late_s']:g} s after (a negative lead); a false alarm is one with the "
                f"state off from its start through {o['max_lead_s']:g} s later. The threshold "
                f"is the best recall within {o['max_false_per_hour']:g} false alarms per "
                "flight-hour on the calibration flights' every window (stride 1, as here), then "
                "applied here; the false-alarm rate's interval is the exact Poisson one.",
                "",
                *_onset_table(o),
                "",
                "![onsets](figures/onsets.png)",
                "",
            ]
    return lines


def regions_figure(results: Evaluation, path: Path) -> Path:
    reg = results.regions
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    subs = list(reg["predictors"]["model"])
    for name, per in reg["predictors"].items():
        for sub, style in zip(subs, ("-", "--", ":"), strict=False):
            hs = list(per[sub])
            x = [float(h.rstrip("s")) for h in hs]
            axes[0].plot(x, [per[sub][h]["coverage"]["estimate"] for h in hs], style,
                         marker="o", label=f"{REGION_NAMES.get(name, name)}, {sub}")
            axes[1].plot(x, [per[sub][h]["radius_m"]["estimate"] for h in hs], style,
                         marker="o", label=f"{REGION_NAMES.get(name, name)}, {sub}")
    axes[0].axhline(reg["level"], color="k", lw=0.8)
    axes[0].set(xlabel="horizon (s)", ylabel="coverage", title="coverage (line: the level)")
    axes[1].set(xlabel="horizon (s)", ylabel="mean radius (m)", title="mean radius")
    axes[1].legend(fontsize=7)
    fig.tight_layout()
    return save_figure(fig, path)


def onsets_figure(results: Evaluation, path: Path) -> Path:
    o = results.anticipation["onsets"]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for state, entry in o["states"].items():
        c = entry["curve"]
        axes[0].plot(c["recall"], c["precision"], marker=".", label=state)
        axes[1].plot(c["false_per_hour"], c["median_lead_s"], marker=".", label=state)
    axes[0].set(xlabel="recall (onsets announced)", ylabel="precision (alarms not false)",
                title="precision-recall over thresholds (test)")
    axes[1].axvline(o["max_false_per_hour"], color="k", lw=0.8)
    axes[1].set(xscale="symlog", xlabel="false alarms per flight-hour",
                ylabel="median lead (s)", title="lead against false alarms")
    axes[0].legend()
    fig.tight_layout()
    return save_figure(fig, path)


def figures(results: Evaluation, out_dir: Path) -> list[Path]:
    out = []
    if results.regions:
        out.append(regions_figure(results, out_dir / "regions.png"))
    if results.anticipation and "onsets" in results.anticipation:
        out.append(onsets_figure(results, out_dir / "onsets.png"))
    return out

