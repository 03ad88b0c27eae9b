"""`make bench`: each pipeline stage's wall time and peak memory, and training throughput.

Every stage records its own wall time and peak resident memory in reports/stage_times/ when it
runs (see `mlfst.cli`). This reruns the whole pipeline through DVC (`dvc repro --force`, so
dvc.lock stays true), then collects those records and the training throughput into
reports/bench.json and prints them as a Markdown table for BENCHMARKS.md. With `--collect`, it
only collects what the last run recorded (e.g. after `make repro`).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time

from mlfst import atomic
from mlfst.cli import STAGES
from mlfst.paths import repo_root


def machine() -> str:
    return f"{platform.machine()}, {os.cpu_count()} CPU cores, Python {platform.python_version()}"


def collect() -> dict:
    times = repo_root() / "reports" / "stage_times"
    rows = [json.loads((times / f"{s}.json").read_text()) for s in STAGES]
    train = json.loads((repo_root() / "models" / "train.json").read_text())
    return {"machine": machine(), "stages": rows,
            "train_windows_per_s": train["train_windows_per_s"], "epochs": train["epochs"],
            "total_stage_s": round(sum(float(r["wall_s"]) for r in rows), 1)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m mlfst.bench", description=__doc__)
    parser.add_argument("--collect", action="store_true", help="do not rerun; collect only")
    args = parser.parse_args(argv)
    if not args.collect:
        start = time.perf_counter()
        subprocess.run(["dvc", "repro", "--force"], cwd=repo_root(), check=True)
        print(f"dvc repro --force: {time.perf_counter() - start:.0f} s")
    result = collect()
    atomic.write_json(repo_root() / "reports" / "bench.json", result)
    print(f"\nMachine: {result['machine']}\n")
    print("| stage | wall (s) | peak RSS (MiB) |\n|---|---|---|")
    for r in result["stages"]:
        print(f"| {r['stage']} | {r['wall_s']} | {r['peak_rss_mib']} |")
    print(f"| all stages | {result['total_stage_s']} | |")
    print(f"\nTraining: {result['train_windows_per_s']} windows/s over {result['epochs']} epochs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
