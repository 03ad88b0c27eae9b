"""`make bench-monitor`: how fast `mlfst monitor` is, per drone and for a fleet.

Per-step latency (p50, p99) for one drone, and throughput for 10, 100 and 1000 drones at once
(all drones' windows in one forward pass per step), for the torch and onnxruntime backends in
fp32, torch in bfloat16 and onnxruntime with int8 weights, at 1 and 2 inference threads. A
step is the whole path of one 10 Hz telemetry row per drone, the code `mlfst monitor -` runs
(`monitor.stream.StreamRun.feed`): CSV parsing, resampling, ENU, scaling, the forward pass,
conversion back to lat/lon and the JSON lines, written to a stream that drops them; a push of
many windows in chunks whose forward passes run on a worker thread, as `mlfst monitor` runs it
(`--chunk 0`: in one forward pass, as before 2026-12-23). A fleet "keeps up" when it is
processed faster than 10 windows per drone per second.

The model is models/model.ckpt when present, else an untrained one of the default size (speed
does not depend on training); a model without calibrated regions gets unit ones, so that every
line carries its radii and anticipated states as a trained model's do (speed does not depend on
their values). Results go to reports/bench_monitor.json and are printed as a Markdown table.
"""

from __future__ import annotations

import argparse
import gc
import io
import os
import platform
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np
import pymap3d
import torch
from scipy.spatial.transform import Rotation

from mlfst import atomic
from mlfst.data.schema import FLIGHT_COLUMNS
from mlfst.data.windows import Scaling
from mlfst.kinematics import channels_for
from mlfst.model.export import ModelMeta, export_net_onnx
from mlfst.model.module import MLFSTModule
from mlfst.monitor.backends import CHUNK, Predictor, onnx_predictor, torch_predictor
from mlfst.monitor.fleet import Monitor
from mlfst.monitor.stream import StreamRun
from mlfst.paths import resolve
from mlfst.regions import LEVELS, Groups, Regions

ORIGIN = (40.4590233, -79.7827988, 267.9)
HEADER = ["drone", *FLIGHT_COLUMNS]


def default_module() -> MLFSTModule:
    """An untrained MLF-ST module of the configured model and size, with a neutral scaler."""
    from mlfst.config import as_dict, compose_config

    cfg = as_dict(compose_config())
    w = cfg["windows"]
    hs, features, frame = int(w["hs"]), list(w["features"]), str(w["frame"])
    n = len(features)
    scaling = Scaling(features, channels_for(features, frame), frame, [0.0] * n, [1.0] * n,
                      [0.0] * 3 * hs, [1.0] * 3 * hs)
    torch.manual_seed(0)
    return MLFSTModule.from_config(cfg, scaling).eval()


def load_module(model: str | None) -> tuple[MLFSTModule, str]:
    from mlfst.model.module import load_model

    path = Path(model) if model else resolve("models/model.ckpt")
    if path.exists():
        module, source = load_model(path), str(path)
    else:
        module, source = default_module(), "untrained, default size (no models/model.ckpt)"
    if module.regions is None:
        hs, groups = int(module.hparams.hs), Groups()
        # per cell, as calibrated regions are: the monitor looks each window's cell up
        module.with_regions(Regions(LEVELS, np.ones((len(LEVELS), hs)),
                                    np.ones((len(LEVELS), groups.n, hs)), groups))
        source += "; unit regions (uncalibrated)"
    return module, source


