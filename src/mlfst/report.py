"""The human-readable side of an evaluation: figures, report.md and the console table."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from mlfst import STATES, atomic

# Palamas et al., Dataset-1: Table II (mean Euclidean error, m), Table III, Table IV.
PAPER_TABLE2 = {"1s": 2.5521, "2s": 2.6637, "3s": 3.4412}
PAPER_P90 = {"1s": 2.45, "2s": 2.5, "3s": 3.56}
PAPER_TABLE3 = {
    "IDLE-HOVER": (0.9671, 0.9333, 0.9499), "ASCEND": (0.9561, 0.9186, 0.937),
    "TURN": (0.795, 0.4683, 0.5898), "HMSL": (0.9842, 0.9826, 0.9834),
    "DESCEND": (0.8079, 0.975, 0.8836),
}
PAPER_TABLE4 = {"micro": (0.9877, 0.9825, 0.9851), "macro": (0.9021, 0.8556, 0.8687)}
NAMES = {"model": "MLF-ST (ours)", "constant_velocity": "constant velocity", "ridge": "ridge"}


def _save(fig: plt.Figure, path: Path) -> Path:
    atomic.write_with(path, lambda p: fig.savefig(p, format="png", dpi=120, bbox_inches="tight"))
    plt.close(fig)
    return path


def figures(results: Mapping[str, Any], out_dir: Path) -> list[Path]:
    arr = results["_arrays"]
    steps = arr["steps"]
    fig, axes = plt.subplots(1, len(steps), figsize=(4.2 * len(steps), 3.4), sharey=True)
    for ax, (h, k) in zip(np.atleast_1d(axes), steps.items(), strict=True):
        for name, errors in arr["errors_3d"].items():
            err = np.sort(errors[:, k])
            ax.plot(err, np.linspace(0, 1, len(err)), label=NAMES.get(name, name))
        ax.axhline(0.9, color="grey", lw=0.6, ls=":")
        ax.set_title(f"t + {h}")
        ax.set_xlabel("3-D error (m)")
        ax.set_xlim(0, np.percentile(arr["errors_3d"]["constant_velocity"][:, k], 99))
        ax.grid(alpha=0.3)
    np.atleast_1d(axes)[0].set_ylabel("share of test windows")
    np.atleast_1d(axes)[-1].legend(loc="lower right")
    fig.suptitle("Error CDF per horizon (dotted: 90th percentile)", y=1.04)
    paths = [_save(fig, out_dir / "error_cdf.png")]

    fig, axes = plt.subplots(1, len(STATES), figsize=(3.0 * len(STATES), 3.0))
    for ax, s in zip(axes, STATES, strict=True):
        cm = np.asarray(results["states"]["per_class"][s]["confusion"])
        ax.imshow(cm, cmap="Blues")
        for (i, j), v in np.ndenumerate(cm):
            ax.text(j, i, f"{v}", ha="center", va="center",
                    color="white" if v > cm.max() / 2 else "black")
        ax.set_xticks([0, 1], ["off", "on"])
        ax.set_yticks([0, 1], ["off", "on"])
        ax.set_xlabel("predicted")
        ax.set_title(f"{s}\nF1 {results['states']['per_class'][s]['f1']:.3f}")
    axes[0].set_ylabel("actual")
    fig.suptitle("Multilabel confusion matrices (test windows)", y=1.06)
    paths.append(_save(fig, out_dir / "confusion.png"))
    return paths


def _traj_rows(results: Mapping[str, Any], subset: str) -> list[str]:
    rows = []
    for name, tm in results["trajectory"].items():
        cells = [f"{s['mean']:.2f} / {s['median']:.2f} / {s['p90']:.2f}"
                 for s in tm[subset]["3d"].values()]
        rows.append(f"| {NAMES.get(name, name)} | " + " | ".join(cells) + " |")
    return rows


def markdown(results: Mapping[str, Any], title: str) -> str:
    hs = list(results["trajectory"]["model"]["all"]["3d"])
    head = "| predictor | " + " | ".join(f"t+{h} mean / median / p90 (m)" for h in hs) + " |"
    sep = "|---|" + "---|" * len(hs)
    paper = ("| paper, MLF-ST (Table II; p90 from its text) | "
             + " | ".join(f"{PAPER_TABLE2.get(h, float('nan')):.2f} / – / "
                          f"{PAPER_P90.get(h, float('nan')):.2f}" for h in hs) + " |")
    lines = [
        f"# MLF-ST evaluation: {title}",
        "",
        f"{results['windows']} windows from {results['flights']} flights. Errors are 3-D "
        "Euclidean distances between predicted and flown positions; every predictor is scored "
        "on the same windows. The paper's figures are on its own split and labels.",
        "",
        "## Trajectory, all windows (paper Table II)",
        "",
        head, sep, *_traj_rows(results, "all"), paper,
        "",
        "## Trajectory, airborne windows only",
        "",
        head, sep, *_traj_rows(results, "airborne"),
        "",
        "## Horizontal error only, all windows (mean, m)",
        "",
        "| predictor | " + " | ".join(f"t+{h}" for h in hs) + " |", sep,
    ]
    for name, tm in results["trajectory"].items():
        lines.append(f"| {NAMES.get(name, name)} | "
                     + " | ".join(f"{s['mean']:.2f}" for s in tm["all"]["horizontal"].values())
                     + " |")
    st = results["states"]
    lines += [
        "",
        "## Current state, per class (paper Table III)",
        "",
        "| class | precision | recall | F1 | support | paper P / R / F1 |",
        "|---|---|---|---|---|---|",
    ]
    for s in STATES:
        c = st["per_class"][s]
        pp = PAPER_TABLE3[s]
        lines.append(f"| {s} | {c['precision']:.3f} | {c['recall']:.3f} | {c['f1']:.3f} | "
                     f"{c['support']} | {pp[0]:.3f} / {pp[1]:.3f} / {pp[2]:.3f} |")
    lines += [
        "",
        "## Averages (paper Table IV)",
        "",
        "| average | precision | recall | F1 | paper P / R / F1 |",
        "|---|---|---|---|---|",
    ]
    for a in ("micro", "macro"):
        pp = PAPER_TABLE4[a]
        lines.append(f"| {a} | {st[a]['precision']:.3f} | {st[a]['recall']:.3f} | "
                     f"{st[a]['f1']:.3f} | {pp[0]:.3f} / {pp[1]:.3f} / {pp[2]:.3f} |")
    lines += [
        "",
        f"Exact-match accuracy (every state right): {st['exact_match']:.3f}.",
        "",
        "![error CDF](figures/error_cdf.png)",
        "",
        "![confusion matrices](figures/confusion.png)",
        "",
        "Data: Rodrigues et al. (2021), \"Data Collected with Package Delivery Quadcopter "
        "Drone\", Carnegie Mellon University, DOI 10.1184/R1/12683453, CC BY 4.0.",
        "",
    ]
    return "\n".join(lines)


def console_table(results: Mapping[str, Any]) -> str:
    hs = list(results["trajectory"]["model"]["all"]["3d"])
    width = 20
    out = [f"\nTest: {results['windows']} windows, {results['flights']} flights; mean 3-D error "
           "(m), all windows [airborne only]",
           f"{'predictor':<{width}}" + "".join(f"{'t+' + h:>18}" for h in hs)]
    for name, tm in results["trajectory"].items():
        out.append(f"{NAMES.get(name, name):<{width}}" + "".join(
            f"{tm['all']['3d'][h]['mean']:>9.3f} [{tm['airborne']['3d'][h]['mean']:6.3f}]"
            for h in hs))
    st = results["states"]
    out.append("\nState identification: " + ", ".join(
        f"{s} F1 {st['per_class'][s]['f1']:.3f}" for s in STATES))
    out.append(f"macro F1 {st['macro']['f1']:.3f}, micro F1 {st['micro']['f1']:.3f}, "
               f"exact match {st['exact_match']:.3f}")
    return "\n".join(out)
