"""`mlfst monitor`: the CLI entry, over a SOURCE (a flight file, a log, or stdin: `stream`) or a
live MAVLink link (`--mavlink`: `mavlink`). Its own module so that the two sources' modules need
not know each other.
"""

from __future__ import annotations

import sys

from mlfst.choice import choose_model
from mlfst.monitor.mavlink import mavlink_main
from mlfst.monitor.stream import Source, open_monitor, run_stream


def monitor_main(source: str | None, model: str | None = None, backend: str = "auto",
                 speed: float | None = None, alert_m: float | None = None,
                 id_column: str = "drone", threads: int | None = 1, bf16: bool = False,
                 level: float | None = None, alert: bool = False, gamma: float | None = None,
                 ground_alt: float | None = None, mavlink: str | None = None,
                 duration: float | None = None, idle_timeout: float | None = None) -> int:
    """`mlfst monitor FLIGHT.csv | LOG | -` or `--mavlink CONN`: JSON lines on stdout, bad rows
    and a summary on stderr."""
    if (source is None) == (mavlink is None):
        print("error: give a SOURCE (a flight file, a log or -) or --mavlink CONN, not both",
              file=sys.stderr)
        return 2
    if mavlink is None and (duration is not None or idle_timeout is not None):
        print("error: --duration and --idle-timeout are for --mavlink", file=sys.stderr)
        return 2
    src = Source.of(source, speed) if source is not None else None
    # a link's vehicles are not known before the model loads; autopilots send no anemometer's
    # wind (ArduPilot's WIND is an estimate, PX4 sends none), so the link is taken to lack it
    missing = src.missing() if src is not None else {f"{mavlink} (MAVLink)": ["wind"]}
    model = choose_model(model, missing)
    try:
        monitor = open_monitor(model, backend, alert_m, threads, bf16, level, alert, gamma,
                               ground_alt)
    except ValueError as exc:   # an uncalibrated --level, --alert without regions
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if mavlink is not None:
        return mavlink_main(mavlink, monitor, duration, idle_timeout)
    assert src is not None
    # a broken pipe on stdout (`| head`) and the OS's other refusals end in `cli.main`
    src.prepare(monitor)
    stream = src.open()
    try:
        summary = run_stream(stream, sys.stdout, sys.stderr, monitor, src.name, src.default_id,
                             id_column, src.speed)
    finally:
        if src.path is not None:
            stream.close()
    print(summary.line(), file=sys.stderr)
    return 0
