"""Live MAVLink input for the monitor: `mlfst monitor --mavlink CONN`, many vehicles on one
link, each a drone named by its system id (`sys<id>`).

What it owns: the link (`Link`: any pymavlink connection string, read on a thread of its own),
the vehicles on it (`Vehicle`: per system id, the tlog reader's `MavlinkChannels` and a
`StreamRows`, so the message -> channel mapping and the rows are the file reader's own), when
rows are taken and what is said about each vehicle once (`MavlinkRun`), and how a run stops
(`run_mavlink`: Ctrl-C, SIGTERM, `--duration`, `--idle-timeout`).

Rows: a vehicle's rows are the rows `to_table` gives a tlog of the same messages (the same
attitude clock, interpolation and IMU means, the same `time` origin, hence the same 10 Hz grid in
the monitor), taken as soon as no later message can change them (`StreamRows.take`), and the
rest when the run stops. So the JSON lines equal those of `mlfst monitor` replaying a tlog of
the same messages. A vehicle's first rows wait SETTLE_S of its own clock: its sources, the rates
the link gives and what is missing are said once, by name, from those seconds.

Low rates are treated as a log's: rows lie on the attitude's clock and positions are
interpolated between fixes (PX4's default telemetry: 5 Hz), never extrapolated past the last
fix; fixes more than 1 s apart leave a gap with no rows (`channels.MAX_FIX_GAP_S`). A position
or attitude stream under the model's rate is said once as a warning, and under 1 Hz as "no rows".
"""

from __future__ import annotations

import signal
import socket
import sys
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import IO, Any

import numpy as np

from mlfst.data.logs.channels import MAX_FIX_GAP_S, LogTable, StreamRows
from mlfst.data.logs.tlog import FIX_TYPES, MavlinkChannels
from mlfst.data.schema import DataError
from mlfst.monitor.fleet import Monitor
from mlfst.monitor.rows import RowBatch, table_rows
from mlfst.monitor.stream import StreamSummary, say_log

SETTLE_S = 2.0      # a vehicle's first seconds (its clock) before its first rows
TICK_S = 0.2        # rows are taken at most this often (a take costs ~3 ms a vehicle)
KEEP_S = 3.0        # messages kept behind a vehicle's last row (StreamRows.wait_s and margin)
RCVBUF = 4 << 20    # a UDP socket's receive buffer: seconds of a 20-vehicle link, not 0.2 s
GCS_SYSTEM = 255    # ground stations' system id by convention: never a vehicle


def vehicle_name(system: int) -> str:
    return f"sys{system}"


class Link:
    """A pymavlink connection read on a thread of its own into a queue: the socket is emptied
    while the monitor computes (its recv waits outside the GIL), so a busy monitor delays rows,
    not messages."""

    def __init__(self, conn: str) -> None:
        from pymavlink import mavutil

        self.name = conn
        try:
            self.conn = mavutil.mavlink_connection(conn, dialect="ardupilotmega",
                                                   source_system=GCS_SYSTEM)
        except Exception as exc:   # pymavlink raises anything on a bad string or port
            raise DataError(conn, f"cannot open the MAVLink link ({type(exc).__name__}: {exc}):"
                                  " expected a pymavlink connection string such as "
                                  "udpin:127.0.0.1:14550") from exc
        port = getattr(self.conn, "port", None)
        if isinstance(port, socket.socket) and port.type == socket.SOCK_DGRAM:
            port.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF)   # capped by the OS
        self.queue: deque[Any] = deque()
        self.last_arrival = time.monotonic()
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, name="mavlink-link", daemon=True)
        self._thread.start()

    def _read(self) -> None:
        try:
            while not self._stop.is_set():
                msg = self.conn.recv_match(blocking=True, timeout=0.1)
                if msg is not None:
                    self.queue.append(msg)
                    self.last_arrival = time.monotonic()
        except Exception as exc:   # the link failed: said by the main loop, which stops
            self.error = exc

    def drain(self) -> list[Any]:
        out = []
        while self.queue:
            out.append(self.queue.popleft())
        return out

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.conn.close()


