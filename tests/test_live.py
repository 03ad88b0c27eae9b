"""`mlfst live`: the monitor's records kept for the page, the server, and the page itself in a
real browser (Debian's Chromium under Playwright) over two replayed synthetic flights."""

from __future__ import annotations

import dataclasses
import io
import json
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path
from typing import Any

import pandas as pd
import pymap3d
import pytest
import torch

from mlfst import STATES
from mlfst.cli import main
from mlfst.live.app import Background, build, create_app
from mlfst.live.browser import chromium
from mlfst.live.feed import SharedMonitor
from mlfst.live.fleet import LiveFleet
from mlfst.monitor.backends import load_predictor
from mlfst.monitor.fleet import Monitor
from mlfst.monitor.stream import StreamRun
from test_monitor import flight_csv
from test_monitor_replay import jumped

REPO = Path(__file__).resolve().parents[1]



def flights(root: Path) -> tuple[Path, Path]:
    """Drone `a`, a whole flight (about 90 s) with one bad row in it, and drone `b`, made to
    leave its region (pushed east at 55 m/s from 30 s on) and cut at 50 s (its rows stop)."""
    a = flight_csv(root / "a.csv", seed=11)
    lines = a.read_text().splitlines()
    fields = lines[50].split(",")
    lines.insert(51, ",".join([fields[0], "abc", *fields[2:]]))
    a.write_text("\n".join(lines) + "\n")
    drifted = jumped(flight_csv(root / "b0.csv", seed=12), at_s=30.0, east_m=200.0)
    df = pd.read_csv(drifted)
    b = root / "b.csv"
    df[df["time"] <= 50.0].to_csv(b, index=False)
    return a, b


def get(url: str) -> tuple[int, bytes, str]:
    with urllib.request.urlopen(url, timeout=10) as r:
        return r.status, r.read(), r.headers.get("content-type", "")


# The fleet as the page gets it, from the monitor's records


def test_fleet_keeps_what_the_records_say(ckpt: Path, tmp_path: Path):
    path = jumped(flight_csv(tmp_path / "1.csv", seed=5), at_s=45.0, east_m=200.0)
    monitor = Monitor(load_predictor(str(ckpt), threads=1), alert=True)
    fleet = LiveFleet([1, 2, 3], 10.0, 0.9, track_s=5.0, history_s=20.0)
    fleet.add_source("s")
    # the source's path of `mlfst live`: StreamRun on the shared monitor, the JSON lines kept
    # here to compare with
    out = io.StringIO()
    run = StreamRun(SharedMonitor(monitor, threading.Lock(), fleet, "s"), out, io.StringIO(),
                    "s", "d")
    lines = path.read_text().splitlines()
    for i in range(0, len(lines), 7):
        run.feed(lines[i:i + 7])
    records = [json.loads(line) for line in out.getvalue().splitlines()]
    snap = fleet.snapshot(follow="d")
    (d,) = snap["drones"]
    last = records[-1]
    assert list(snap["origin"]) == pytest.approx([records[0][c] for c in ("lat", "lon", "alt")],
                                                 abs=1e-8)
    for key in ("t", "lat", "lon", "alt"):
        assert d[key] == last[key]
    e, n, _ = pymap3d.geodetic2enu(last["lat"], last["lon"], last["alt"], *snap["origin"])
    assert d["e"] == pytest.approx(e, abs=0.01) and d["n"] == pytest.approx(n, abs=0.01)
    assert d["state"] == max(last["states"], key=last["states"].get)
    assert d["probs"] == [last["states"][s] for s in STATES]
    assert [p[2] for p in d["pred"]] == [p["radius_m"] for p in last["pred"]]
    assert [p[3:5] for p in d["pred"]] == [[p["lat"], p["lon"]] for p in last["pred"]]
    assert d["errors"] == list(last["error_m"].values())
    assert len(d["track"]) == 50 and d["track"][-1][0] == last["t"]       # 5 s at 10 Hz
    rows = snap["follow"]["rows"]
    assert len(rows) == 200 and rows[-1][0] == last["t"]                   # 20 s
    alerts = [r for r in records if "alert" in r]
    assert alerts and d["alerts"] == len(alerts)
    assert d["alert"]["message"] == alerts[-1]["alert"]["message"]
    # the radius `given` beside each error is the one that the alert compares it with
    # (each side is rounded to the millimetre, the page's from its float32 ring: at a
    # rounding boundary the two can be one millimetre apart)
    given = {(p["t"], p["in_s"]): p["radius_m"] for r in records for p in r["pred"]}
    for r, row in zip(records[-200:], rows, strict=True):
        assert row[0] == r["t"]
        assert row[9:12] == pytest.approx([given.get((r["t"], h)) for h in (1, 2, 3)],
                                          abs=1e-3 + 1e-9)
    assert fleet.changes()["drones"][0]["track"][-1][0] == last["t"]
    assert fleet.changes()["drones"] == []     # nothing new since


