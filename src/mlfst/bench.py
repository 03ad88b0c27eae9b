"""`make bench`: each pipeline stage's wall time and peak memory, and training throughput.

Every stage is rerun through DVC (`dvc repro --force --single-item STAGE`, so dvc.lock stays
true), as a child process whose peak resident memory comes from wait4(). Results go to
reports/bench.json and are printed as a Markdown table for BENCHMARKS.md.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import time

from mlfst import atomic
from mlfst.cli import STAGES
from mlfst.paths import repo_root


def run_stage(stage: str) -> dict[str, float | str]:
    start = time.perf_counter()
    proc = subprocess.Popen(["dvc", "repro", "--force", "--single-item", stage], cwd=repo_root())
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - start
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"stage {stage} failed (exit {os.waitstatus_to_exitcode(status)})")
    # ru_maxrss is in KiB on Linux: the largest of the dvc process and the stage it ran
    return {"stage": stage, "wall_s": round(wall, 1), "peak_rss_mib": round(usage.ru_maxrss / 1024)}


def machine() -> str:
    return f"{platform.machine()}, {os.cpu_count()} CPU cores, Python {platform.python_version()}"


def main() -> int:
    rows = [run_stage(s) for s in STAGES]
    train = json.loads((repo_root() / "models" / "train.json").read_text())
    result = {"machine": machine(), "stages": rows,
              "train_windows_per_s": train["train_windows_per_s"], "epochs": train["epochs"],
              "total_wall_s": round(sum(float(r["wall_s"]) for r in rows), 1)}
    atomic.write_json(repo_root() / "reports" / "bench.json", result)
    print(f"\nMachine: {result['machine']}\n")
    print("| stage | wall (s) | peak RSS (MiB) |\n|---|---|---|")
    for r in rows:
        print(f"| {r['stage']} | {r['wall_s']} | {r['peak_rss_mib']} |")
    print(f"| total | {result['total_wall_s']} | |")
    print(f"\nTraining: {result['train_windows_per_s']} windows/s over {result['epochs']} epochs")
    return 0


if __name__ == "__main__":
    sys.exit(main())