@dataclass
class Vehicle:
    """One system id on the link: its channels, its rows, and its message count."""

    system: int
    name: str
    channels: MavlinkChannels
    rows: StreamRows
    first: float | None = None     # its first boot stamp (s)
    started: bool = False          # its first rows were given (and it was described)
    waiting: str = ""              # what it was last said to wait for
    fresh: bool = False            # messages since the last take
    received: int = 0
    lost: int = 0                  # sequence numbers skipped, per component
    given: int = 0                 # rows given to the monitor
    seq: dict[int, int] = field(default_factory=dict)

    @classmethod
    def of(cls, system: int, link: str = "MAVLink") -> Vehicle:
        name = vehicle_name(system)
        return cls(system, name, MavlinkChannels(f"{link} {name}", system),
                   StreamRows(wait_s=KEEP_S - 1.0))

    def add(self, msg: Any) -> None:
        """One message of this system id: counted, and to its channels when they read it."""
        self.count(msg)
        if self.channels.add(msg):
            self.fresh = True
            if self.first is None:
                self.first = self.channels.clock

    def count(self, msg: Any) -> None:
        comp, s = msg.get_srcComponent(), msg.get_seq()
        last = self.seq.get(comp)
        if last is not None:
            self.lost += (s - last - 1) % 256
        self.seq[comp] = s
        self.received += 1

    def take(self, complete: bool = False) -> LogTable | None:
        """Its new rows (`StreamRows.take`), then what is behind them dropped but KEEP_S (a
        DataError while a channel the rows need has not come)."""
        table = self.rows.take(self.channels.channels(), complete)
        if table is not None:
            cut = self.rows.last - KEEP_S
            self.channels.prune(cut, self.rows.ref)
            self.rows.forget(min(cut, self.rows.ref))
        return table

    def ready(self) -> bool:
        """Its first SETTLE_S seconds and three fixes seen (the first fix's jump check needs
        the next two)."""
        ch = self.channels
        fixes = max(len(ch.rows.get(n, ())) for n in FIX_TYPES)
        return (self.first is not None and ch.clock is not None
                and ch.clock - self.first >= SETTLE_S and fixes >= 3)


class MavlinkRun:
    """Vehicles' messages in (`add`), their new rows through the monitor (`step`), one JSON line
    per record on `out`; what each vehicle gives, once, and every skipped row on `err`."""

    def __init__(self, monitor: Monitor, out: IO[str], err: IO[str], link: str,
                 tool: str = "monitor") -> None:
        self.monitor, self.out, self.err, self.link, self.tool = monitor, out, err, link, tool
        self.limits = monitor.checks.limits
        self.vehicles: dict[int, Vehicle] = {}
        self.summary = StreamSummary()
        self.bad_messages = 0
        self.first_cells: int | None = None   # the battery range the checks use

    def say(self, text: str) -> None:
        print(f"{self.tool}: {text}", file=self.err, flush=True)

    def add(self, msgs: list[Any]) -> None:
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                self.bad_messages += 1
                continue
            system = msg.get_srcSystem()
            if system in (0, GCS_SYSTEM):
                continue
            v = self.vehicles.get(system)
            if v is None:
                v = self.vehicles[system] = Vehicle.of(system, self.link)
            v.add(msg)

    def step(self, complete: bool = False) -> None:
        """Every vehicle's rows that no later message can change (`complete`: the link has
        stopped, every row there is) through the monitor at once."""
        parts: list[tuple[Vehicle, LogTable]] = []
        for v in self.vehicles.values():
            if not (v.fresh or complete) or not (v.started or v.ready() or complete):
                continue
            v.fresh = False
            table = self._take(v, complete)
            if table is not None and len(table.table):
                parts.append((v, table))
        if parts:
            self._push(parts)

    def _take(self, v: Vehicle, complete: bool) -> LogTable | None:
        try:
            table = v.take(complete)
        except DataError as exc:   # a channel the rows need has not come (yet)
            why = str(exc).split(": ", 1)[-1]
            if why != v.waiting:
                v.waiting = why
                self.say(f"{v.name}: {'no rows' if complete else 'waiting'}: {why}")
            return None
        if table is None:
            return None
        if not v.started:   # its glitches so far are said with the rest
            v.started = True
            self._describe(v, table)
        else:
            for _, message in sorted(table.glitches.items()):
                self.say(f"{v.name}: {message[1]}")
            for _, _, message in table.warnings:
                self.say(f"{v.name}: warning: {message}")
        return table

    def _describe(self, v: Vehicle, table: LogTable) -> None:
        """Once per vehicle: what its rows are read from, what it lacks, the rates the link
        gives and which of them are under what the model needs."""
        cells = table.cells if self.first_cells is None else None
        say_log(self.tool, v.name, table, self.monitor, cells, self.err)
        if table.cells and self.first_cells is None:
            self.first_cells = table.cells
        elif table.cells and table.cells != self.first_cells:   # adapt is per monitor
            self.say(f"{v.name}: warning: a {table.cells}-cell pack; the battery voltage is "
                     f"checked against the first vehicle's {self.first_cells}-cell range")
        rates = v.channels.rates()
        self.say(f"{v.name}: the link gives " + ", ".join(
            f"{n} at {hz:.3g} Hz" for n, hz in sorted(rates.items())))
        hz = self.monitor.hz
        chosen = {"position": next((n for n in FIX_TYPES if n in rates), None),
                  "attitude": next((n for n in ("ATTITUDE_QUATERNION", "ATTITUDE")
                                    if n in rates), None)}
        for what, name in chosen.items():
            rate = rates.get(name, 0.0) if name else 0.0
            if rate < 1.0 / MAX_FIX_GAP_S:
                self.say(f"{v.name}: warning: {what} ({name}) at {rate:.3g} Hz: samples more "
                         f"than {MAX_FIX_GAP_S:g} s apart make no rows (a gap, as in a log)")
            elif rate < hz - 1e-6:
                self.say(f"{v.name}: warning: {what} ({name}) at {rate:.3g} Hz, under the "
                         f"model's {hz:g} Hz: rows between two samples are interpolated as a "
                         "log's are, never past the last one (the rows wait for the next)")

    def _push(self, parts: list[tuple[Vehicle, LogTable]]) -> None:
        drones: list[str] = []
        values, where, bad = [], [], []
        for v, table in parts:
            # the checks of a CSV row (`table_rows`), on the table's arrays (a DataFrame's
            # column access deep-copies its attrs: most of a take's cost)
            frame = table.table.to_numpy(dtype=np.float64)
            cols: dict[str, Any] = {c: frame[:, j] for j, c in enumerate(table.table.columns)}
            batch, skipped = table_rows({**cols, "drone": [v.name] * len(frame)}, v.name)
            bad += [(v.name, v.given + i + 1, why) for i, why in skipped]
            where += [(v.name, v.given + i + 1) for i in batch.lines]
            drones += batch.drones
            values.append(batch.values)
            v.given += len(frame)
            self.summary.rows += len(frame)
        batch = RowBatch(drones, np.concatenate(values), list(range(len(drones))))
        text, steps, skipped = self.monitor.push_lines(batch)
        if len(steps):
            self.out.write(text.decode("ascii"))
            self.out.flush()
            self.summary.steps += len(steps)
            self.summary.alerts += int(self.monitor.format.alerting(steps).sum())
        bad += [(*where[i], why) for i, why in skipped]
        for name, row, why in sorted(bad):
            self.say(f"{name}: row {row}: {why}; skipped")
        self.summary.bad += len(bad)
        for i, text_ in self.monitor.warnings:
            self.say(f"{where[i][0]}: row {where[i][1]}: warning: {text_}")
        self.monitor.warnings.clear()

    def finish(self) -> StreamSummary:
        """The last rows, and per vehicle what came and what was lost."""
        self.step(complete=True)
        for v in sorted(self.vehicles.values(), key=lambda v: v.system):
            self.say(f"{v.name}: {v.received} message(s) received, {v.lost} lost (MAVLink "
                     f"sequence gaps), {v.given} row(s)")
        if self.bad_messages:
            self.say(f"{self.bad_messages} damaged message(s) skipped")
        self.summary.drones = set(self.monitor.drones)
        return self.summary


