"""The monitor's sources feeding one `Monitor`, and its records feeding the page: `LiveFeed`.

Each source (a flight file replayed at --speed, `-` for stdin rows with a drone column:
`monitor.stream.Source`) runs in its own thread through the monitor's own `StreamRun`, with its
own CSV header, line numbers and `Pacer`, exactly as `mlfst monitor` runs it. What differs is
where the records go: into the `LiveFleet` (and nowhere else), the bad rows and warnings onto
the page as well as stderr. The sources share one `Monitor` (one model, one fleet) through
`SharedMonitor`, which pushes under a lock and hands each push's records to the fleet.
"""

from __future__ import annotations

import io
import re
import sys
import threading
from collections.abc import Sequence
from typing import Any

from mlfst.data.schema import DataError
from mlfst.live.fleet import LiveFleet
from mlfst.monitor.fleet import Monitor
from mlfst.monitor.records import Steps
from mlfst.monitor.rows import RowBatch
from mlfst.monitor.stream import Pacer, Source, StreamRun

_SKIPPED = re.compile(r"; skipped$")


class SharedMonitor:
    """One source's handle on the fleet's `Monitor`, as `StreamRun` uses it: pushes under the
    fleet's lock, and the warnings of this source's pushes kept apart from the others'."""

    def __init__(self, monitor: Monitor, lock: threading.Lock, fleet: LiveFleet,
                 source: str) -> None:
        self._monitor, self._lock, self._fleet, self._source = monitor, lock, fleet, source
        self.warnings: list[tuple[int, str]] = []
        self.format = monitor.format

    @property
    def drones(self) -> dict[str, int]:
        return self._monitor.drones

    def push_lines(self, rows: RowBatch) -> tuple[bytes, Steps, list[tuple[int, str]]]:
        m = self._monitor
        with self._lock:
            known = len(m.names)
            out = m.push_lines(rows)
            self.warnings += m.warnings
            m.warnings.clear()
            # the first fix of a drone new in this push: its height is measured from there
            first = {m.names[s]: float(m.buffers.origin[s, 2])
                     for s in range(known, len(m.names))}
            names = m.names
            text, steps, _ = out
            drones = [names[s] for s in steps.slots.tolist()]
        self._fleet.rows_arrived(self._source, rows.drones, len(rows), first)
        self._fleet.ingest(self._source, steps, drones, text, self.format.alerting(steps))
        return out


class Dropped(io.TextIOBase):
    """A source's `out`: its records went into the fleet as arrays (`SharedMonitor`), the JSON
    lines go nowhere."""

    def write(self, s: str) -> int:
        return len(s)


class FleetMessages(io.TextIOBase):
    """A source's `err`: each message on stderr, as the monitor prints it, and on the page (a
    bad row counted as one)."""

    def __init__(self, fleet: LiveFleet, source: str, echo: Any = None) -> None:
        self.fleet, self.source, self.echo = fleet, source, echo
        self._rest = ""

    def write(self, s: str) -> int:
        if self.echo is not None:
            self.echo.write(s)
            self.echo.flush()
        *lines, self._rest = (self._rest + s).split("\n")
        for line in lines:
            if line.strip():
                bad = bool(_SKIPPED.search(line))
                self.fleet.note(self.source, line, "bad" if bad else "warning", int(bad))
        return len(s)


class LiveFeed:
    """Every source through the one monitor into the fleet, each in its own thread."""

    def __init__(self, monitor: Monitor, fleet: LiveFleet, sources: Sequence[Source],
                 id_column: str = "drone", echo: Any = sys.stderr) -> None:
        names = [s.name for s in sources]
        twice = sorted({n for n in names if names.count(n) > 1})
        if twice:
            raise DataError(twice[0], "named twice as a source")
        self.monitor, self.fleet, self.id_column, self.echo = monitor, fleet, id_column, echo
        self.sources = list(_unique_ids(sources))
        self.lock = threading.Lock()
        self.stop = threading.Event()
        self.threads: list[threading.Thread] = []
        for s in self.sources:
            fleet.add_source(s.name)

    def start(self) -> None:
        for s in self.sources:
            th = threading.Thread(target=self._run, args=(s,), name=f"live {s.name}",
                                  daemon=True)
            th.start()
            self.threads.append(th)

    def close(self) -> None:
        self.stop.set()

    def join(self, timeout: float | None = None) -> None:
        for th in self.threads:
            th.join(timeout)

    def _run(self, src: Source) -> None:
        # torch's thread count is per OS thread: this source's pushes run the network at the
        # monitor's --threads, not at every core
        self.monitor.model.enter_thread()
        fleet = self.fleet
        run = StreamRun(SharedMonitor(self.monitor, self.lock, fleet, src.name),  # type: ignore[arg-type]
                        Dropped(), FleetMessages(fleet, src.name, self.echo),
                        src.name, src.default_id, self.id_column,
                        Pacer(src.speed, sleep=self.stop.wait))
        error = None
        try:
            stream = src.open()
            try:
                run.read(stream, self.stop.is_set)
            finally:
                if src.path is not None:
                    stream.close()
            if not self.stop.is_set():
                run.finish()
        except DataError as exc:
            error = str(exc)
            print(f"error: {exc}", file=self.echo, flush=True)
        except Exception as exc:  # a source that breaks leaves the others running
            error = f"{type(exc).__name__}: {exc}"
            print(f"error: {src.name}: {error}", file=self.echo, flush=True)
        if error is not None:
            fleet.note(src.name, f"error: {error}; this source stopped", "error")
        fleet.source_done(src.name, error)


def _unique_ids(sources: Sequence[Source]) -> list[Source]:
    """Flight files named alike (two 12.csv) become drones 12 and 12~2."""
    seen: dict[str, int] = {}
    out = []
    for s in sources:
        n = seen[s.default_id] = seen.get(s.default_id, 0) + 1
        out.append(s if n == 1 else Source(s.name, f"{s.default_id}~{n}", s.speed, s.path))
    return out
