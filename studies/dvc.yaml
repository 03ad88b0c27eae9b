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
        - src/mlfst/evaluation/stages/__init__.py
        - src/mlfst/evaluation/stages/studies.py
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
        - src/mlfst/evaluation/stages/__init__.py
        - src/mlfst/evaluation/stages/studies.py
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
        - src/mlfst/data/labels.py
        - src/mlfst/data/schema.py
        - src/mlfst/data/split.py
        - src/mlfst/data/streams.py
        - src/mlfst/data/windows.py
        - src/mlfst/evaluation/__init__.py
        - src/mlfst/evaluation/baselines/__init__.py
        - src/mlfst/evaluation/baselines/predictors.py
        - src/mlfst/evaluation/baselines/reference.py
        - src/mlfst/evaluation/baselines/suite.py
        - src/mlfst/evaluation/protocols/__init__.py
        - src/mlfst/evaluation/protocols/base.py
        - src/mlfst/evaluation/protocols/leave_out.py
        - src/mlfst/evaluation/protocols/score.py
        - src/mlfst/evaluation/result.py
        - src/mlfst/evaluation/scoring/__init__.py
        - src/mlfst/evaluation/scoring/anticipation.py
        - src/mlfst/evaluation/scoring/coverage.py
        - src/mlfst/evaluation/scoring/regions_anticipation.py
        - src/mlfst/evaluation/scoring/metrics.py
        - src/mlfst/evaluation/scoring/uncertainty.py
        - src/mlfst/evaluation/stages/__init__.py
        - src/mlfst/evaluation/stages/inputs.py
        - src/mlfst/evaluation/stages/leave_out.py
        - src/mlfst/evaluation/stages/leave_out_train.py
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
      - src/mlfst/data/schema.py
      - src/mlfst/data/split.py
      - src/mlfst/data/streams.py
      - src/mlfst/data/windows.py
      - src/mlfst/evaluation/__init__.py
      - src/mlfst/evaluation/baselines/__init__.py
      - src/mlfst/evaluation/baselines/predictors.py
      - src/mlfst/evaluation/baselines/reference.py
      - src/mlfst/evaluation/baselines/suite.py
      - src/mlfst/evaluation/protocols/__init__.py
      - src/mlfst/evaluation/protocols/base.py
      - src/mlfst/evaluation/protocols/score.py
      - src/mlfst/evaluation/report/__init__.py
      - src/mlfst/evaluation/report/regions_anticipation.py
      - src/mlfst/evaluation/report/generalise.py
      - src/mlfst/evaluation/report/markdown.py
      - src/mlfst/evaluation/report/plotting.py
      - src/mlfst/evaluation/result.py
      - src/mlfst/evaluation/scoring/__init__.py
      - src/mlfst/evaluation/scoring/anticipation.py
      - src/mlfst/evaluation/scoring/coverage.py
      - src/mlfst/evaluation/scoring/regions_anticipation.py
      - src/mlfst/evaluation/scoring/metrics.py
      - src/mlfst/evaluation/scoring/uncertainty.py
      - src/mlfst/evaluation/stages/__init__.py
      - src/mlfst/evaluation/stages/studies.py
      - src/mlfst/evaluation/stages/study_report.py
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
