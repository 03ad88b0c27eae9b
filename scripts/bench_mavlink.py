"""Live MAVLink on one UDP link: N vehicles (system ids 1..N) at 10 Hz for S seconds on loopback,
sent by a process of their own (tests/mavlink_sender.py) to `mlfst monitor --mavlink`.

    python scripts/bench_mavlink.py [--vehicles 20] [--seconds 60] [--model PATH]

Each vehicle is a real CMU flight (data/raw) resampled to 10 Hz and written as a tlog
(tests/tlog.py: ATTITUDE_QUATERNION, GLOBAL_POSITION_INT, SCALED_IMU and SYS_STATUS each row, a
HEARTBEAT every tenth). Prints, per vehicle, the packets sent, those the monitor received and
those it counted lost (gaps in the MAVLink sequence numbers), its rows against the rows its tlog
gives from the file, and its JSON lines; then the totals and the monitor's CPU time. Without
--model: models/model.ckpt, else a tiny checkpoint trained here on synthetic flights.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import socket
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from mlfst.data.logs import read_log  # noqa: E402
from mlfst.data.schema import FLIGHT_COLUMNS  # noqa: E402
from tlog import write_tlog  # noqa: E402


def at_10_hz(flight: pd.DataFrame, seconds: float, hz: float = 10.0) -> pd.DataFrame:
    """The flight's first `seconds` on a uniform grid (linear; the quaternion normalised)."""
    t = flight["time"].to_numpy() - flight["time"].iloc[0]
    grid = np.arange(0.0, seconds, 1.0 / hz)
    out = {c: np.interp(grid, t, flight[c].to_numpy()) for c in FLIGHT_COLUMNS if c != "time"}
    q = np.column_stack([out[f"orientation_{c}"] for c in "xyzw"])
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    for j, c in enumerate("xyzw"):
        out[f"orientation_{c}"] = q[:, j]
    return pd.DataFrame({"time": grid, **out})[list(FLIGHT_COLUMNS)]


def flights(n: int, seconds: float) -> list[pd.DataFrame]:
    out = []
    for p in sorted((ROOT / "data" / "raw" / "flights").glob("*.csv"), key=lambda p: p.stem):
        f = pd.read_csv(p)
        f = f[f["position_y"] != 0]   # no-fix ground tests
        f = f.iloc[np.r_[True, np.diff(f["time"].to_numpy()) > 0]]
        if len(f) and f["time"].iloc[-1] - f["time"].iloc[0] >= seconds:
            out.append(at_10_hz(f, seconds))
        if len(out) == n:
            return out
    raise SystemExit(f"fewer than {n} flights of {seconds:g} s in data/raw/flights "
                     "(dvc pull data.dvc)")


def tiny_model(root: Path) -> Path:
    from helpers import tiny_checkpoint
    from mlfst.config import as_dict, compose_config

    return tiny_checkpoint(as_dict(compose_config(conf_dir=ROOT / "conf")), root)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.partition("\n\n")[0])
    p.add_argument("--vehicles", type=int, default=20)
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--model", type=Path)
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        model = args.model or (ROOT / "models" / "model.ckpt")
        if not model.is_file():
            print("no models/model.ckpt: a tiny checkpoint trained on synthetic flights",
                  flush=True)
            model = tiny_model(out)
        tlogs = [write_tlog(f, out / f"sys{i + 1}.tlog", system=i + 1)
                 for i, f in enumerate(flights(args.vehicles, args.seconds))]
        want_rows = {f"sys{i + 1}": len(read_log(t).table) for i, t in enumerate(tlogs)}
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        err_path, out_path = out / "monitor.err", out / "monitor.jsonl"
        with open(err_path, "w") as err, open(out_path, "w") as lines:
            monitor = subprocess.Popen(
                [sys.executable, "-m", "mlfst.cli", "monitor", "--mavlink",
                 f"udpin:127.0.0.1:{port}", "--model", str(model), "--idle-timeout", "3"],
                cwd=ROOT, stdout=lines, stderr=err)
            while "listening on" not in err_path.read_text():
                if monitor.poll() is not None:
                    raise SystemExit(err_path.read_text())
                time.sleep(0.1)
            start = time.monotonic()
            sender = subprocess.run([sys.executable, str(ROOT / "tests" / "mavlink_sender.py"),
                                     f"127.0.0.1:{port}", *map(str, tlogs), "--speed", "1"],
                                    capture_output=True, text=True, check=True)
            took = time.monotonic() - start
            _, status, usage = os.wait4(monitor.pid, 0)
            monitor.returncode = os.waitstatus_to_exitcode(status)
        text = err_path.read_text()
        if monitor.returncode != 0:
            raise SystemExit(text)
        sent = {f"sys{k}": v for k, v in json.loads(sender.stdout).items()}
        got = {m[1]: (int(m[2]), int(m[3]), int(m[4])) for m in re.finditer(
            r"(sys\d+): (\d+) message\(s\) received, (\d+) lost \(MAVLink sequence gaps\), "
            r"(\d+) row\(s\)", text)}
        per = Counter(json.loads(line)["drone"] for line in out_path.read_text().splitlines())
    print(f"{args.vehicles} vehicles x {args.seconds:g} s at 10 Hz on one UDP link (loopback), "
          f"model {model.name}; sent in {took:.1f} s")
    print(f"{'vehicle':>8} {'sent':>6} {'received':>8} {'lost':>5} {'rows':>5} "
          f"{'file rows':>9} {'lines':>6}")
    for name in sorted(sent, key=lambda s: int(s[3:])):
        r = got.get(name, (0, 0, 0))
        print(f"{name:>8} {sent[name]:>6} {r[0]:>8} {r[1]:>5} {r[2]:>5} {want_rows[name]:>9} "
              f"{per[name]:>6}")
    total = [sum(v) for v in zip(*got.values(), strict=True)] if got else [0, 0, 0]
    n_sent = sum(sent.values())
    print(f"total: {n_sent} sent, {total[0]} received, {total[1]} lost ({n_sent - total[0]} "
          f"missing), {total[2]} rows of {sum(want_rows.values())}, {sum(per.values())} lines")
    cpu = usage.ru_utime + usage.ru_stime
    print(f"monitor CPU {cpu:.1f} s (user {usage.ru_utime:.1f}, system {usage.ru_stime:.1f}), "
          f"peak RSS {usage.ru_maxrss / 1024:.0f} MB; {os.cpu_count()} CPUs, load average "
          f"{' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(text.strip().splitlines()[-1])


if __name__ == "__main__":
    main()
