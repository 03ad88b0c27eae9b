# Studies beside the default pipeline: `make studies` (dvc repro studies/dvc.yaml). Not part of
# `dvc repro` / `make repro`, which reproduce only the top-level dvc.yaml; about 11 minutes on 2
# CPU cores after `make repro` (two single-task models and one model per extra seed, each on the
# default budget, and their report: BENCHMARKS.md).
# Paths are relative to the project root (wdir).
vars:
  - ../params.yaml
stages:
  single_task:
    foreach: [trajectory, state]
    do:
      wdir: ..
      cmd: mlfst study single-task --task ${item}
      deps:
        - data/windows
        - src/mlfst/__init__.py
        - src/mlfst/atomic.py
        - src/mlfst/cli.py
        - src/mlfst/config.py
        - src/mlfst/data/__init__.py
        - src/mlfst/data/batches.py
        - src/mlfst/data/labels.py
        - src/mlfst/data/schema.py
        - src/mlfst/data/split.py
        - src/mlfst/data/streams.py
        - src/mlfst/data/windows.py
        - src/mlfst/evaluation/__init__.py
        - src/mlfst/evaluation/studies.py
        - src/mlfst/kinematics.py
        - src/mlfst/model/__init__.py
        - src/mlfst/model/distributed.py
        - src/mlfst/model/module.py
        - src/mlfst/model/networks.py
        - src/mlfst/model/predict.py
        - src/mlfst/model/train.py
        - src/mlfst/paths.py
        - src/mlfst/regions.py
        - src/mlfst/tracking.py
      params:
        - seed
        - model
        - train
        - trainer
        - evaluate.threshold
      outs:
        - studies/single_task/${item}
  seed:
    foreach: ${studies.seeds}
    do:
      wdir: ..
      cmd: mlfst study seed --seed ${item}
      deps:
        - data/labelled
        - src/mlfst/__init__.py
        - src/mlfst/atomic.py
        - src/mlfst/cli.py
        - src/mlfst/config.py
        - src/mlfst/data/__init__.py
        - src/mlfst/data/batches.py
        - src/mlfst/data/labels.py
        - src/mlfst/data/schema.py
        - src/mlfst/data/split.py
        - src/mlfst/data/streams.py
        - src/mlfst/data/windows.py
        - src/mlfst/evaluation/__init__.py
        - src/mlfst/evaluation/studies.py
        - src/mlfst/kinematics.py
        - src/mlfst/model/__init__.py
        - src/mlfst/model/distributed.py
        - src/mlfst/model/module.py
        - src/mlfst/model/networks.py
        - src/mlfst/model/predict.py
        - src/mlfst/model/train.py
        - src/mlfst/paths.py
        - src/mlfst/regions.py
        - src/mlfst/tracking.py
      params:
        - split
        - windows
        - model
        - train
        - trainer
        - evaluate.threshold
      outs:
        - studies/seeds/${item}
  leave_out:
    # leave one value out, for the values the pipeline does not hold out
    # (evaluate.leave_out.studies): a model trained without every flight of that planned value,
    # and every baseline on those flights, in studies/leave_out/<column>=<value>/results.json
    foreach: ${evaluate.leave_out.studies}
    do:
      wdir: ..
      cmd: mlfst study leave-out --hold ${item}
      deps:
        - data/labelled
        - data/raw  # parameters.csv: the flights' dates
        - src/mlfst/__init__.py
        - src/mlfst/atomic.py
        - src/mlfst/cli.py
        - src/mlfst/config.py
        - src/mlfst/data/__init__.py
        - src/mlfst/data/batches.py
        - src/mlfst/data/columns.py
        - src/mlfst/data/frames.py
        - src/mlfst/data/logs/__init__.py
        - src/mlfst/data/logs/channels.py
        - src/mlfst/data/logs/dataflash.py
        - src/mlfst/data/logs/mapped.py
        - src/mlfst/data/logs/tlog.py
        - src/mlfst/data/logs/ulog.py
        - src/mlfst/data/folder.py
        - src/mlfst/data/labels.py
        - src/mlfst/data/plausibility.py
        - src/mlfst/data/prepare.py
        - src/mlfst/data/problems.py
        - src/mlfst/data/reader.py
        - src/mlfst/data/schema.py
        - src/mlfst/data/split.py
        - src/mlfst/data/units.py
        - src/mlfst/data/validate.py
        - src/mlfst/data/streams.py
        - src/mlfst/data/windows.py
        - src/mlfst/evaluation/__init__.py
        - src/mlfst/evaluation/anticipation.py
        - src/mlfst/evaluation/baseline_suite.py
        - src/mlfst/evaluation/baselines.py
        - src/mlfst/evaluation/coverage.py
        - src/mlfst/evaluation/evaluate.py
        - src/mlfst/choice.py
        - src/mlfst/evaluation/forecasts.py
        - src/mlfst/evaluation/generalise.py
        - src/mlfst/evaluation/leave_out.py
        - src/mlfst/evaluation/leave_out_train.py
        - src/mlfst/evaluation/metrics.py
        - src/mlfst/evaluation/plotting.py
        - src/mlfst/evaluation/report.py
        - src/mlfst/evaluation/report_forecasts.py
        - src/mlfst/evaluation/report_generalise.py
        - src/mlfst/evaluation/result.py
        - src/mlfst/evaluation/uncertainty.py
        - src/mlfst/kinematics.py
        - src/mlfst/model/__init__.py
        - src/mlfst/model/distributed.py
        - src/mlfst/model/module.py
        - src/mlfst/model/networks.py
        - src/mlfst/model/predict.py
        - src/mlfst/model/train.py
        - src/mlfst/paths.py
        - src/mlfst/regions.py
        - src/mlfst/tracking.py
      params:
        - seed
        - split
        - windows
        - labels
        - model
        - train
        - trainer
        - evaluate
      outs:
        - studies/leave_out/${item}
  report:
    wdir: ..
    cmd: mlfst study report
    deps:
      - models
      - data/windows
      - data/labelled
      - studies/single_task
      - studies/seeds
      - studies/leave_out
      - src/mlfst/__init__.py
      - src/mlfst/atomic.py
      - src/mlfst/cli.py
      - src/mlfst/config.py
      - src/mlfst/data/__init__.py
      - src/mlfst/data/batches.py
      - src/mlfst/data/labels.py
      - src/mlfst/data/prepare.py
      - src/mlfst/data/schema.py
      - src/mlfst/data/split.py
      - src/mlfst/data/plausibility.py
      - src/mlfst/data/problems.py
      - src/mlfst/data/columns.py
      - src/mlfst/data/frames.py
      - src/mlfst/data/logs/__init__.py
      - src/mlfst/data/logs/channels.py
      - src/mlfst/data/logs/dataflash.py
      - src/mlfst/data/logs/mapped.py
      - src/mlfst/data/logs/tlog.py
      - src/mlfst/data/logs/ulog.py
      - src/mlfst/data/folder.py
      - src/mlfst/data/reader.py
      - src/mlfst/data/units.py
      - src/mlfst/data/validate.py
      - src/mlfst/data/streams.py
      - src/mlfst/data/windows.py
      - src/mlfst/evaluation/__init__.py
      - src/mlfst/evaluation/anticipation.py
      - src/mlfst/evaluation/baseline_suite.py
      - src/mlfst/evaluation/baselines.py
      - src/mlfst/evaluation/coverage.py
      - src/mlfst/evaluation/evaluate.py
      - src/mlfst/choice.py
      - src/mlfst/evaluation/forecasts.py
      - src/mlfst/evaluation/generalise.py
      - src/mlfst/evaluation/metrics.py
      - src/mlfst/evaluation/plotting.py
      - src/mlfst/evaluation/report.py
      - src/mlfst/evaluation/report_forecasts.py
      - src/mlfst/evaluation/report_generalise.py
      - src/mlfst/evaluation/result.py
      - src/mlfst/evaluation/studies.py
      - src/mlfst/evaluation/study_report.py
      - src/mlfst/evaluation/uncertainty.py
      - src/mlfst/kinematics.py
      - src/mlfst/model/__init__.py
      - src/mlfst/model/distributed.py
      - src/mlfst/model/module.py
      - src/mlfst/model/networks.py
      - src/mlfst/model/predict.py
      - src/mlfst/model/train.py
      - src/mlfst/paths.py
      - src/mlfst/regions.py
      - src/mlfst/tracking.py
    params:
      - seed
      - data.resample_hz
      - labels
      - windows
      - evaluate
      - studies
    outs:
      - reports/studies/figures
      - reports/studies/report.md
      - reports/studies/results.json  # every figure; metrics.json is its headline
    metrics:
      - reports/studies/metrics.json
