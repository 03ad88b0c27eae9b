"""The monitor's pipelined push (`backends.ForwardPipe`): a push big enough is cut into chunks
whose forward passes run on a worker thread while the monitor makes the records of the ones
before.
The lines, records, messages and their order must be those of the plain push (every window in
one forward pass), and every line of a push must be made before it returns."""

from __future__ import annotations

import io
import threading
from pathlib import Path

import numpy as np
import pytest

from helpers import HS, HZ, WS
from mlfst.bench_monitor import HEADER, telemetry
from mlfst.model.export import ModelMeta
from mlfst.monitor.backends import (
    CHUNK,
    ForwardPipe,
    Predictor,
    chunks,
    load_predictor,
    same_in_chunks,
)
from mlfst.monitor.fleet import Monitor
from mlfst.monitor.stream import StreamRun, open_monitor, run_stream
from test_monitor import RAW, Echo, fleet_rows, neutral_scaling, unit_regions
from test_monitor_replay import fleet_text


def echo_meta(cfg: dict) -> ModelMeta:
    features = cfg["windows"]["features"]
    return ModelMeta(WS, HS, HZ, "cv_residual", 0.5, len(features), neutral_scaling(features),
                     cfg, anticipate_s=(1.0, 3.0), regions=unit_regions(2.0))


def monitor(predictor: Predictor, chunk: int | None, **kw) -> Monitor:
    """A monitor whose pushes run whole (chunk None) or in chunks of `chunk` windows."""
    return Monitor(predictor, **kw, chunk=chunk)


def test_chunks_start_at_multiples_of_the_size_and_the_last_takes_the_rest():
    assert chunks(1000, 256) == [(0, 256), (256, 512), (512, 768), (768, 1000)]
    assert chunks(1100, 256) == [(0, 256), (256, 512), (512, 768), (768, 1100)]
    assert chunks(300, 256) == [(0, 300)]
    assert chunks(5, 256) == [(0, 5)]


def test_a_fleet_pushed_in_chunks_gives_the_records_and_messages_of_one_pass(cfg):
    # every drone has many windows in the one push, so a drone's later steps are scored in a
    # later chunk against what an earlier chunk predicted
    meta, rows = echo_meta(cfg), fleet_rows(4)
    kw = {"alert_m": 1.0, "alert": True}
    runs = {}
    for chunk in (None, 64, 100):
        m = monitor(Predictor(Echo(HS, 2), meta, "echo", "t", chunkable=True), chunk, **kw)
        text, steps, bad = m.push_lines(rows[:1500])
        records, more = m.push(rows[1500:])
        runs[chunk] = (text, steps.slots.tolist(), bad, records, more, m.warnings)
        assert (m._pipe._same is True) == (chunk is not None)
    assert runs[64] == runs[None] and runs[100] == runs[None]
    text, _, bad, records, *_ = runs[None]
    assert text.count(b"\n") > 1000 and b'"alert"' in text and len(bad) == 1
    assert any("alert" in r for r in records)


def test_a_network_that_depends_on_the_batch_runs_every_push_whole(cfg):
    sizes: list[int] = []

    def batchy(x: np.ndarray) -> np.ndarray:
        sizes.append(len(x))
        return Echo(HS, 2)(x) + np.float32(len(x) * 1e-3)

    m, rows = monitor(Predictor(batchy, echo_meta(cfg), "batchy", "t", chunkable=True), 64), \
        fleet_rows(2)
    m.push(rows[:800])
    assert m._pipe._same is False   # the check found other bits in chunks
    checked = len(sizes)
    sizes.clear()
    m.push(rows[800:])
    assert len(sizes) == 1 and sizes[0] > 64 and checked > 1


def test_the_check_cuts_its_windows_as_the_pipe_cuts_a_push(cfg):
    on_worker: list[int] = []
    main = threading.get_ident()

    def net(x: np.ndarray) -> np.ndarray:
        if threading.get_ident() != main:
            on_worker.append(len(x))
        return Echo(HS, 2)(x)

    pipe = ForwardPipe(Predictor(net, echo_meta(cfg), "echo", "t", chunkable=True), 64)
    assert same_in_chunks(pipe, 800)
    # chunks of 64, the last taking the rest (at most 1.5 chunks), never the default 256
    assert on_worker and all(len_ <= 96 for len_ in on_worker)


