"""Matplotlib for the reports: the headless backend, and figures written atomically as PNG."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from mlfst import atomic


def save_figure(fig: plt.Figure, path: Path) -> Path:
    atomic.write_with(path, lambda p: fig.savefig(p, format="png", dpi=110, bbox_inches="tight"))
    plt.close(fig)
    return path
