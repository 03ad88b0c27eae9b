"""The monitor as an MLflow model: raw telemetry rows in, the monitor's records out.

`MonitorModel` is a pyfunc. Its input is a DataFrame of CMU per-flight rows (the
FLIGHT_COLUMNS) with a `drone` column (and optionally `ground_alt`, each drone's ground altitude;
other columns are ignored), one or many drones, in arrival order; its output has one
row per drone and 10 Hz step whose window is full: the records `mlfst monitor` writes for those
rows, flattened (`records.flat_record`: `states_TURN`, `pred_3s_lat`, `error_m_1s`, ...). Every
request is one stream through a fresh `Monitor`, so a drone's track starts with the request.
The network inside is the one `mlfst monitor --model models:/...` runs (`backends`), so the
served numbers are the monitor's.

The evaluate stage logs it (`log_model`) and registers it; `mlflow models serve -m
models:/mlfst@champion --env-manager local` answers HTTP requests with it.
"""

from __future__ import annotations

import json
import tempfile
import warnings
from pathlib import Path
from typing import Any

import mlflow
import numpy as np
import pandas as pd
import torch
from mlflow.exceptions import MlflowException
from mlflow.models import ModelSignature, infer_signature
from mlflow.protos.databricks_pb2 import INVALID_PARAMETER_VALUE
from mlflow.types import ColSpec, Schema

from mlfst.data.reader import GROUND_COLUMN
from mlfst.data.schema import FLIGHT_COLUMNS, DataError
from mlfst.model.export import META_FILE, ModelMeta
from mlfst.model.module import MLFSTModule
from mlfst.monitor.backends import torch_predictor
from mlfst.monitor.fleet import Monitor
from mlfst.monitor.records import flat_record
from mlfst.monitor.rows import table_rows

ID_COLUMN = "drone"
NETWORK, META = "network", "meta"   # the pyfunc's artifacts: the torch model, its metadata
INPUT_SCHEMA = Schema([ColSpec("string", ID_COLUMN),
                       *(ColSpec("double", c) for c in FLIGHT_COLUMNS),
                       ColSpec("double", GROUND_COLUMN, required=False)])
MAX_REPORTED = 20  # bad rows named in one error


class MonitorModel(mlflow.pyfunc.PythonModel):
    """`mlfst monitor` over one request's rows; see the module docstring."""

    def load_context(self, context: Any) -> None:
        self.net = mlflow.pytorch.load_model(context.artifacts[NETWORK], map_location="cpu")
        self.meta = ModelMeta.from_dict(json.loads(Path(context.artifacts[META]).read_text()))
        self.predictor = torch_predictor(self.net, self.meta, "mlflow pyfunc")

    def predict(self, context: Any, model_input: pd.DataFrame,
                params: dict[str, Any] | None = None) -> pd.DataFrame:
        try:
            return monitor_frame(Monitor(self.predictor), model_input)
        except DataError as exc:
            # an MlflowException is answered with its message (HTTP 400); others generically
            raise MlflowException(str(exc), error_code=INVALID_PARAMETER_VALUE) from exc


def monitor_frame(monitor: Monitor, rows: pd.DataFrame, source: str = "request",
                  ) -> pd.DataFrame:
    """The monitor's records for a table of rows, one flat row each (missing values None).

    A bad row (not a finite number, no GPS fix, time not after its drone's previous row, ...)
    fails the whole request with a DataError naming it: a request has no stderr where the
    monitor's "skipped" could go.
    """
    batch, bad = table_rows(rows, source, ID_COLUMN)
    if GROUND_COLUMN in rows:  # each drone's ground altitude: its first finite one
        ground = pd.to_numeric(rows[GROUND_COLUMN], errors="coerce")
        for drone, alt in zip(rows[ID_COLUMN], ground, strict=True):
            if alt == alt and drone is not None and drone == drone:
                monitor.checks.grounds.setdefault(str(drone).strip(), float(alt))
    # the good rows through the monitor even when some are bad, so that the error names every
    # bad row, those its checks from the drone's state find too
    records, later = monitor.push(batch)
    bad = bad + later
    if bad:
        listed = "; ".join(f"row {i}: {why}" for i, why in sorted(bad)[:MAX_REPORTED])
        more = f" (and {len(bad) - MAX_REPORTED} more)" if len(bad) > MAX_REPORTED else ""
        raise DataError(source, f"{len(bad)} bad row(s), rows numbered from 0: {listed}{more}")
    frame = pd.DataFrame([flat_record(r) for r in records])
    # JSON null rather than NaN (which strict JSON readers refuse) where a value is missing
    gaps = [c for c in frame.columns if frame[c].isna().any()]
    for c in gaps:
        frame[c] = frame[c].astype(object).where(frame[c].notna(), None)
    return frame


def log_model(module: MLFSTModule, sample_x: np.ndarray, registered_model: str | None = None,
              ) -> Any:
    """The served model into the active MLflow run as "model", registered by name.

    Inside: the exportable network as an MLflow torch model (a torch.export program; the
    sample windows trace it) and its metadata (scaler, config) as mlfst_model.json.
    """
    exported = module.exportable()
    with torch.no_grad():
        sample_out = exported(torch.from_numpy(sample_x)).numpy()
    torch_req = f"torch=={torch.__version__.split('+')[0]}"
    with tempfile.TemporaryDirectory() as tmp, warnings.catch_warnings():
        # MLflow's torch.export of nn.LSTM notes its flat weights; harmless
        warnings.filterwarnings("ignore", message="The tensor attributes .* during export")
        # an example of raw rows would have to be a whole window long to show any output
        warnings.filterwarnings("ignore", message=".*input example was not provided")
        net_dir, meta_file = Path(tmp) / NETWORK, Path(tmp) / META_FILE
        mlflow.pytorch.save_model(exported, net_dir,
                                  signature=infer_signature(sample_x, sample_out),
                                  input_example=sample_x, pip_requirements=[torch_req])
        meta_file.write_text(json.dumps(ModelMeta.from_module(module).to_dict()))
        # the model's code is this package: serve it from the project's environment
        # (`--env-manager local`), where mlfst is installed
        return mlflow.pyfunc.log_model(
            name="model", python_model=MonitorModel(),
            artifacts={NETWORK: str(net_dir), META: str(meta_file)},
            signature=ModelSignature(inputs=INPUT_SCHEMA), registered_model_name=registered_model,
            pip_requirements=[torch_req, f"mlflow=={mlflow.__version__}"])
