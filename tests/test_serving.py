"""The served model: `mlflow models serve` on loopback answers raw telemetry rows with the
numbers `mlfst monitor` gives for the same rows; the registry's champion / challenger aliases.
Real components: an MLflow sqlite store and registry, the `mlflow models serve` process."""

from __future__ import annotations

import contextlib
import io
import json
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import mlflow
import numpy as np
import pandas as pd
import pytest
import requests
from mlflow.tracking import MlflowClient

from mlfst.cli import main
from mlfst.evaluation.stages import registry
from mlfst.evaluation.stages.registry import Score, assign_alias, windows_fingerprint
from mlfst.model.module import load_model
from mlfst.monitor import serving
from mlfst.monitor.records import flat_record
from mlfst.paths import repo_root
from test_monitor import flight_csv
from test_monitor_replay import interleaved

MODEL = "models:/mlfst@champion"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def store(ckpt: Path, tmp_path_factory) -> tuple[Path, str]:
    """A project root whose mlflow.db holds the tiny model, served and registered @champion,
    as the evaluate stage logs it."""
    root = tmp_path_factory.mktemp("served")
    uri = f"sqlite:///{root / 'mlflow.db'}"
    client = MlflowClient(uri, registry_uri=uri)
    exp = client.create_experiment("t", artifact_location=(root / "mlartifacts").as_uri())
    module = load_model(ckpt)
    sample = np.random.default_rng(0).standard_normal(
        (8, module.hparams.ws, module.hparams.n_features)).astype(np.float32)
    # mlflow.set_*_uri also export MLFLOW_*_URI: None (unset) or what they were, afterwards
    before = [os.environ.get(k) for k in ("MLFLOW_TRACKING_URI", "MLFLOW_REGISTRY_URI")]
    mlflow.set_tracking_uri(uri)
    mlflow.set_registry_uri(uri)
    try:
        with mlflow.start_run(experiment_id=exp):
            info = serving.log_model(module, sample, "mlfst")
    finally:
        mlflow.set_tracking_uri(before[0])
        mlflow.set_registry_uri(before[1])
        for k, v in zip(("MLFLOW_TRACKING_URI", "MLFLOW_REGISTRY_URI"), before, strict=True):
            if v is None:
                os.environ.pop(k, None)
    version = str(info.registered_model_version)
    assert assign_alias(client, "mlfst", version, Score("test/fde_3s_m", 9.0, "w")) == "champion"
    return root, uri


class Server:
    """A `mlflow models serve` process; `url()` once it answers /ping."""

    def __init__(self, proc: subprocess.Popen, port: int, log: Path) -> None:
        self.proc, self.log, self.base = proc, log, f"http://127.0.0.1:{port}"
        self.up = False

    def url(self, timeout_s: float = 180.0) -> str:
        deadline = time.monotonic() + timeout_s
        while not self.up:
            if self.proc.poll() is not None:
                raise RuntimeError(f"mlflow models serve exited {self.proc.returncode}:\n"
                                   f"{self.log.read_text()[-3000:]}")
            with contextlib.suppress(requests.ConnectionError):
                self.up = requests.get(f"{self.base}/ping", timeout=2).status_code == 200
            if not self.up and time.monotonic() > deadline:
                raise RuntimeError(f"mlflow models serve did not answer /ping in {timeout_s} s:"
                                   f"\n{self.log.read_text()[-3000:]}")
            time.sleep(0.25)
        return self.base