def telemetry(n_drones: int, n_steps: int, seed: int = 0) -> list[list[str]]:
    """CSV lines, one list per 10 Hz step with a row per drone: each drone on its own circle."""
    rng = np.random.default_rng(seed)
    phase, radius = rng.uniform(0, 2 * np.pi, n_drones), rng.uniform(30, 200, n_drones)
    omega = rng.uniform(0.02, 0.1, n_drones) * rng.choice([-1, 1], n_drones)
    out = []
    for j in range(n_steps):
        t = j / 10
        a = phase + omega * t
        e, n, u = radius * np.cos(a), radius * np.sin(a), 25 + 0.5 * np.sin(0.3 * t) + 0 * a
        lat, lon, alt = pymap3d.enu2geodetic(e, n, u, *ORIGIN)
        heading = a + np.sign(omega) * np.pi / 2
        rot = Rotation.from_euler("z", (heading - np.pi / 2)[:, None])
        speed = radius * np.abs(omega)
        v_body = rot.inv().apply(np.column_stack([speed * np.cos(heading),
                                                  speed * np.sin(heading), 0 * a]))
        q = rot.as_quat()
        rows = []
        for d in range(n_drones):
            values = {"time": t, "wind_speed": 2.0, "wind_angle": 130.0,
                      "battery_voltage": 24.0 - 1e-4 * j, "battery_current": 20.0,
                      "position_x": lon[d], "position_y": lat[d], "position_z": alt[d],
                      "orientation_x": q[d, 0], "orientation_y": q[d, 1],
                      "orientation_z": q[d, 2], "orientation_w": q[d, 3],
                      "velocity_x": v_body[d, 0], "velocity_y": v_body[d, 1],
                      "velocity_z": v_body[d, 2], "angular_x": 0.0, "angular_y": 0.0,
                      "angular_z": omega[d], "linear_acceleration_x": 0.0,
                      "linear_acceleration_y": 0.0, "linear_acceleration_z": -9.81}
            rows.append(",".join([f"d{d}", *(repr(float(values[c])) for c in FLIGHT_COLUMNS)]))
        out.append(rows)
    return out


class Discard(io.TextIOBase):
    """Where the JSON lines go: written (made, decoded, handed over) and dropped."""

    def write(self, s: str) -> int:
        return len(s)


class StartWarningOnce(io.TextIOBase):
    """The bench's stderr: every simulated drone starts in the air, so the monitor warns once per
    drone and stream that its origin may be above the ground (`monitor.checks.StartCheck`);
    that warning is passed on the first time only, every other line as it comes."""

    PHRASE = "stream starts with the motors lifting"

    def __init__(self, err: IO[str]) -> None:
        self.err, self.pending, self.shown, self.repeats = err, "", False, 0

    def write(self, s: str) -> int:
        self.pending += s
        *lines, self.pending = self.pending.split("\n")
        for line in lines:
            if self.PHRASE not in line:
                self.err.write(line + "\n")
            elif not self.shown:
                self.shown = True
                self.err.write(line + " (said once here: the bench's drones all start in the "
                               "air)\n")
            else:
                self.repeats += 1
        return len(s)

    def flush(self) -> None:
        self.err.flush()


def stream(predictor: Predictor, err: IO[str] | None = None, chunk: int | None = None,
           ) -> StreamRun:
    """A monitor on a CSV stream whose header has been read; its warnings go to err
    (default stderr); `chunk`: its pushes in chunks, forward passes on a worker thread."""
    run = StreamRun(Monitor(predictor, chunk=chunk), Discard(),
                    sys.stderr if err is None else err, "bench")
    run.feed([",".join(HEADER)])
    return run


def step(run: StreamRun, lines: Sequence[str]) -> int:
    """One step of the monitor's whole path; returns the number of JSON lines written."""
    before = run.summary.steps
    run.feed(lines)
    return run.summary.steps - before


def latency(predictor: Predictor, n_steps: int, err: IO[str] | None = None
            ) -> dict[str, float]:
    """p50 / p99 of one drone's step, in ms, once its window is full."""
    ws = predictor.meta.ws
    ticks = telemetry(1, ws + 20 + n_steps, seed=1)
    run = stream(predictor, err)
    for lines in ticks[:ws + 20]:
        step(run, lines)
    times = []
    for lines in ticks[ws + 20:]:
        start = time.perf_counter()
        step(run, lines)
        times.append(time.perf_counter() - start)
    ms = np.array(times) * 1e3
    return {"p50_ms": round(float(np.percentile(ms, 50)), 3),
            "p99_ms": round(float(np.percentile(ms, 99)), 3)}


