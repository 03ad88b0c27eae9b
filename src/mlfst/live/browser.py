"""A real browser on the page: Debian's Chromium, driven by Playwright (tests, screenshots and
the load benchmark). Playwright's own browser download is never used: `chromium()` finds the
system's (`MLFST_CHROMIUM`, else `chromium` or `chromium-browser` on PATH)."""

from __future__ import annotations

import contextlib
import os
import shutil
from collections.abc import Iterator
from typing import Any

NAMES = ("chromium", "chromium-browser", "google-chrome")


def chromium() -> str | None:
    """The Chromium executable, or None."""
    named = os.environ.get("MLFST_CHROMIUM")
    if named:
        return named if os.path.exists(named) else shutil.which(named)
    for name in NAMES:
        found = shutil.which(name)
        if found:
            return found
    return None


@contextlib.contextmanager
def browser(headless: bool = True) -> Iterator[Any]:
    """A Playwright Browser on the system's Chromium (RuntimeError when there is none)."""
    exe = chromium()
    if exe is None:
        raise RuntimeError("no Chromium found: apt-get install chromium (or set MLFST_CHROMIUM)")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError as exc:
        raise RuntimeError("the browser tools need Playwright: pip install -e '.[dev]'") from exc
    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=exe, headless=headless,
                               args=["--no-sandbox", "--disable-gpu",
                                     "--disable-dev-shm-usage"])
        try:
            yield b
        finally:
            b.close()