def test_server_gives_the_page_its_files_a_snapshot_and_events(ckpt: Path, tmp_path: Path):
    a, b = flights(tmp_path)
    broken = tmp_path / "broken.csv"   # a source that fails leaves the others running
    broken.write_text("time,wind_speed\n0.0,1.0\n")
    fleet, feed = build([str(a), str(broken), str(b)], str(ckpt), speed=0.0, echo=None)
    with Background(create_app(fleet, feed)) as srv:
        deadline = time.time() + 60
        while time.time() < deadline and not all(s["done"] for s in fleet.sources.values()):
            time.sleep(0.1)
        status, body, kind = get(srv.url)
        assert status == 200 and "text/html" in kind
        page = body.decode()
        refs = re.findall(r'(?:src|href)="([^"]+)"', page)
        assert refs and not [r for r in refs if "//" in r]   # nothing from elsewhere
        for ref in refs:
            if not ref.startswith("data:"):
                assert get(srv.url + ref)[0] == 200, ref
        snap = json.loads(get(srv.url + "api/fleet")[1])
        assert {d["id"] for d in snap["drones"]} == {"a", "b"}
        assert snap["counts"]["bad"] == 1
        (failed,) = [x for x in snap["sources"] if x["error"]]
        assert failed["name"] == str(broken) and "header lacks column(s)" in failed["error"]
        assert any(m["kind"] == "error" and str(broken) in m["text"] for m in snap["messages"])
        assert any("'abc' is not a finite number" in m["text"] for m in snap["messages"])
        with urllib.request.urlopen(srv.url + "events?follow=a", timeout=10) as r:
            head = [r.readline().decode().strip() for _ in range(2)]
        assert head[0] == "event: snapshot"
        first = json.loads(head[1].removeprefix("data: "))
        assert first["follow"]["id"] == "a" and len(first["follow"]["rows"]) > 100


def test_each_source_thread_runs_the_network_at_the_monitors_thread_count(ckpt: Path,
                                                                          tmp_path: Path):
    a, _ = flights(tmp_path)
    fleet, feed = build([str(a)], str(ckpt), speed=0.0, threads=1, echo=None)
    model, seen = feed.monitor.model, []

    def entered() -> None:
        model.enter_thread()
        seen.append((threading.current_thread().name, torch.get_num_threads()))

    feed.monitor.model = dataclasses.replace(model, enter_thread=entered)
    feed.start()
    feed.join(60)
    assert seen == [(f"live {a}", 1)]
    assert fleet.sources[str(a)]["done"]


def test_cli_live_refuses_a_missing_source(ckpt: Path, tmp_path: Path, capsys):
    assert main(["live", str(tmp_path / "none.csv"), "--model", str(ckpt)]) == 2
    assert "file not found" in capsys.readouterr().err


# The page in a real browser


@pytest.fixture(scope="module")
def browser_ready() -> None:
    missing = None
    if chromium() is None:
        missing = "no Chromium (apt-get install chromium)"
    else:
        try:
            import playwright.sync_api  # noqa: F401
        except ImportError:
            missing = "no Playwright (pip install -e '.[dev]')"
    if missing:
        if os.environ.get("CI"):
            pytest.fail(f"CI runs the browser tests: {missing}")
        pytest.skip(missing)


