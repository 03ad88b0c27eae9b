"""A large flight for `make bench-validate`: one real flight repeated, time advancing.

`python -m mlfst.bench_validate OUT.csv [--mb 200] [--flight data/raw/flights/232.csv]` writes
the flight's rows again and again, every other lap in reverse order (so each lap starts where
the last ended: no jump between them) with its time moved on, until OUT.csv holds --mb
megabytes. `/usr/bin/time -v mlfst validate OUT.csv` then measures the peak memory of
`validate` (BENCHMARKS.md).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd


def write_long_flight(source: Path, out: Path, mb: float) -> int:
    """Laps of `source` into `out` until it is `mb` MiB; the number of laps."""
    df = pd.read_csv(source)
    t = df["time"].to_numpy()
    step = float(t[1] - t[0]) if len(t) > 1 else 0.1
    span = float(t[-1] - t[0]) + step
    forward, backward = df.drop(columns="time"), df.drop(columns="time").iloc[::-1]
    target, laps = mb * (1 << 20), 0
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out, "w") as f:
        f.write(",".join(df.columns) + "\n")
        while f.tell() < target:
            lap = (forward if laps % 2 == 0 else backward).reset_index(drop=True)
            lap.insert(0, "time", t - t[0] + laps * span)
            f.write(lap.to_csv(index=False, header=False, float_format="%.10g"))
            laps += 1
    return laps


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.partition("\n\n")[0])
    p.add_argument("out", type=Path)
    p.add_argument("--mb", type=float, default=200.0)
    p.add_argument("--flight", type=Path, default=Path("data/raw/flights/232.csv"))
    args = p.parse_args()
    laps = write_long_flight(args.flight, args.out, args.mb)
    print(f"wrote {args.out}: {laps} laps of {args.flight}")


if __name__ == "__main__":
    main()