def throughput(predictor: Predictor, n_drones: int, seconds: float,
               err: IO[str] | None = None, chunk: int | None = None) -> dict[str, float]:
    """Windows per second with every drone stepping together; the model's share alone too."""
    ws = predictor.meta.ws
    warm = ws + 2
    run = stream(predictor, err, chunk)
    ticks = telemetry(n_drones, warm + 1, seed=2)
    for lines in ticks[:warm]:
        step(run, lines)
    # estimate the steps that fill `seconds`, then generate (untimed) and run that many
    start = time.perf_counter()
    step(run, ticks[warm])
    per_step = time.perf_counter() - start
    n = int(min(400, max(3, seconds / max(per_step, 1e-6))))
    more = telemetry(n_drones, warm + 1 + n, seed=2)[warm + 1:]
    windows, times = 0, []
    for lines in more:
        start = time.perf_counter()
        windows += step(run, lines)
        times.append(time.perf_counter() - start)
    rate = windows / sum(times)
    # on a shared machine a few steps stall behind other processes: the median step says what
    # the monitor itself does
    median_rate = n_drones / float(np.median(times))
    x = np.random.default_rng(0).standard_normal(
        (n_drones, ws, predictor.meta.n_features)).astype(np.float32)
    predictor.run(x)
    reps, start = max(1, n // 2), time.perf_counter()
    for _ in range(reps):
        predictor.run(x)
    model_rate = n_drones * reps / (time.perf_counter() - start)
    return {"windows_per_s": round(rate, 1), "windows_per_s_median_step": round(median_rate, 1),
            "model_windows_per_s": round(model_rate, 1),
            "steps_timed": n, "keeps_up_10hz": bool(rate >= 10 * n_drones)}


def predictors(module: MLFSTModule, backends: Sequence[str], threads: int, tmp: Path,
               ) -> dict[str, Predictor]:
    meta = ModelMeta.from_module(module)
    out = {}
    for b in backends:
        if b in ("torch", "torch-bf16"):
            out[b] = torch_predictor(module.exportable(), meta, "bench", threads,
                                     bf16=b.endswith("bf16"))
        elif b in ("onnxruntime", "onnxruntime-int8"):
            path = tmp / f"{b}.onnx"
            if not path.exists():
                export_net_onnx(module.exportable(), meta, path, quantize=b.endswith("int8"))
            out[b] = onnx_predictor(path, threads)
        else:
            raise ValueError(f"unknown backend {b!r}")
    return out


def deviation(module: MLFSTModule, backends: Sequence[str], tmp: Path) -> dict[str, Any]:
    """How far reduced precision moves the outputs from fp32 torch, on random windows."""
    meta = ModelMeta.from_module(module)
    x = np.random.default_rng(3).standard_normal((256, meta.ws, meta.n_features)).astype(
        np.float32)
    runs = predictors(module, ["torch", *backends], 1, tmp)
    ref = runs.pop("torch").run(x)
    # the output's blocks (`ExportedMLFST`): probabilities at t, trajectory metres, anticipated
    # probabilities, spread metres
    n, a0 = 5, 5 + 3 * meta.hs
    a1 = a0 + n * len(meta.anticipate_s)
    prob = np.r_[0:n, a0:a1]
    metres = np.r_[n:a0, a1:meta.output_width]
    out = {}
    for name, p in runs.items():
        d = np.abs(p.run(x) - ref)
        out[name] = {"max_abs_prob": round(float(d[:, prob].max()), 5),
                     "max_abs_m": round(float(d[:, metres].max()), 4)}
    return out


def machine() -> str:
    load = ", ".join(f"{v:.1f}" for v in os.getloadavg())
    return (f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPU cores, "
            f"Python {platform.python_version()}, torch {torch.__version__}, load average "
            f"{load} at start")


def markdown(result: dict[str, Any]) -> str:
    """Windows per second and, in brackets, how many times real time (10 Hz per drone) that is:
    1x or more keeps up."""
    drones = result["drones"]
    head = ("| backend | threads | 1 drone p50 (ms) | p99 (ms) | "
            + " | ".join(f"{n} drones: win/s (x real time)" for n in drones)
            + f" | model only, batch {drones[-1]} (win/s) |")
    lines = [head, "|" + "---|" * (4 + len(drones) + 1)]
    for r in result["rows"]:
        tp = r["throughput"]
        rates = [tp[str(n)]["windows_per_s"] for n in drones]
        cells = [f"{v:.0f} ({v / (10 * n):.2g}x)" for v, n in zip(rates, drones, strict=True)]
        lines.append(f"| {r['backend']} | {r['threads']} | {r['latency']['p50_ms']} | "
                     f"{r['latency']['p99_ms']} | " + " | ".join(cells)
                     + f" | {tp[str(drones[-1])]['model_windows_per_s']:.0f} |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m mlfst.bench_monitor", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--model", help="checkpoint (default models/model.ckpt, else untrained)")
    ap.add_argument("--backends", nargs="+",
                    default=["torch", "torch-bf16", "onnxruntime", "onnxruntime-int8"])
    ap.add_argument("--threads", nargs="+", type=int, default=[1, 2])
    ap.add_argument("--drones", nargs="+", type=int, default=[10, 100, 1000])
    ap.add_argument("--steps", type=int, default=1000, help="latency steps per backend")
    ap.add_argument("--seconds", type=float, default=3.0, help="per throughput figure")
    ap.add_argument("--chunk", type=int, default=CHUNK,
                    help="the monitor's pushes in chunks of this many windows, their forward "
                         f"passes on a worker thread (backends.ForwardPipe; default {CHUNK}, "
                         "as `mlfst monitor` runs); 0: every push in one forward pass")
    ap.add_argument("--out", default="reports/bench_monitor.json")
    args = ap.parse_args(argv)
    module, source = load_module(args.model)
    hp = module.hparams
    result: dict[str, Any] = {
        "machine": machine(), "model": source,
        "size": {"ws": hp.ws, "hs": hp.hs, "features": hp.n_features, "net": dict(hp.net)},
        "drones": args.drones, "chunk": args.chunk, "rows": []}
    print(f"model: {source}", file=sys.stderr)
    err = StartWarningOnce(sys.stderr)
    gc.freeze()  # as `mlfst monitor` does once its model is loaded
    with tempfile.TemporaryDirectory() as tmp:
        for threads in args.threads:
            for name, pred in predictors(module, args.backends, threads, Path(tmp)).items():
                print(f"{name}, {threads} thread(s) ...", file=sys.stderr, flush=True)
                row = {"backend": name, "threads": threads,
                       "latency": latency(pred, args.steps, err),
                       "throughput": {str(n): throughput(pred, n, args.seconds, err,
                                                         args.chunk or None)
                                      for n in args.drones}}
                result["rows"].append(row)
        reduced = [b for b in args.backends if b.endswith(("int8", "bf16"))]
        result["deviation_from_torch_fp32"] = deviation(module, reduced, Path(tmp))
    atomic.write_json(resolve(args.out), result)
    net = ", ".join(f"{k} {v}" for k, v in dict(hp.net).items())
    print(f"\nMachine: {result['machine']}\nModel: {source}, ws {hp.ws}, {net}\n")
    print(markdown(result))
    for name, d in result["deviation_from_torch_fp32"].items():
        print(f"\n{name}: outputs within {d['max_abs_prob']} in probability and "
              f"{d['max_abs_m']} m of torch fp32 (256 random windows).")
    return 0


if __name__ == "__main__":
    sys.exit(main())