class LiveProcess:
    """`mlfst live` as a user starts it: its own process, its address read from stderr."""

    def __init__(self, args: list[str]) -> None:
        self.proc = subprocess.Popen([sys.executable, "-m", "mlfst.cli", "live", *args],
                                     stderr=subprocess.PIPE, stdout=subprocess.DEVNULL,
                                     text=True, cwd=REPO)
        self.err: list[str] = []
        self.url: str | None = None
        self._found = threading.Event()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stderr is not None
        for line in self.proc.stderr:
            self.err.append(line)
            m = re.search(r"on (http://\S+/)", line)
            if m:
                self.url = m.group(1)
                self._found.set()
        self._found.set()

    def wait_url(self, timeout: float = 120) -> str:
        self._found.wait(timeout)
        assert self.url, "".join(self.err)
        return self.url

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            return self.proc.wait(20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return -9


def rows(page: Any) -> dict[str, dict[str, str]]:
    return page.evaluate("() => Object.fromEntries([...document.querySelectorAll("
                         "'#fleet tbody tr')].map(r => [r.dataset.drone, {...r.dataset, "
                         "text: r.innerText}]))")


@pytest.mark.browser
@pytest.mark.slow   # a real Chromium over a live server: about 19 s in the fast tier
def test_the_page_shows_the_fleet_predictions_alerts_and_stale_drones(browser_ready, ckpt: Path,
                                                                      tmp_path: Path):
    from mlfst.live.browser import browser

    a, b = flights(tmp_path)
    with browser() as chrome:
        # what `mlfst live A B --speed 8 --alert --level 0.99 --stale-s 1` serves (the command
        # itself: test_cli_live_serves_until_interrupted), in this process
        fleet, feed = build([str(a), str(b)], str(ckpt), speed=8.0, level=0.99, alert=True,
                            stale_s=1.0, echo=None)
        with Background(create_app(fleet, feed)) as srv:
            url = srv.url
            page = chrome.new_page(viewport={"width": 1300, "height": 800})
            asked: list[str] = []
            page.on("request", lambda r: asked.append(r.url))
            errors: list[str] = []
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(url)
            started = time.monotonic()
            # both drones listed with their state names, their predicted points and regions
            page.wait_for_function("() => [...document.querySelectorAll('#fleet tbody tr')]"
                                   ".filter(r => r.dataset.pred === '3').length === 2",
                                   timeout=20000)
            listed = rows(page)
            assert set(listed) == {"a", "b"}
            for r in listed.values():
                assert r["state"] in STATES and r["state"] in r["text"]
                assert r["pred"] == "3" and r["regions"] == "3"
            # b leaves its region: an alert, on the list and in the banner, from after 30 s
            page.wait_for_function(
                "() => { const d = mlfstLive.drones.get('b'); return d && d.rec.alert && "
                "d.rec.alert.t >= 30 && document.querySelector('tr[data-drone=\"b\"]')"
                ".dataset.alert === '1'; }", timeout=20000)
            banner = page.locator("#alerts div[data-drone='b']")
            assert banner.is_visible() and "outside the 99 % region" in banner.inner_text()
            # the bad row in a's file is counted, and a goes on
            page.wait_for_function("() => document.getElementById('bad-count').textContent"
                                   " === '1'", timeout=5000)
            # b's rows stop: b is marked stale, a is not
            page.wait_for_selector("tr[data-drone='b'][data-stale='1']", timeout=20000)
            now = rows(page)
            assert now["a"]["stale"] == "0" and "stale" in now["b"]["text"]
            t_a = float(now["a"]["t"])
            # a page opened late draws the whole fleet in its first frame, b too, whose rows
            # have stopped: it came as the connect's snapshot, not drone by drone from new rows
            late = chrome.new_page(viewport={"width": 1300, "height": 800})
            late.goto(url)
            late.wait_for_function("() => mlfstLive.firstFleet !== undefined", timeout=5000)
            assert late.evaluate("() => mlfstLive.firstFleet") == ["a", "b"]
            late.wait_for_selector("tr[data-drone='b'][data-stale='1']", timeout=5000)
            assert set(rows(late)) == {"a", "b"}
            # a keeps moving on the first page; following it gives its charts
            page.click("tr[data-drone='a']")
            page.wait_for_function("() => +document.getElementById('timeline').dataset.points"
                                   " > 50 && +document.getElementById('errors').dataset.points"
                                   " > 10", timeout=10000)
            assert page.is_visible("#follow") and "following a" in page.inner_text("#follow")
            assert float(rows(page)["a"]["t"]) > t_a
            # at most a few draws a second, whatever the row rate
            frames = page.evaluate("() => mlfstLive.frames")
            assert frames <= 5 * (time.monotonic() - started) + 2
            assert not errors
            assert all(u.startswith(url) or u.startswith("data:") for u in asked), asked


@pytest.mark.slow   # a process of its own: torch and MLflow imported again
def test_cli_live_serves_until_interrupted(ckpt: Path, tmp_path: Path):
    a, b = flights(tmp_path)
    live = LiveProcess([str(a), str(b), "--model", str(ckpt), "--speed", "0", "--port", "0"])
    try:
        url = live.wait_url()
        assert url.startswith("http://127.0.0.1:")   # loopback unless --host says otherwise
        deadline = time.time() + 60
        while time.time() < deadline:
            snap = json.loads(get(url + "api/fleet")[1])
            if all(s["done"] for s in snap["sources"]):
                break
            time.sleep(0.2)
        assert {d["id"] for d in snap["drones"]} == {"a", "b"}
    finally:
        rc = live.stop()
    err = "".join(live.err)
    assert rc == 0, err
    assert "line 52: column 'wind_speed': 'abc' is not a finite number; skipped" in err
    assert re.search(r"live: \d+ row\(s\) from 2 drone\(s\), \d+ step\(s\), 1 bad row", err)


def test_a_free_port_is_bound_before_it_is_printed():
    from mlfst.live.app import bind, url_of

    sock = bind("127.0.0.1", 0)
    try:
        port = sock.getsockname()[1]
        assert url_of(sock) == f"http://127.0.0.1:{port}/"
        with socket.create_connection(("127.0.0.1", port), timeout=2):
            pass   # listening already: a page may connect before the server starts
    finally:
        sock.close()
