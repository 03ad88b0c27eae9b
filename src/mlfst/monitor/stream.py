"""The monitor's thin I/O: a CSV stream through `Monitor`, and `mlfst monitor`.

`run_stream` (`StreamRun`) reads CSV as its lines arrive (`StreamRun.read`: a flight file, or stdin
with a drone id column), paces a replay at the rows' own time (`Pacer`), reports bad rows on
stderr and writes one JSON line per record; `open_monitor` (the model and options) and `Source`
(what a SOURCE argument names) are what `mlfst monitor` (`mlfst.monitor.entry`) and `mlfst live`
share.

Its text comes through the reader validate uses (`mlfst.data.reader.Lines`: gzip, byte-order
marks, over-long and non-UTF-8 lines skipped with a message, never the stream's end), and each
line is split as validate splits it (`columns.split_line`).
"""

from __future__ import annotations

import gc
import io
import itertools
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

import numpy as np

from mlfst.data.columns import split_line
from mlfst.data.logs import LogTable, log_kind, read_log
from mlfst.data.reader import Lines, os_cause
from mlfst.data.schema import DataError
from mlfst.monitor.backends import CHUNK, load_predictor
from mlfst.monitor.fleet import Monitor
from mlfst.monitor.records import Steps
from mlfst.monitor.rows import COL, RowBatch, RowParser