@pytest.fixture(scope="module")
def server(store: tuple[Path, str]) -> Iterator[Server]:
    """`mlflow models serve -m models:/mlfst@champion --env-manager local` on a free loopback
    port, started here; tests compute what they expect while it starts."""
    root, uri = store
    port = free_port()
    # the store by the environment, as a user gives it; nothing else of this process's MLflow
    # settings
    env = {k: v for k, v in os.environ.items() if not k.startswith("MLFLOW_")}
    env.update(MLFLOW_TRACKING_URI=uri, OMP_NUM_THREADS="1", MKL_NUM_THREADS="1",
               PATH=f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}")
    log_path = root / "serve.log"
    with open(log_path, "w") as log:
        proc = subprocess.Popen(
            [str(Path(sys.executable).parent / "mlflow"), "models", "serve", "-m", MODEL,
             "--env-manager", "local", "-h", "127.0.0.1", "-p", str(port), "-w", "1"],
            env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    try:
        yield Server(proc, port, log_path)
    finally:
        # the server and the uvicorn it started: its own process group
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


@pytest.fixture
def project(store: tuple[Path, str], monkeypatch) -> Iterator[Path]:
    """The store's root as the project (where `mlfst monitor` finds its MLflow store)."""
    root, uri = store
    monkeypatch.setenv("MLFST_ROOT", str(root))
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    repo_root.cache_clear()
    yield root
    repo_root.cache_clear()


def monitor_cli(rows: pd.DataFrame, path: Path, capsys) -> list[dict[str, Any]]:
    """`mlfst monitor` on the rows (a CSV with the drone column) and the served model."""
    rows.to_csv(path, index=False)
    capsys.readouterr()
    assert main(["monitor", str(path), "--model", MODEL, "--speed", "0", "--threads", "1"]) == 0
    return [json.loads(line) for line in capsys.readouterr().out.splitlines()]


def post(url: str, payload: dict[str, Any]) -> requests.Response:
    return requests.post(f"{url}/invocations", json=payload, timeout=120)


@pytest.fixture(scope="module")
def fleet_rows(tmp_path_factory) -> pd.DataFrame:
    """Two drones' raw rows, interleaved in time, as a client would send them."""
    d = tmp_path_factory.mktemp("fleet")
    paths = {name: flight_csv(d / f"{name}.csv", seed=s, speed=sp)
             for name, s, sp in (("a", 41, 5.0), ("b", 42, 8.0))}
    return pd.read_csv(io.StringIO(interleaved(paths)), dtype={"drone": str})


@pytest.mark.slow
def test_served_model_answers_raw_rows_with_the_monitors_numbers(server: Server,
                                                                 project: Path,
                                                                 fleet_rows: pd.DataFrame,
                                                                 tmp_path: Path, capsys):
    records = monitor_cli(fleet_rows, tmp_path / "rows.csv", capsys)
    one = fleet_rows[fleet_rows["drone"] == "b"].head(300)
    records_one = monitor_cli(one, tmp_path / "one.csv", capsys)
    resp = post(server.url(), {"dataframe_split": fleet_rows.to_dict(orient="split",
                                                                      index=False)})
    assert resp.status_code == 200, resp.text
    served = resp.json()["predictions"]
    assert len(records) > 100 and {r["drone"] for r in records} == {"a", "b"}
    assert served == [flat_record(r) for r in records]
    # the flat layout, read back against the monitor's nested records
    first, later = served[0], served[200]
    rec = records[200]
    assert first["error_m_1s"] is None and later["error_m_1s"] == rec["error_m"]["1s"]
    assert later["pred_3s_lat"] == rec["pred"][2]["lat"] and later["pred_3s_t"] == rec["t"] + 3
    assert later["states_TURN"] == rec["states"]["TURN"] and later["on"] == rec["on"]
    # pandas "records" orient, one drone: that drone's records for those rows
    resp = post(server.url(), {"dataframe_records": one.to_dict(orient="records")})
    assert resp.status_code == 200, resp.text
    assert resp.json()["predictions"] == [flat_record(r) for r in records_one]


@pytest.mark.slow
def test_bad_rows_fail_the_request_naming_them(server: Server, fleet_rows: pd.DataFrame):
    rows = fleet_rows.head(200).copy()
    rows.loc[5, ["position_x", "position_y"]] = 0.0                  # no GPS fix
    resp = post(server.url(), {"dataframe_split": rows.to_dict(orient="split", index=False)})
    assert resp.status_code == 400
    message = resp.json()["message"]
    assert "row 5: no GPS fix" in message, message
    resp = post(server.url(), {"dataframe_split": rows.drop(columns="battery_current").to_dict(
        orient="split", index=False)})
    assert resp.status_code == 400 and "battery_current" in resp.json()["message"]


def test_monitor_frame_names_a_row_whose_time_goes_back(ckpt: Path,
                                                        fleet_rows: pd.DataFrame):
    from mlfst.monitor.backends import load_predictor
    from mlfst.monitor.fleet import Monitor

    rows = fleet_rows[fleet_rows["drone"] == "a"].head(100).reset_index(drop=True)
    rows.loc[50, "time"] = rows.loc[10, "time"]
    with pytest.raises(ValueError, match=r"row 50: time .* is not after drone a's previous row"):
        serving.monitor_frame(Monitor(load_predictor(str(ckpt), threads=1)), rows)


# the registry's aliases


@pytest.mark.slow   # its fixture logs and registers the served model (about 30 s in the fast tier)
def test_a_better_model_becomes_champion_a_worse_one_challenger(store: tuple[Path, str],
                                                                tmp_path: Path):
    _, uri = store  # a registry of its own, in the same store (a fresh one takes seconds)
    client = MlflowClient(uri, registry_uri=uri)
    client.create_registered_model("m")

    def version() -> str:
        return client.create_model_version("m", (tmp_path / "model").as_uri()).version

    def alias(name: str) -> str:
        return client.get_model_version_by_alias("m", name).version

    w = "0123456789abcdef"
    v1, v2, v3, v4, v5 = (version() for _ in range(5))
    assert assign_alias(client, "m", v1, Score("test/fde_3s_m", 10.0, w)) == "champion"
    assert assign_alias(client, "m", v2, Score("test/fde_3s_m", 12.0, w)) == "challenger"
    assert (alias("champion"), alias("challenger")) == (v1, v2)
    assert assign_alias(client, "m", v3, Score("test/fde_3s_m", 8.0, w)) == "champion"
    assert (alias("champion"), alias("challenger")) == (v3, v2)
    assert assign_alias(client, "m", v4, Score("test/fde_3s_m", 8.0, w)) == "challenger"  # a tie
    # better, but on other test windows: not comparable, so not promoted
    assert assign_alias(client, "m", v5, Score("test/fde_3s_m", 1.0, "fedcba9876543210")) == \
        "challenger"
    assert (alias("champion"), alias("challenger")) == (v3, v5)
    tags = client.get_model_version("m", v5).tags
    assert "not comparable" in tags[registry.REASON_TAG] and tags[registry.SCORE_TAG] == "1.0"
    assert registry.version_score(client, "m", v3) == Score("test/fde_3s_m", 8.0, w)


def test_windows_fingerprint_is_the_windows_and_their_truth():
    flights = np.array([3, 3, 7])
    true = np.arange(9, dtype=float).reshape(3, 3) * 0.7
    fp = windows_fingerprint(flights, true)
    assert fp == windows_fingerprint(flights.copy(), true + 1e-9)   # float noise
    assert fp != windows_fingerprint(np.array([3, 7, 7]), true)       # other flights
    assert fp != windows_fingerprint(flights, true[[1, 0, 2]])        # other windows
    assert fp != windows_fingerprint(flights[:2], true[:2])


def test_flat_record_follows_what_a_record_holds():
    """A field added to the records (a per-horizon radius or state, an alert) becomes a column
    of the served rows without a change to the flattening."""
    record = {"drone": "a", "t": 1.5, "states": {"TURN": 0.7}, "on": ["TURN"],
              "pred": [{"in_s": 1, "t": 2.5, "lat": 40.1, "radius_m": 0.8,
                        "states": {"TURN": 0.6}},
                       {"in_s": 2.5, "t": 4.0, "lat": 40.2, "radius_m": 1.9,
                        "states": {"TURN": 0.4}}],
              "error_m": {"1s": None}, "alert": {"error_m": 3.0, "in_s": 1}}
    assert flat_record(record) == {
        "drone": "a", "t": 1.5, "states_TURN": 0.7, "on": ["TURN"],
        "pred_1s_t": 2.5, "pred_1s_lat": 40.1, "pred_1s_radius_m": 0.8,
        "pred_1s_states_TURN": 0.6, "pred_2.5s_t": 4.0, "pred_2.5s_lat": 40.2,
        "pred_2.5s_radius_m": 1.9, "pred_2.5s_states_TURN": 0.4, "error_m_1s": None,
        "alert_error_m": 3.0, "alert_in_s": 1}
