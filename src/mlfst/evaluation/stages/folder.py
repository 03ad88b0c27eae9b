"""`mlfst evaluate --flights FOLDER`: a trained model and the baselines on any folder of
CMU-format flights, prepared and labelled with the configuration the model was trained with;
the table on the console, the files (`report.files.write_outputs`) on an MLflow run of the
experiment `mlflow.experiments.evaluate_folder`.

Owns: `evaluate_folder` and its warnings (a flight outside the model's site, a flight that is a
training flight of the pipeline).
"""

from __future__ import annotations

import contextlib
import logging
import tempfile
from pathlib import Path
from typing import Any

import mlflow
import numpy as np

from mlfst import tracking
from mlfst.choice import choose_model
from mlfst.config import as_dict, load_params
from mlfst.data.labels import label_steps
from mlfst.data.logs import missing_channels
from mlfst.data.prepare import prepare_checked
from mlfst.data.validate import FlightRules
from mlfst.data.windows import Scaling, flight_windows
from mlfst.evaluation.protocols.score import evaluate_windows, flight_parameters
from mlfst.evaluation.report import markdown
from mlfst.evaluation.report.files import headline, write_outputs
from mlfst.evaluation.result import Evaluation
from mlfst.evaluation.stages.inputs import pipeline_suite, training_twins
from mlfst.model.module import MLFSTModule, load_model
from mlfst.paths import resolve

log = logging.getLogger(__name__)


def _project_config(module: MLFSTModule) -> dict[str, Any]:
    """The model's own configuration, with this project's evaluation and MLflow settings when
    it has any (a model trained by an older version may lack newer evaluation keys)."""
    cfg = dict(module.hparams.config)
    with contextlib.suppress(FileNotFoundError, RuntimeError, KeyError):
        params = as_dict(load_params())
        cfg["evaluate"], cfg["mlflow"] = params["evaluate"], params["mlflow"]
    return cfg


def site_warnings(skipped: list[dict[str, Any]], site: Any) -> list[str]:
    """A warning per flight left out because it lies outside data.site (not for a swap)."""
    return [f"flight {d['flight']} ({d['file']}) lies outside the site the model was trained "
            f"at (data.site: latitude {site['lat']}, longitude {site['lon']}; "
            f"{d['reason']}): left out; --any-site evaluates it"
            for d in skipped if any(p.get("kind") == "site" for p in d.get("problems", []))]


def evaluate_folder(folder: str | Path, model_path: str | Path | None = None,
                    log_mlflow: bool = True, any_site: bool = False) -> Evaluation:
    """A trained model and the baselines on any folder of CMU-format flights; prints the table.

    Preparation and labelling use the configuration the model was trained with (stored in its
    checkpoint); every flight of the folder is a test flight. A flight outside the model's
    data.site is left out with a warning, unless `any_site`. The fitted baselines need the
    pipeline's training windows; without them only constant velocity is compared.
    """
    model_path = choose_model(None if model_path is None else str(model_path),
                              missing_channels([folder]), log)
    module = load_model(model_path or resolve("models/model.ckpt"))
    cfg = _project_config(module)
    scaling = Scaling.from_dict(module.hparams.scaling)
    ws, hs = module.hparams.ws, module.hparams.hs
    # the pipeline's rules, the site check (data.site, unless any_site), the plausibility
    # checks and the window length included
    rules = FlightRules.from_config(cfg, use_site=not any_site)
    prepared = prepare_checked(Path(folder), cfg["data"], routes=None, rules=rules)
    steps, dropped = prepared.steps, prepared.dropped
    elsewhere = site_warnings(prepared.quality.skipped, rules.site) if rules.site else []
    for text in elsewhere:
        log.warning("%s", text)
    for d in dropped:
        log.warning("flight %s left out: %s", d["flight"], d["reason"])
    labelled = label_steps(steps, float(cfg["data"]["resample_hz"]), cfg["labels"])
    for mine, known in training_twins(labelled).items():
        log.warning("flight %s of %s is training flight %s of the pipeline: its figures are not "
                    "those of an unseen flight", mine, folder, known)
    arrays = flight_windows(labelled, sorted(labelled["flight"].unique()), scaling.channels, ws,
                            hs)
    ends = arrays["ends"]
    if len(ends) == 0:
        raise ValueError(f"no flight in {folder} is long enough for a window of {ws} + {hs} "
                         f"steps at {cfg['data']['resample_hz']} Hz")
    suite, reference = pipeline_suite(module, cfg) or (None, None)
    results = evaluate_windows(module, arrays, ends, scaling, cfg["evaluate"], suite,
                               flight_parameters(labelled), seed=int(cfg["seed"]),
                               reference=reference)
    print(markdown.console_table(results))
    if log_mlflow:
        with tempfile.TemporaryDirectory() as tmp, tracking.mlflow_run(
            "evaluate-folder", run_name=f"evaluate {Path(folder).name}",
            experiment=cfg["mlflow"]["experiments"]["evaluate_folder"],
        ):
            mlflow.set_tag("flights_dir", str(Path(folder).resolve()))
            mlflow.set_tag("model", str(Path(model_path or "models/model.ckpt")))
            files = write_outputs(results, Path(tmp), f"flights in {Path(folder).name}")
            mlflow.log_metrics({k: v for k, v in headline(results).items() if np.isfinite(v)})
            for f in files:
                mlflow.log_artifact(str(f))
    return results
