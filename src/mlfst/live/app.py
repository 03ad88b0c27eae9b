"""`mlfst live`: the monitor's fleet on a web page, in the monitor's own process.

A Starlette application served by uvicorn. `/` is the page (static/index.html with the vendored
Leaflet and uPlot, every file from the package: nothing from the internet); `/events` is a
server-sent event stream (sse-starlette): on connect a `snapshot` event with the whole fleet,
then a `delta` event every `tick_s` (0.2 s) with the drones changed since the last, the same
message for every page (`Broadcast`), plus the new rows of the drone that page follows
(`?follow=ID`). A page too slow to take its events is sent a snapshot again rather than a
growing queue. `/api/fleet` is the snapshot as plain JSON.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import socket
import sys
import threading
import time
from collections.abc import AsyncIterator, Sequence
from pathlib import Path
from typing import Any

import orjson
import uvicorn
from sse_starlette import EventSourceResponse
from starlette.applications import Starlette
from starlette.requests import Request
from starlette.responses import FileResponse, JSONResponse, Response
from starlette.routing import Mount, Route
from starlette.staticfiles import StaticFiles

from mlfst.choice import choose_model
from mlfst.live.feed import LiveFeed
from mlfst.live.fleet import LiveFleet
from mlfst.monitor.stream import Source, open_monitor

STATIC = Path(__file__).parent / "static"
QUEUE = 25          # delta events a page may fall behind before it is sent a snapshot again
KEEPALIVE_S = 1.0   # a delta at least this often, so that the ages on the page stay true


def _json(obj: Any) -> str:
    return orjson.dumps(obj, option=orjson.OPT_SERIALIZE_NUMPY).decode()


class Client:
    """One connected page: its queue of delta events and the drone it follows."""

    def __init__(self, follow: str | None) -> None:
        self.follow = follow
        self.queue: asyncio.Queue[str | None] = asyncio.Queue(maxsize=QUEUE + 1)
        self.behind = False
        self.after = -math.inf   # the followed drone's last row time sent

    def put(self, data: str) -> None:
        if self.behind:
            return
        try:
            if self.queue.qsize() >= QUEUE:
                raise asyncio.QueueFull
            self.queue.put_nowait(data)
        except asyncio.QueueFull:
            self.behind = True    # next: a snapshot, not the events it missed
            while not self.queue.empty():
                self.queue.get_nowait()
            self.queue.put_nowait("")


class Broadcast:
    """The fleet's changes, taken every `tick_s`, to every page."""

    def __init__(self, fleet: LiveFleet, tick_s: float) -> None:
        self.fleet, self.tick_s = fleet, tick_s
        self.clients: set[Client] = set()
        self.sent = 0
        self.loop: asyncio.AbstractEventLoop | None = None

    def close(self) -> None:
        """End every page's stream (from any thread), before the server stops."""
        if self.loop is not None:
            for c in list(self.clients):
                self.loop.call_soon_threadsafe(c.queue.put_nowait, None)

    async def run(self) -> None:
        loop = self.loop = asyncio.get_running_loop()
        version, last = -1, 0.0
        while True:
            await asyncio.sleep(self.tick_s)
            now = loop.time()
            if not self.clients or (self.fleet.version == version
                                    and now - last < KEEPALIVE_S):
                continue   # (a page that connects gets a snapshot; changes() then catches up)
            version, last = self.fleet.version, now
            data = _json(await asyncio.to_thread(self.fleet.changes))
            self.sent += 1
            for c in list(self.clients):
                c.put(data)

    async def events(self, client: Client) -> AsyncIterator[dict[str, str]]:
        self.clients.add(client)
        try:
            snapshot = True
            while True:
                if snapshot:
                    client.behind = False
                    snap = await asyncio.to_thread(self.fleet.snapshot, client.follow)
                    _advance(client, snap["follow"])
                    yield {"event": "snapshot", "data": _json(snap)}
                data = await client.queue.get()
                if data is None:
                    return
                snapshot = client.behind or not data
                if snapshot:
                    continue
                follow = None
                if client.follow:
                    follow = self.fleet.follow_rows(client.follow, client.after)
                    _advance(client, follow)
                yield {"event": "delta",
                       "data": '{"fleet":' + data + ',"follow":' + _json(follow) + "}"}
        finally:
            self.clients.discard(client)


def _advance(client: Client, follow: dict[str, Any] | None) -> None:
    if follow and follow["rows"]:
        client.after = follow["rows"][-1][0]


