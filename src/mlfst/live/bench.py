"""`make bench-live`: `mlfst live` under a fleet's load, measured in the browser.

1. **Row to screen.** `mlfst live -` in its own process, as a user starts it, fed on stdin by
   this process: every drone's row of each 10 Hz step written at its time (200 drones, one
   minute by default; the rows of `bench_monitor.telemetry`, each drone on its own circle).
   A page in Debian's Chromium opened with `?lag0=T0` (any value turns the page's notes on):
   after each draw, once Leaflet has redrawn, the page notes the flight time of every drone
   whose record changed and the wall-clock time. The lag of each is taken from when its row
   was due (T0, the wall-clock time of flight time 0, plus its time: the producer's own delay
   counts) and from when it was written to the pipe; p50 / p95 / max of both; the server
   process's CPU (user + system over the run) and memory (RSS each second); how late the
   producer was.
2. **The monitor's throughput with the page attached.** In this process, the same rows as
   fast as they go through the monitor's `StreamRun`, its JSON lines dropped (as
   `make bench-monitor` measures), against the same with the lines going into the page's
   `LiveFleet` while its server runs with a page connected; alternated, best of each.

Results go to reports/bench_live.json and are printed.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import threading
import time
import urllib.request
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mlfst import atomic
from mlfst.bench_monitor import HEADER, Discard, telemetry
from mlfst.live.app import Background, create_app
from mlfst.live.browser import browser
from mlfst.live.feed import Dropped, FleetMessages, SharedMonitor
from mlfst.live.fleet import LiveFleet
from mlfst.monitor.backends import load_predictor
from mlfst.monitor.fleet import Monitor
from mlfst.monitor.stream import StreamRun
from mlfst.paths import resolve

PAGE_S = 3.0   # the page is open this long before the first row


def _cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _rss_mib(pid: int) -> float:
    m = re.search(r"VmRSS:\s+(\d+) kB", Path(f"/proc/{pid}/status").read_text())
    return int(m.group(1)) / 1024 if m else float("nan")


def _pct(x: Sequence[float], q: float) -> float:
    return round(float(np.percentile(x, q)), 1) if len(x) else float("nan")


def row_to_screen(model: str, ticks: list[list[str]], hz: float) -> dict[str, Any]:
    """Part 1 (see the module docstring)."""
    proc = subprocess.Popen([sys.executable, "-m", "mlfst.cli", "live", "-", "--model", model,
                             "--port", "0", "--alert"], stdin=subprocess.PIPE,
                            stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True)
    assert proc.stdin is not None and proc.stderr is not None
    url = None
    for line in proc.stderr:
        m = re.search(r"on (http://\S+/)", line)
        if m:
            url = m.group(1)
            break
    if url is None:
        raise RuntimeError(f"mlfst live did not start (exit {proc.wait()})")
    threading.Thread(target=proc.stderr.read, daemon=True).start()
    rss: list[float] = []
    late: list[float] = []
    written: dict[int, float] = {}
    try:
        with browser() as chrome:
            page = chrome.new_page(viewport={"width": 1400, "height": 860})
            t0 = time.time() + PAGE_S + 2.0
            page.goto(f"{url}?lag0={t0 * 1000:.0f}")
            page.wait_for_function("() => mlfstLive.cfg !== null", timeout=30000)
            while time.time() < t0 - 0.5:
                time.sleep(0.05)
            rss0, cpu0 = _rss_mib(proc.pid), _cpu_s(proc.pid)
            proc.stdin.write(",".join(HEADER) + "\n")
            for j, lines in enumerate(ticks):
                due = t0 + j / hz
                wait = due - time.time()
                if wait > 0:
                    time.sleep(wait)
                late.append(time.time() - due)
                proc.stdin.write("\n".join(lines) + "\n")
                proc.stdin.flush()
                written[j] = time.time()
                if j % round(hz) == 0:
                    rss.append(_rss_mib(proc.pid))
            time.sleep(2.0)   # the last rows drawn
            cpu = _cpu_s(proc.pid) - cpu0
            wall = time.time() - t0
            notes = page.evaluate("() => mlfstLive.lag")
            frames = page.evaluate("() => mlfstLive.frames")
            listed = page.evaluate("() => document.querySelectorAll('#fleet tbody tr').length")
    finally:
        proc.stdin.close()
        proc.terminate()
        proc.wait(30)
    n = len(ticks[0])
    lag = [w - 1e3 * (t0 + t) for t, w in notes]
    steps = [round(t * hz) for t, _ in notes]
    since = [w - 1e3 * written[j] for (_, w), j in zip(notes, steps, strict=True)
             if j in written]
    return {"drones": n, "hz": hz, "seconds": round(len(ticks) / hz, 1), "listed": listed,
            "lag_samples": len(lag), "lag_p50_ms": _pct(lag, 50), "lag_p95_ms": _pct(lag, 95),
            "lag_max_ms": round(max(lag), 1) if lag else None,
            "lag_from_write_p50_ms": _pct(since, 50), "lag_from_write_p95_ms": _pct(since, 95),
            "page_frames_per_s": round(frames / wall, 2),
            "server_cpu_pct_of_a_core": round(100 * cpu / wall, 1),
            "server_rss_mib": {"start": round(rss0), "max": round(max(rss)),
                               "end": round(rss[-1])},
            "producer_late_p95_ms": _pct(np.array(late) * 1e3, 95)}


def _read_events(url: str, stop: threading.Event) -> None:
    """An event-stream client that reads and drops (the server's side of a page)."""
    with urllib.request.urlopen(url + "events", timeout=30) as r:
        while not stop.is_set() and r.readline():
            pass


def throughput(model: str, ticks: list[list[str]], rounds: int = 3) -> dict[str, Any]:
    """Part 2: windows/s of the monitor's stream path: its lines dropped; into the page's fleet
    with its server streaming events to a reader; the same with a page in Chromium."""
    predictor = load_predictor(model, threads=1)
    n = len(ticks[0])

    def once(mode: str) -> float:
        monitor = Monitor(predictor, alert=True)
        fleet = LiveFleet(monitor.format.in_s, monitor.hz, 0.9)
        if mode == "plain":
            run = StreamRun(monitor, Discard(), Discard(), "bench")
        else:
            fleet.add_source("bench")
            run = StreamRun(SharedMonitor(monitor, threading.Lock(), fleet, "bench"),  # type: ignore[arg-type]
                            Dropped(), FleetMessages(fleet, "bench"), "bench")
        run.feed([",".join(HEADER)])
        warm = predictor.meta.ws + 5
        for lines in ticks[:warm]:
            run.feed(lines)

        def timed() -> float:
            start = time.perf_counter()
            for lines in ticks[warm:]:
                run.feed(lines)
            return (len(ticks) - warm) * n / (time.perf_counter() - start)

        if mode == "plain":
            return timed()
        with Background(create_app(fleet)) as srv:
            if mode == "events":
                stop = threading.Event()
                th = threading.Thread(target=_read_events, args=(srv.url, stop), daemon=True)
                th.start()
                time.sleep(1.0)
                try:
                    return timed()
                finally:
                    stop.set()
            with browser() as chrome:
                page = chrome.new_page(viewport={"width": 1400, "height": 860})
                page.goto(srv.url)
                page.wait_for_function("() => mlfstLive.drones.size > 0", timeout=30000)
                return timed()

    out: dict[str, list[float]] = {"plain": [], "events": [], "browser": []}
    for _ in range(rounds):
        for mode in out:
            out[mode].append(once(mode))
    best = {m: max(v) for m, v in out.items()}
    return {"drones": n, "steps": len(ticks), "rounds": rounds,
            **{f"windows_per_s_{m}": [round(x) for x in v] for m, v in out.items()},
            "ratio_events": round(best["events"] / best["plain"], 3),
            "ratio_browser": round(best["browser"] / best["plain"], 3)}


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.partition("\n\n")[0])
    ap.add_argument("--model", default=None, help="a checkpoint (default models/model.ckpt)")
    ap.add_argument("--drones", type=int, default=200)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--hz", type=float, default=10.0)
    ap.add_argument("--throughput-steps", type=int, default=200)
    ap.add_argument("--skip", choices=("lag", "throughput"), action="append", default=[])
    ap.add_argument("--out", default=str(resolve("reports/bench_live.json")))
    args = ap.parse_args(argv)
    model = args.model or str(resolve("models/model.ckpt"))
    if not Path(model).exists():
        print(f"error: no model {model}: run `make repro` or give --model", file=sys.stderr)
        return 2
    result: dict[str, Any] = {"model": model, "cpus": os.cpu_count(),
                              "load_avg_start": [round(x, 2) for x in os.getloadavg()]}
    steps = max(round(args.seconds * args.hz), args.throughput_steps)
    print(f"bench-live: generating {args.drones} drones x {steps} steps", file=sys.stderr)
    ticks = telemetry(args.drones, steps)
    if "lag" not in args.skip:
        result["row_to_screen"] = row_to_screen(model, ticks[:round(args.seconds * args.hz)],
                                                args.hz)
        print(json.dumps(result["row_to_screen"]), file=sys.stderr)
    if "throughput" not in args.skip:
        result["throughput"] = throughput(model, ticks[:args.throughput_steps])
    result["load_avg_end"] = [round(x, 2) for x in os.getloadavg()]
    atomic.write_json(Path(args.out), result)
    print(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
