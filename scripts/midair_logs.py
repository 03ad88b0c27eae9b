"""CMU-format logs that begin in the air, written from the project's own flights: each of a
split's flights from `--after-s` seconds after its lift-off on (its first row drawing at least
`--lift-a`), its GPS altitude drifting `--drift-m` metres down over the log, as a hover log that
starts airborne drifts. A folder for `mlfst evaluate --flights`, which prepares, labels and
windows it as it would a user's logs (the joined mid-air protocol works on the prepared steps
instead, and never meets prepare's airborne rule).

    [MLFST_ROOT=<root>] python scripts/midair_logs.py OUT [--split test] [--count 6]
    mlfst evaluate --flights OUT --no-mlflow
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pandas as pd

from mlfst.paths import resolve


def begun_in_air(flight: pd.DataFrame, after_s: float, drift_m: float, lift_a: float
                 ) -> pd.DataFrame:
    """The flight's rows from `after_s` after its first lifting row, the altitude less a ramp
    from 0 to `drift_m` over them."""
    lifting = np.flatnonzero(flight["battery_current"].to_numpy() >= lift_a)
    if not len(lifting):
        raise ValueError(f"no row draws {lift_a} A: the flight never lifts")
    t = flight["time"].to_numpy()
    out = flight[t >= t[lifting[0]] + after_s].reset_index(drop=True)
    since = out["time"] - out["time"].iloc[0]
    out["position_z"] = out["position_z"] - drift_m * since / since.iloc[-1]
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.partition("\n\n")[0])
    p.add_argument("out", type=Path)
    p.add_argument("--split", default="test")
    p.add_argument("--count", type=int, default=6, help="the split's first COUNT flights")
    p.add_argument("--after-s", type=float, default=30.0)
    p.add_argument("--drift-m", type=float, default=7.0)
    p.add_argument("--lift-a", type=float, default=15.0)
    args = p.parse_args()
    raw = resolve("data/raw")
    flights = json.loads(resolve("data/splits/splits.json").read_text())[args.split][:args.count]
    (args.out / "flights").mkdir(parents=True, exist_ok=True)
    for f in flights:
        log = begun_in_air(pd.read_csv(raw / "flights" / f"{f}.csv"), args.after_s,
                           args.drift_m, args.lift_a)
        log.to_csv(args.out / "flights" / f"{f}.csv", index=False)
    params = pd.read_csv(raw / "parameters.csv")
    params[params["flight"].isin(flights)].to_csv(args.out / "parameters.csv", index=False)
    print(f"{len(flights)} logs that begin in the air in {args.out}: flights {flights}")


if __name__ == "__main__":
    main()