def create_app(fleet: LiveFleet, feed: LiveFeed | None = None, tick_s: float = 0.2,
               ) -> Starlette:
    """The page, its static files, the event stream and the JSON snapshot; the sources start
    with the server (and stop with it)."""
    broadcast = Broadcast(fleet, tick_s)

    @contextlib.asynccontextmanager
    async def lifespan(app: Starlette) -> AsyncIterator[None]:
        task = asyncio.create_task(broadcast.run())
        if feed is not None:
            feed.start()
        try:
            yield
        finally:
            if feed is not None:
                feed.close()
            task.cancel()

    async def index(request: Request) -> Response:
        return FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-cache"})

    async def events(request: Request) -> Response:
        client = Client(request.query_params.get("follow") or None)
        return EventSourceResponse(broadcast.events(client), ping=15)

    async def snapshot(request: Request) -> Response:
        follow = request.query_params.get("follow") or None
        return Response(_json(await asyncio.to_thread(fleet.snapshot, follow)),
                        media_type="application/json")

    async def health(request: Request) -> Response:
        return JSONResponse({"pages": len(broadcast.clients), "ticks": broadcast.sent})

    app = Starlette(routes=[
        Route("/", index), Route("/events", events), Route("/api/fleet", snapshot),
        Route("/api/health", health),
        Mount("/static", StaticFiles(directory=STATIC), name="static"),
    ], lifespan=lifespan)
    app.state.broadcast, app.state.feed = broadcast, feed
    return app


def bind(host: str, port: int) -> socket.socket:
    """A listening socket on host:port (port 0: a free one), before the server takes it, so
    that the address printed is the one served and nothing races for the port."""
    info = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)[0]
    sock = socket.socket(info[0], socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind(info[4])
    sock.listen(128)
    return sock


def url_of(sock: socket.socket) -> str:
    host, port = sock.getsockname()[:2]
    host = f"[{host}]" if ":" in host else host
    return f"http://{host}:{port}/"


def server(app: Starlette) -> uvicorn.Server:
    return uvicorn.Server(uvicorn.Config(app, log_level="warning", lifespan="on",
                                         timeout_graceful_shutdown=2))


class Background:
    """The server in a thread of this process (tests, benchmarks, screenshots)."""

    def __init__(self, app: Starlette, host: str = "127.0.0.1", port: int = 0) -> None:
        self.app = app
        self.sock = bind(host, port)
        self.url = url_of(self.sock)
        self.server = server(app)
        self.thread = threading.Thread(target=self.server.run, kwargs={"sockets": [self.sock]},
                                       name="live server", daemon=True)

    def __enter__(self) -> Background:
        self.thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.app.state.broadcast.close()
        time.sleep(0.3)
        self.server.should_exit = True
        self.thread.join(10)
        self.sock.close()
        feed = self.app.state.feed
        if feed is not None:
            feed.close()
            feed.join(10)


def build(sources: Sequence[str], model: str | None = None, backend: str = "auto",
          speed: float | None = None, alert_m: float | None = None, id_column: str = "drone",
          threads: int | None = 1, bf16: bool = False, level: float | None = None,
          alert: bool = False, gamma: float | None = None, ground_alt: float | None = None,
          stale_s: float = 2.0, echo: Any = sys.stderr) -> tuple[LiveFleet, LiveFeed]:
    """The monitor `mlfst monitor` would run, over every source, feeding a fleet."""
    if list(sources).count("-") > 1:
        raise ValueError("stdin (-) can be a source once")
    srcs = [Source.of(s, speed) for s in sources]
    model = choose_model(model, {k: v for src in srcs for k, v in src.missing().items()})
    monitor = open_monitor(model, backend, alert_m, threads, bf16, level, alert, gamma,
                           ground_alt, tool="live")
    for src in srcs:
        src.prepare(monitor, "live")
    fleet = LiveFleet(monitor.format.in_s, monitor.hz, monitor.level, stale_s,
                      options={"alert": alert, "alert_m": alert_m,
                               "regions": monitor.has_regions,
                               "model": monitor.model.source})
    return fleet, LiveFeed(monitor, fleet, srcs, id_column, echo)


def live_main(sources: Sequence[str], model: str | None = None, backend: str = "auto",
              speed: float | None = None, alert_m: float | None = None,
              id_column: str = "drone", threads: int | None = 1, bf16: bool = False,
              level: float | None = None, alert: bool = False, gamma: float | None = None,
              ground_alt: float | None = None, host: str = "127.0.0.1", port: int = 8050,
              stale_s: float = 2.0) -> int:
    """`mlfst live SOURCE...`: serve the page until interrupted."""
    try:
        fleet, feed = build(sources, model, backend, speed, alert_m, id_column, threads, bf16,
                            level, alert, gamma, ground_alt, stale_s)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    try:
        sock = bind(host, port)
    except OSError as exc:
        print(f"error: cannot serve on {host}:{port}: {exc}", file=sys.stderr)
        return 2
    print(f"live: {len(feed.sources)} source(s) on {url_of(sock)} (Ctrl-C to stop)",
          file=sys.stderr, flush=True)
    with contextlib.suppress(KeyboardInterrupt):   # uvicorn raises it again once it is down
        server(create_app(fleet, feed)).run(sockets=[sock])
    feed.close()
    c = fleet.counts
    print(f"live: {c['rows']} row(s) from {len(fleet.row_wall)} drone(s), {c['records']} "
          f"step(s), {c['bad']} bad row(s) skipped, {c['alerts']} alert(s)", file=sys.stderr)
    return 0
