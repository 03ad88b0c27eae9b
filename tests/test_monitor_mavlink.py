"""`mlfst monitor --mavlink`: a sender process plays tlogs over UDP on loopback (real sockets,
pymavlink's own packets: tests/mavlink_sender.py) and the monitor's lines must equal those of
the same tlogs replayed from their files; rows taken as messages come equal the tlog's table;
no message is lost on a handful of vehicles; the ways a run stops."""

from __future__ import annotations

import io
import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from conftest import REPO_ROOT, TESTS_DIR
from mlfst.cli import main
from mlfst.data.logs import read_log
from mlfst.data.schema import DataError
from mlfst.monitor.mavlink import Link, Vehicle, run_mavlink
from mlfst.monitor.stream import open_monitor
from synthetic import make_flight
from tlog import write_tlog


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def flight(seed: int, rows: int | None = None, glitch_at: int | None = None) -> pd.DataFrame:
    f, _ = make_flight(seed=seed, leg_m=30.0)
    f = f.iloc[np.r_[True, np.diff(f["time"]) > 0.002]].reset_index(drop=True)
    if glitch_at is not None:
        f.loc[glitch_at, "position_y"] += 0.01   # a fix 1.1 km north for one row
    return f.iloc[:rows].reset_index(drop=True) if rows else f


def vehicles(tmp_path: Path) -> list[Path]:
    """sys1: every message every row; sys2: positions every other row (a low-rate link), no
    IMU (rates and accelerations derived from the attitude and velocity), one GPS glitch."""
    return [write_tlog(flight(5), tmp_path / "sys1.tlog", system=1),
            write_tlog(flight(6, glitch_at=150), tmp_path / "sys2.tlog", system=2,
                       position_every=2, imu=False)]


def send(port: int, tlogs: list[Path], speed: float) -> dict[str, int]:
    """The sender process: the tlogs' packets over UDP; the packets sent per system id."""
    out = subprocess.run([sys.executable, str(TESTS_DIR / "mavlink_sender.py"),
                          f"127.0.0.1:{port}", *map(str, tlogs), "--speed", str(speed)],
                         capture_output=True, text=True, timeout=120, check=True)
    return json.loads(out.stdout)


def by_drone(text: str) -> dict[str, list[str]]:
    out: dict[str, list[str]] = defaultdict(list)
    for line in text.splitlines():
        out[json.loads(line)["drone"]].append(line)
    return out


def test_rows_taken_as_messages_come_are_the_tlogs_rows(tmp_path: Path) -> None:
    from pymavlink import mavutil

    for path in vehicles(tmp_path):
        whole = read_log(path).table
        system = int(path.stem[3:])
        v, parts = Vehicle.of(system), []
        conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
        n = 0
        while (msg := conn.recv_msg()) is not None:
            if msg.get_type() == "BAD_DATA" or msg.get_srcSystem() != system:
                continue
            v.add(msg)
            n += 1
            if n % 7 == 0 and v.ready():   # takes of 7 messages, pruned behind them
                table = v.take()
                parts += [table.table] if table is not None else []
        conn.close()
        last = v.take(complete=True)
        parts += [last.table] if last is not None else []
        assert len(parts) > 20
        # bounded: a few seconds of messages kept, not the flight
        assert max(len(r) for r in v.channels.rows.values()) < 60
        pd.testing.assert_frame_equal(pd.concat(parts, ignore_index=True), whole,
                                      check_exact=True)


