# Studies beside the default pipeline: `make studies` (dvc repro studies/dvc.yaml). Not part of
# `dvc repro` / `make repro`, which reproduce only the top-level dvc.yaml; about an hour on 2 CPU
# cores (two single-task models and one model per extra seed, each on the default budget).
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
        - src/mlfst/data.py
        - src/mlfst/kinematics.py
        - src/mlfst/labels.py
        - src/mlfst/model.py
        - src/mlfst/paths.py
        - src/mlfst/schema.py
        - src/mlfst/split.py
        - src/mlfst/studies.py
        - src/mlfst/tracking.py
        - src/mlfst/train.py
        - src/mlfst/windows.py
      params:
        - seed
        - model
        - train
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
        - src/mlfst/data.py
        - src/mlfst/kinematics.py
        - src/mlfst/labels.py
        - src/mlfst/model.py
        - src/mlfst/paths.py
        - src/mlfst/schema.py
        - src/mlfst/split.py
        - src/mlfst/studies.py
        - src/mlfst/tracking.py
        - src/mlfst/train.py
        - src/mlfst/windows.py
      params:
        - split
        - windows
        - model
        - train
        - evaluate.threshold
      outs:
        - studies/seeds/${item}
  report:
    wdir: ..
    cmd: mlfst study report
    deps:
      - models
      - data/windows
      - data/labelled
      - studies/single_task
      - studies/seeds
      - src/mlfst/__init__.py
      - src/mlfst/atomic.py
      - src/mlfst/baseline_suite.py
      - src/mlfst/baselines.py
      - src/mlfst/cli.py
      - src/mlfst/config.py
      - src/mlfst/data.py
      - src/mlfst/evaluate.py
      - src/mlfst/evaluation.py
      - src/mlfst/export.py
      - src/mlfst/generalise.py
      - src/mlfst/kinematics.py
      - src/mlfst/labels.py
      - src/mlfst/metrics.py
      - src/mlfst/model.py
      - src/mlfst/paths.py
      - src/mlfst/prepare.py
      - src/mlfst/report.py
      - src/mlfst/schema.py
      - src/mlfst/split.py
      - src/mlfst/studies.py
      - src/mlfst/study_report.py
      - src/mlfst/tracking.py
      - src/mlfst/train.py
      - src/mlfst/uncertainty.py
      - src/mlfst/validate.py
      - src/mlfst/windows.py
    params:
      - seed
      - data.resample_hz
      - labels
      - windows
      - evaluate
      - studies
    outs:
      - reports/studies/figures
      - reports/studies/report.md:
          cache: false
    metrics:
      - reports/studies/metrics.json:
          cache: false