@contextmanager
def stop_on_signals() -> Iterator[Callable[[], bool]]:
    """Ctrl-C and SIGTERM ask the loop to stop (it finishes its rows and says its summary);
    a second one stops at once."""
    asked = threading.Event()

    def handler(signum: int, frame: Any) -> None:
        if asked.is_set():
            raise KeyboardInterrupt
        asked.set()

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield asked.is_set
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def run_mavlink(conn: str, monitor: Monitor, out: IO[str], err: IO[str],
                duration: float | None = None, idle_timeout: float | None = None,
                tool: str = "monitor") -> StreamSummary:
    """The link's vehicles through the monitor until Ctrl-C, SIGTERM, `duration` seconds or
    `idle_timeout` seconds without a message (from the start, or the last one)."""
    link = Link(conn)
    run = MavlinkRun(monitor, out, err, conn, tool)
    stops = [f"{duration:g} s" if duration else "",
             f"{idle_timeout:g} s without a message" if idle_timeout else ""]
    until = " or ".join(s for s in stops if s)
    print(f"{tool}: listening on {conn} (Ctrl-C to stop{', or after ' + until if until else ''})",
          file=err, flush=True)
    start = time.monotonic()
    try:
        with stop_on_signals() as asked:
            while True:
                tick = time.monotonic()
                run.add(link.drain())
                run.step()
                now = time.monotonic()
                if link.error is not None:
                    raise DataError(conn, f"the link failed ({type(link.error).__name__}: "
                                          f"{link.error})")
                if (asked() or (duration is not None and now - start >= duration)
                        or (idle_timeout is not None
                            and now - max(link.last_arrival, start) >= idle_timeout)):
                    break
                time.sleep(max(0.0, TICK_S - (now - tick)))
    finally:
        link.close()
    run.add(link.drain())
    return run.finish()


def mavlink_main(conn: str, monitor: Monitor, duration: float | None,
                 idle_timeout: float | None) -> int:
    try:
        summary = run_mavlink(conn, monitor, sys.stdout, sys.stderr, duration, idle_timeout)
    except KeyboardInterrupt:   # a second Ctrl-C or SIGTERM: at once, without the last rows
        print("monitor: stopped at once", file=sys.stderr)
        return 130
    print(summary.line(), file=sys.stderr)
    return 0
