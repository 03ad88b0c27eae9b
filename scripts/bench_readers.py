"""Reader throughput: a long ArduCopter 3.3 DataFlash log and a tlog written from real CMU flights
(data/raw, one after the other on one clock), read back through `mlfst.data.logs.read_log`.

    python scripts/bench_readers.py [--flights 40] [--out DIR]

Prints the rows of the step table, the messages in the log and the rows and messages per second
of one read (the log's parse, the field resolution and the step table), best of three.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from dataflash import copter33_log  # noqa: E402
from mlfst.data.logs import read_log  # noqa: E402
from tlog import write_tlog  # noqa: E402


def long_flight(n: int) -> pd.DataFrame:
    parts, t0 = [], 0.0
    for p in sorted((ROOT / "data" / "raw" / "flights").glob("*.csv"), key=lambda p: p.stem)[:n]:
        f = pd.read_csv(p)
        f = f[f["position_y"] != 0]   # no-fix ground tests
        if len(f) < 100:
            continue
        f = f.assign(time=f["time"] - f["time"].iloc[0] + t0)
        t0 = float(f["time"].iloc[-1]) + 0.1
        parts.append(f)
    return pd.concat(parts, ignore_index=True)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.partition("\n\n")[0])
    p.add_argument("--flights", type=int, default=40)
    p.add_argument("--out", type=Path)
    args = p.parse_args()
    flight = long_flight(args.flights)
    with tempfile.TemporaryDirectory() as tmp:
        out = args.out or Path(tmp)
        n = len(flight)
        for name, write, msgs in (   # the messages the writers write for n rows
                ("DataFlash (.bin)", lambda f, p: copter33_log(f, p / "long.bin"),
                 5 * n + -(-n // 2) + 4),
                ("tlog", lambda f, p: write_tlog(f, p / "long.tlog"), 4 * n + -(-n // 10))):
            path = write(flight, out)
            best = float("inf")
            for _ in range(3):
                start = time.perf_counter()
                table = read_log(path).table
                best = min(best, time.perf_counter() - start)
                path.touch()   # a new mtime: not the reader's cache
            print(f"{name}: {len(table):,} rows ({n / 36000:.1f} h at 10 Hz, "
                  f"{path.stat().st_size / 1e6:.1f} MB, {msgs:,} messages) read in "
                  f"{best:.2f} s: {len(table) / best:,.0f} rows/s, {msgs / best:,.0f} messages/s")


if __name__ == "__main__":
    main()