class Pacer:
    """Rows handed on at their own pace: row time / speed after the first row (0: at once)."""

    def __init__(self, speed: float, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        self.speed, self.clock, self.sleep = speed, clock, sleep
        self._start: tuple[float, float] | None = None

    def groups(self, batch: RowBatch) -> Iterator[RowBatch]:
        """The batch at once (speed 0), or its rows of equal time each when they are due."""
        if self.speed <= 0:
            if len(batch):
                yield batch
            return
        t = batch.values[:, COL["time"]]
        cuts = [0, *(np.flatnonzero(t[1:] != t[:-1]) + 1).tolist(), len(t)]
        for a, b in itertools.pairwise(cuts):
            if self._start is None:
                self._start = (self.clock(), float(t[a]))
            due = self._start[0] + (float(t[a]) - self._start[1]) / self.speed
            if due > self.clock():
                self.sleep(due - self.clock())
            yield batch.part(a, b)


@dataclass
class StreamSummary:
    rows: int = 0
    bad: int = 0
    steps: int = 0
    alerts: int = 0
    drones: set[str] = field(default_factory=set)

    def line(self) -> str:
        return (f"monitor: {self.rows} row(s) from {len(self.drones)} drone(s), {self.steps} "
                f"step(s) written, {self.bad} bad row(s) skipped, {self.alerts} alert(s)")


class StreamRun:
    """One CSV stream through the monitor, fed the lines as they arrive (`feed`): the first
    non-blank line is the header; JSON lines go to `out`, bad rows to `err`."""

    def __init__(self, monitor: Monitor, out: IO[str], err: IO[str], source: str,
                 default_id: str = "0", id_column: str = "drone",
                 pacer: Pacer | None = None) -> None:
        self.monitor, self.out, self.err, self.source = monitor, out, err, source
        self.default_id, self.id_column = default_id, id_column
        self.pacer = pacer or Pacer(0.0)
        self.parser: RowParser | None = None
        self.line_no = 0
        self.summary = StreamSummary()
        self.unreadable: list[tuple[int, str]] = []   # lines the reader could not give

    def read(self, stream: IO[bytes], stop: Callable[[], bool] | None = None) -> None:
        """Feed the stream's lines as they arrive, with what the reader skipped, until its end
        (or until `stop()` says so)."""
        lines = Lines(stream, self.source)
        for batch in lines.batches():
            if stop is not None and stop():
                return
            self.unreadable = lines.take_skipped()
            self.feed(batch)

    def feed(self, lines: Sequence[str]) -> None:
        parsed = self._parse(lines)
        early, self.unreadable = self.unreadable, []
        if parsed is None:
            for line, why in early:
                print(f"{self.source}: line {line}: {why}; skipped", file=self.err, flush=True)
            self.summary.bad += len(early)
            return
        batch, bad = parsed
        bad = bad + early
        if self.parser is not None and self.parser.grounds:
            for drone, alt in self.parser.grounds.items():
                self.monitor.checks.grounds.setdefault(drone, alt)
        self.summary.rows += len(batch)
        for group in self.pacer.groups(batch):
            text, steps, skipped = self.monitor.push_lines(group)
            bad += skipped
            self._write(text, steps)
        # in line order, whichever check found them
        for line, why in sorted(bad):
            print(f"{self.source}: line {line}: {why}; skipped", file=self.err, flush=True)
        self.summary.bad += len(bad)
        for line, text in self.monitor.warnings:
            print(f"{self.source}: line {line}: warning: {text}", file=self.err, flush=True)
        self.monitor.warnings.clear()

    def _parse(self, lines: Sequence[str]) -> tuple[RowBatch, list[tuple[int, str]]] | None:
        """The rows among the lines and (line, reason) of those skipped; None before the
        header or when there are none."""
        if self.parser is not None:
            plain = self.parser.parse_plain(lines, self.line_no + 1)
            if plain is not None:   # the usual batch: every line a good row
                self.line_no += len(lines)
                return plain, []
        fields, numbers = [], []
        for line in lines:
            self.line_no += 1
            f = split_line(line)
            if not "".join(f).strip():
                continue
            if self.parser is None:
                self.parser = RowParser(f, self.source, self.id_column, self.default_id)
                if self.parser.warning:
                    print(f"{self.source}: line {self.line_no}: warning: {self.parser.warning}",
                          file=self.err, flush=True)
                continue
            fields.append(f)
            numbers.append(self.line_no)
        if self.parser is None or not fields:
            return None
        return self.parser.parse_many(fields, numbers)

    def _write(self, text: bytes, steps: Steps) -> None:
        if not len(steps):
            return
        self.out.write(text.decode("ascii"))  # drone ids are JSON-escaped to ASCII
        self.out.flush()
        self.summary.steps += len(steps)
        self.summary.alerts += int(self.monitor.format.alerting(steps).sum())

    def finish(self) -> StreamSummary:
        if self.parser is None:
            raise DataError(self.source, "no header: expected a CSV header with the CMU "
                                         "per-flight columns")
        self.summary.drones = set(self.monitor.drones)
        return self.summary


def run_stream(stream: IO[bytes], out: IO[str], err: IO[str], monitor: Monitor, source: str,
               default_id: str = "0", id_column: str = "drone", speed: float = 0.0,
               pacer: Pacer | None = None) -> StreamSummary:
    """Rows of a CSV stream through the monitor, one JSON line per record on `out`."""
    run = StreamRun(monitor, out, err, source, default_id, id_column, pacer or Pacer(speed))
    run.read(stream)
    return run.finish()


def open_monitor(model: str | None = None, backend: str = "auto", alert_m: float | None = None,
                 threads: int | None = 1, bf16: bool = False, level: float | None = None,
                 alert: bool = False, gamma: float | None = None,
                 ground_alt: float | None = None, tool: str = "monitor",
                 chunk: int | None = CHUNK) -> Monitor:
    """The monitor that `mlfst monitor` (and `mlfst live`, over the same records) runs: the
    model loaded, the options checked (ValueError naming the model for an uncalibrated
    --level, --alert without regions), what was loaded frozen, the model said on stderr; a
    push of many windows in chunks of `chunk`, their forward passes on a worker thread
    (`monitor.backends.ForwardPipe`)."""
    predictor = load_predictor(model, backend, threads, bf16=bf16)
    try:
        monitor = Monitor(predictor, alert_m, level, alert, gamma, chunk)
    except ValueError as exc:
        raise ValueError(f"{predictor.source}: {exc}") from exc
    monitor.checks.default_ground = ground_alt
    # what is loaded by now (torch, mlflow, the model: ~500k objects) lives as long as the
    # process; frozen, the collector stops rescanning it while a fleet's records come and go
    gc.freeze()
    print(f"{tool}: model {predictor.source} ({predictor.backend}), window "
          f"{predictor.meta.ws} steps at {predictor.meta.hz:g} Hz", file=sys.stderr, flush=True)
    if not monitor.has_regions:
        print(f"{tool}: warning: {predictor.source} carries no calibrated prediction regions "
              "(trained before the train stage calibrated them): every radius_m is null; "
              "retrain or re-export it for regions", file=sys.stderr, flush=True)
    return monitor


def say_log(tool: str, name: str, log: LogTable, monitor: Monitor, cells: int | None,
            err: IO[str] | None = None) -> None:
    """Say once what a log (or a live vehicle) was read from, what it lacks and its glitches,
    and fit the monitor's checks to it (`RowChecks.adapt`: the pack of `cells`, no range check
    of a missing channel)."""
    err = err or sys.stderr
    print(f"{tool}: {name}: read as a {log.what}", file=err)
    for channel, source in log.sources.items():
        print(f"{tool}: {name}: {channel} from {source}", file=err)
    for group, why in log.missing.items():
        print(f"{tool}: {name}: warning: no {group} ({why}): its columns are 0",
              file=err)
    for row, column, message in sorted([(r, c, m) for r, (c, m) in log.glitches.items()]
                                       + log.warnings):
        print(f"{tool}: {name}: row {row}, column '{column}': {message}", file=err)
    monitor.checks.adapt(log.missing_columns, cells)


@dataclass
class Source:
    """A stream the monitor reads: `-` (stdin rows with a drone id column, as fast as they
    come) or a flight file (replayed at real time, its drones named by the file)."""

    name: str           # as messages name it
    default_id: str     # the drone of rows without an id column
    speed: float        # the replay speed (0: as the rows come)
    path: Path | None   # None for stdin
    log: LogTable | None = None   # an autopilot log's (or mapped CSV's) step table

    @classmethod
    def of(cls, source: str, speed: float | None = None) -> Source:
        if source == "-":
            return cls("<stdin>", "stdin", speed or 0.0, None)
        path = Path(source)
        if not path.exists():
            raise DataError(path, "file not found")
        log = read_log(path) if log_kind(path) is not None else None
        return cls(str(path), path.stem.split(".")[0], 1.0 if speed is None else speed, path,
                   log)

    def missing(self) -> dict[str, list[str]]:
        """name -> the channel groups the log lacks (`mlfst.choice`); empty for a CSV."""
        return {self.name: list(self.log.missing)} if self.log is not None else {}

    def prepare(self, monitor: Monitor, tool: str = "monitor") -> None:
        """For a log: say once what was read from where and what it lacks, and fit the
        monitor's checks to it (`say_log`)."""
        if self.log is not None:
            say_log(tool, self.name, self.log, monitor, self.log.cells)

    def open(self) -> IO[bytes]:
        """The byte stream (a log's step table as CSV text); the OS's refusal (permission, a
        folder, a link loop) as one DataError naming the path and the cause."""
        if self.path is None:
            return sys.stdin.buffer
        if self.log is not None:
            return io.BytesIO(self.log.table.to_csv(index=False).encode())
        try:
            return open(self.path, "rb")
        except OSError as exc:
            raise DataError(self.path, os_cause(exc)) from exc
