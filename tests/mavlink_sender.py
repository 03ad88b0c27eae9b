"""A MAVLink sender on its own process: tlogs played over UDP, each packet as its tlog holds it,
at the pace of the tlogs' receive stamps (x `speed`); for the live monitor's test and benchmark.

    python tests/mavlink_sender.py 127.0.0.1:14550 a.tlog b.tlog [--speed 10]

Prints, as one JSON object on stdout, the packets sent per system id.
"""

from __future__ import annotations

import argparse
import heapq
import json
import socket
import sys
import time
from collections import Counter
from collections.abc import Iterator, Sequence
from pathlib import Path


def packets(path: Path) -> Iterator[tuple[float, int, bytes]]:
    """(receive stamp, system id, packet bytes) of every message of a tlog, in its order."""
    from pymavlink import mavutil

    conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    while (msg := conn.recv_msg()) is not None:
        if msg.get_type() != "BAD_DATA":
            yield float(msg._timestamp), msg.get_srcSystem(), bytes(msg.get_msgbuf())
    conn.close()


def send(to: tuple[str, int], tlogs: Sequence[Path], speed: float = 1.0) -> Counter[int]:
    """Every tlog's packets to `to` over one UDP socket, interleaved by their stamps, at their
    pace divided by `speed` (0: at once); the packets sent per system id."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sent: Counter[int] = Counter()
    start: tuple[float, float] | None = None
    for stamp, system, buf in heapq.merge(*(packets(p) for p in tlogs), key=lambda x: x[0]):
        if start is None:
            start = (time.monotonic(), stamp)
        if speed > 0:
            wait = start[0] + (stamp - start[1]) / speed - time.monotonic()
            if wait > 0:
                time.sleep(wait)
        sock.sendto(buf, to)
        sent[system] += 1
    sock.close()
    return sent


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.partition("\n\n")[0])
    p.add_argument("to", help="HOST:PORT")
    p.add_argument("tlogs", nargs="+", type=Path)
    p.add_argument("--speed", type=float, default=1.0)
    args = p.parse_args(argv)
    host, port = args.to.rsplit(":", 1)
    sent = send((host, int(port)), args.tlogs, args.speed)
    print(json.dumps({str(k): v for k, v in sorted(sent.items())}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