def test_two_vehicles_live_equal_their_tlogs_replayed(ckpt: Path, tmp_path: Path,
                                                      capsys: pytest.CaptureFixture[str]
                                                      ) -> None:
    tlogs = vehicles(tmp_path)
    port = free_udp_port()
    err_path = tmp_path / "live.err"
    with open(err_path, "w") as err:
        monitor = subprocess.Popen(
            [sys.executable, "-m", "mlfst.cli", "monitor", "--mavlink",
             f"udpin:127.0.0.1:{port}", "--model", str(ckpt), "--idle-timeout", "2"],
            cwd=REPO_ROOT, stdout=subprocess.PIPE, stderr=err, text=True,
            env={**os.environ, "PYTHONPATH": str(REPO_ROOT / "src")})
        try:
            deadline = time.monotonic() + 60
            while "listening on" not in err_path.read_text():
                assert monitor.poll() is None, err_path.read_text()
                assert time.monotonic() < deadline
                time.sleep(0.1)
            sent = send(port, tlogs, speed=20.0)
            out, _ = monitor.communicate(timeout=60)
        finally:
            monitor.kill()
    err_text = err_path.read_text()
    assert monitor.returncode == 0, err_text
    live = by_drone(out)
    assert set(live) == {"sys1", "sys2"}
    for path in tlogs:
        assert main(["monitor", str(path), "--model", str(ckpt), "--speed", "0"]) == 0
        replayed = capsys.readouterr().out.splitlines()
        assert len(replayed) > 100
        assert live[path.stem] == replayed   # the same lines, in the same order
    # each vehicle said once, by name: what it lacks, the rates the link gives, low rates
    assert sorted(sent) == ["1", "2"]
    for system, n in sent.items():
        assert f"sys{system}: {n} message(s) received, 0 lost" in err_text
    assert err_text.count("sys2: warning: no wind") == 1
    assert "sys1: the link gives ATTITUDE_QUATERNION at" in err_text
    assert "sys2: warning: position (GLOBAL_POSITION_INT) at 3.33 Hz, under the model's 10 Hz" \
        in err_text
    assert err_text.count("GPS glitch; the fix is left out") == 1


def test_a_handful_of_vehicles_at_10_hz_lose_no_message(ckpt: Path, tmp_path: Path) -> None:
    tlogs = [write_tlog(flight(10 + i, rows=60), tmp_path / f"sys{i + 1}.tlog", system=i + 1)
             for i in range(5)]
    port = free_udp_port()
    monitor = open_monitor(str(ckpt), threads=1)
    sent: dict[str, int] = {}
    # the sender starts once the link is open (the monitor's first line says so)
    err = _Trigger("listening on", lambda: sent.update(send(port, tlogs, speed=2.0)))
    out = io.StringIO()
    summary = run_mavlink(f"udpin:127.0.0.1:{port}", monitor, out, err, idle_timeout=1.5)
    err.thread.join()
    text = err.getvalue()
    assert sorted(sent) == [str(i) for i in range(1, 6)]
    for system, n in sent.items():
        assert f"sys{system}: {n} message(s) received, 0 lost (MAVLink sequence gaps), 60 " \
               "row(s)" in text
    assert summary.rows == 300 and summary.bad == 0
    assert set(by_drone(out.getvalue())) == {f"sys{i}" for i in range(1, 6)}


class _Trigger(io.StringIO):
    """stderr that starts `then` on a thread when `text` is written to it."""

    def __init__(self, text: str, then: object) -> None:
        super().__init__()
        self.text, self.thread = text, threading.Thread(target=then)

    def write(self, s: str) -> int:
        if self.text in s and not self.thread.is_alive() and self.thread.ident is None:
            self.thread.start()
        return super().write(s)


def test_a_run_stops_on_sigterm_and_after_its_duration(ckpt: Path) -> None:
    monitor = open_monitor(str(ckpt), threads=1)
    start = time.monotonic()
    summary = run_mavlink(f"udpin:127.0.0.1:{free_udp_port()}", monitor, io.StringIO(),
                          io.StringIO(), duration=0.5)
    assert summary.rows == 0 and 0.5 <= time.monotonic() - start < 5
    before = signal.getsignal(signal.SIGTERM)
    timer = threading.Timer(0.5, os.kill, (os.getpid(), signal.SIGTERM))
    timer.start()
    start = time.monotonic()
    run_mavlink(f"udpin:127.0.0.1:{free_udp_port()}", monitor, io.StringIO(), io.StringIO(),
                duration=20.0)
    timer.join()
    assert time.monotonic() - start < 5   # stopped by the signal, not the duration
    assert signal.getsignal(signal.SIGTERM) == before   # given back


def test_a_connection_pymavlink_cannot_open_is_one_error() -> None:
    with pytest.raises(DataError, match="expected a pymavlink connection string"):
        Link("/nonexistent/ttyX,57600")


def test_the_command_line_takes_a_source_or_a_link(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["monitor", "x.csv", "--mavlink", "udpin:127.0.0.1:1"]) == 2
    assert "not both" in capsys.readouterr().err
    assert main(["monitor"]) == 2
    assert main(["monitor", "-", "--duration", "3"]) == 2
    assert "for --mavlink" in capsys.readouterr().err