def test_the_worker_runs_the_network_after_entering_its_thread_settings(cfg):
    entered: set[int] = set()
    ran: set[int] = set()

    def net(x: np.ndarray) -> np.ndarray:
        ran.add(threading.get_ident())
        return Echo(HS, 2)(x)

    predictor = Predictor(net, echo_meta(cfg), "echo", "t",
                          lambda: entered.add(threading.get_ident()), chunkable=True)
    monitor(predictor, 64).push(fleet_rows(2))
    assert len(entered) == 1 and entered < ran   # the worker, and this thread (whole check)


def test_pushes_run_whole_by_default_and_stand_in_networks_always(cfg):
    real = Predictor(Echo(HS, 2), echo_meta(cfg), "echo", "t", chunkable=True)
    assert Monitor(real)._pipe.cuts(5000) is None
    stand_in = Predictor(Echo(HS, 2), echo_meta(cfg), "echo", "t")
    assert Monitor(stand_in, chunk=64)._pipe.cuts(5000) is None
    assert Monitor(real, chunk=64)._pipe.cuts(200) == [(0, 64), (64, 128), (128, 200)]


def tick_stream(predictor: Predictor, chunk: int | None, ticks: list[list[str]], per: int,
                ) -> tuple[str, str, list[int]]:
    """The bench's fleet through the stream path, `per` ticks a feed: the lines, the messages
    and the number of lines out after each feed."""
    out, err = io.StringIO(), io.StringIO()
    run = StreamRun(monitor(predictor, chunk, alert=True), out, err, "fleet")
    run.feed([",".join(HEADER)])
    written = []
    for i in range(0, len(ticks), per):
        run.feed([line for tick in ticks[i:i + per] for line in tick])
        written.append(out.getvalue().count("\n"))
        assert written[-1] == run.summary.steps   # written before feed returned
    if chunk is not None and not run.monitor._pipe._same:
        pytest.skip("this machine's math library gives a window other bits in a smaller batch: "
                    "the monitor runs every push whole here")
    return out.getvalue(), err.getvalue(), written


def test_a_trained_network_in_chunks_gives_the_lines_of_one_pass_tick_by_tick_and_backlogged(
        ckpt: Path):
    predictor = load_predictor(str(ckpt), threads=1)
    ticks = telemetry(150, WS + 12, seed=5)
    for per in (1, 5):
        plain = tick_stream(predictor, None, ticks, per)
        assert tick_stream(predictor, 64, ticks, per) == plain
        assert plain[2][-1] == 150 * 13 and "alert" in plain[0]


def test_the_check_runs_the_chunks_on_the_worker_at_the_push_size(ckpt: Path):
    predictor = load_predictor(str(ckpt), threads=1)
    pipe = ForwardPipe(predictor)
    same = same_in_chunks(pipe, 1000)
    assert pipe._pool is not None   # the chunks ran on the worker, as a push's do
    if not same:
        pytest.skip("this machine's math library gives a window other bits in a smaller batch")


@pytest.mark.realdata
@pytest.mark.skipif(not (RAW / "10.csv").exists(), reason="data/raw is absent: `dvc pull`")
def test_two_real_flights_in_chunks_give_the_lines_of_one_pass(ckpt: Path):
    text = fleet_text([RAW / "10.csv", RAW / "100.csv"])
    predictor = load_predictor(str(ckpt), threads=1)
    got = {}
    for chunk in (None, 32):
        out, err = io.StringIO(), io.StringIO()
        m = monitor(predictor, chunk, alert=True)
        run_stream(io.BytesIO(text.encode()), out, err, m, "fleet")
        got[chunk] = out.getvalue(), err.getvalue()
        if chunk is not None and not m._pipe._same:
            pytest.skip("other bits in chunks on this machine")
    assert got[32] == got[None] and got[None][0].count("\n") > 2000


def test_mlfst_monitor_runs_a_fleet_s_pushes_in_chunks(ckpt: Path):
    pipe = open_monitor(str(ckpt))._pipe
    assert pipe.size == CHUNK and pipe._same is None   # checked at its first big push
