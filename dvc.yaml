# Raw CMU flights (data.dvc) to an evaluated MLF-ST model. Stages read params.yaml, which
# `make params` composes from conf/; `make repro` does both.
# Every output is in the DVC cache (none is `cache: false`): reports/ is not in git, so an uncached
# output would be missing from a DVC experiment's copy of the project and its stage would rerun.
stages:
  prepare:
    cmd: mlfst prepare
    deps:
      - ${data.raw_dir}   # the flights (data/raw; conf/data/fleet.yaml: data/fleet)
      - src/mlfst/__init__.py
      - src/mlfst/atomic.py
      - src/mlfst/cli.py
      - src/mlfst/config.py
      - src/mlfst/data/__init__.py
      - src/mlfst/data/prepare.py
      - src/mlfst/data/schema.py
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
      - src/mlfst/kinematics.py
      - src/mlfst/paths.py
    params:
      - data
      - windows.ws
      - windows.hs
    outs:
      - data/prepared
      # every skipped flight with its reason, and the warnings (gaps): also on the MLflow run.
      # A record, not scalars: a plain output, so that `dvc metrics show` stays readable
      - reports/data_quality.json
    metrics:
      - reports/prepare.json
  label:
    cmd: mlfst label
    deps:
      - data/prepared
      - src/mlfst/__init__.py
      - src/mlfst/atomic.py
      - src/mlfst/cli.py
      - src/mlfst/config.py
      - src/mlfst/data/__init__.py
      - src/mlfst/data/labels.py
      - src/mlfst/data/schema.py
      - src/mlfst/paths.py
    params:
      - data.resample_hz
      - labels
    outs:
      - data/labelled
    metrics:
      - reports/labels.json
  split:
    cmd: mlfst split
    deps:
      - data/labelled
      - src/mlfst/__init__.py
      - src/mlfst/atomic.py
      - src/mlfst/cli.py
      - src/mlfst/config.py
      - src/mlfst/data/__init__.py
      - src/mlfst/data/schema.py
      - src/mlfst/data/split.py
      - src/mlfst/paths.py
    params:
      - split
    outs:
      - data/splits
  windows:
    cmd: mlfst windows
    deps:
      - data/labelled
      - data/splits
      - src/mlfst/__init__.py
      - src/mlfst/atomic.py
      - src/mlfst/cli.py
      - src/mlfst/config.py
      - src/mlfst/data/__init__.py
      - src/mlfst/data/labels.py
      - src/mlfst/data/schema.py
      - src/mlfst/data/split.py
      - src/mlfst/data/streams.py
      - src/mlfst/data/windows.py
      - src/mlfst/kinematics.py
      - src/mlfst/paths.py
    params:
      - data.resample_hz
      - windows
    outs:
      - data/windows
  train:
    cmd: mlfst train
    deps:
      - data/windows
      - reports/data_quality.json  # logged to the run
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
      - windows.still  # rides in the checkpoint; the windows it reads do not change with it
      - model
      - train
      - trainer
      - evaluate.threshold
    outs:
      # not checkpoints/ (best.ckpt, last.ckpt for train.resume): an uncached output is missing
      # from a DVC experiment's fresh copy, and train would always look changed there
      - models
  portable-train:
    # the portable model: the default model without the battery and wind inputs, for autopilot
    # logs without a battery monitor or an anemometer (mlfst.choice picks it for them)
    cmd: mlfst portable-train
    deps:
      - data/labelled
      - data/splits
      - src/mlfst/__init__.py
      - src/mlfst/atomic.py
      - src/mlfst/choice.py
      - src/mlfst/cli.py
      - src/mlfst/config.py
      - src/mlfst/data/__init__.py
      - src/mlfst/data/batches.py
      - src/mlfst/data/labels.py
      - src/mlfst/data/schema.py
      - src/mlfst/data/split.py
      - src/mlfst/data/streams.py
      - src/mlfst/data/windows.py
      - src/mlfst/kinematics.py
      - src/mlfst/model/__init__.py
      - src/mlfst/model/distributed.py
      - src/mlfst/model/module.py
      - src/mlfst/model/networks.py
      - src/mlfst/model/portable.py
      - src/mlfst/model/predict.py
      - src/mlfst/model/train.py
      - src/mlfst/paths.py
      - src/mlfst/regions.py
      - src/mlfst/tracking.py
    params:
      - seed
      - data.resample_hz
      - windows
      - model
      - train
      - trainer
      - evaluate.threshold
    outs:
      - models_portable
  leave-out-train:
    # leave one value out's model: the default model trained with every flight of one planned
    # value (evaluate.leave_out.pipeline: the top altitude) held out of training and
    # validation. Its own stage, so that changing only evaluate parameters does not train it
    # again. make studies holds out other values (studies/dvc.yaml)
    cmd: mlfst leave-out-train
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
      - src/mlfst/evaluation/protocols/__init__.py
      - src/mlfst/evaluation/protocols/leave_out.py
      - src/mlfst/evaluation/stages/__init__.py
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
      - model
      - train
      - trainer
      - evaluate.threshold
      - evaluate.leave_out.pipeline
    outs:
      - models_leave_out
  leave-out:
    # leave one value out: leave-out-train's model evaluated with every baseline on its split's
    # test flights (the held-out ones)
    cmd: mlfst leave-out
    deps:
      - models_leave_out
      - data/labelled
      - src/mlfst/__init__.py
      - src/mlfst/atomic.py
      - src/mlfst/cli.py
      - src/mlfst/config.py
      - src/mlfst/data/__init__.py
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
      - src/mlfst/kinematics.py
      - src/mlfst/model/__init__.py
      - src/mlfst/model/module.py
      - src/mlfst/model/networks.py
      - src/mlfst/model/predict.py
      - src/mlfst/paths.py
      - src/mlfst/regions.py
      - src/mlfst/tracking.py
    params:
      - seed
      - windows
      - labels
      - evaluate
    outs:
      # every figure; the evaluate stage gathers it, and its headline (reports/metrics.json)
      # shows the leave-out figures
      - reports/leave_out/results.json
  evaluate:
    cmd: mlfst evaluate
    deps:
      - models
      - data/windows
      - data/splits  # the test flights, whose streams the protocols build
      - data/labelled  # their steps; each flight's planned speed, altitude, payload
      - reports/leave_out/results.json  # leave one value out, gathered into the report
      - src/mlfst/__init__.py
      - src/mlfst/atomic.py
      - src/mlfst/choice.py
      - src/mlfst/cli.py
      - src/mlfst/config.py
      - src/mlfst/data/__init__.py
      - src/mlfst/data/columns.py
      - src/mlfst/data/folder.py
      - src/mlfst/data/frames.py
      - src/mlfst/data/labels.py
      - src/mlfst/data/logs/__init__.py
      - src/mlfst/data/logs/channels.py
      - src/mlfst/data/logs/dataflash.py
      - src/mlfst/data/logs/mapped.py
      - src/mlfst/data/logs/tlog.py
      - src/mlfst/data/logs/ulog.py
      - src/mlfst/data/plausibility.py
      - src/mlfst/data/prepare.py
      - src/mlfst/data/problems.py
      - src/mlfst/data/reader.py
      - src/mlfst/data/schema.py
      - src/mlfst/data/split.py
      - src/mlfst/data/streams.py
      - src/mlfst/data/units.py
      - src/mlfst/data/validate.py
      - src/mlfst/data/windows.py
      - src/mlfst/evaluation/__init__.py
      - src/mlfst/evaluation/baselines/__init__.py
      - src/mlfst/evaluation/baselines/predictors.py
      - src/mlfst/evaluation/baselines/reference.py
      - src/mlfst/evaluation/baselines/suite.py
      - src/mlfst/evaluation/protocols/__init__.py
      - src/mlfst/evaluation/protocols/base.py
      - src/mlfst/evaluation/protocols/score.py
      - src/mlfst/evaluation/protocols/streams.py
      - src/mlfst/evaluation/report/__init__.py
      - src/mlfst/evaluation/report/files.py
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
      - src/mlfst/evaluation/stages/evaluate.py
      - src/mlfst/evaluation/stages/folder.py
      - src/mlfst/evaluation/stages/inputs.py
      - src/mlfst/evaluation/stages/registry.py
      - src/mlfst/kinematics.py
      - src/mlfst/model/__init__.py
      - src/mlfst/model/export.py
      - src/mlfst/model/module.py
      - src/mlfst/model/networks.py
      - src/mlfst/model/predict.py
      - src/mlfst/monitor/__init__.py
      - src/mlfst/monitor/backends.py
      - src/mlfst/monitor/buffers.py
      - src/mlfst/monitor/checks.py
      - src/mlfst/monitor/fleet.py
      - src/mlfst/monitor/records.py
      - src/mlfst/monitor/rows.py
      - src/mlfst/monitor/serving.py
      - src/mlfst/paths.py
      - src/mlfst/regions.py
      - src/mlfst/tracking.py
    params:
      - seed
      - labels  # the labelling rule is also a state baseline
      - evaluate
    outs:
      - reports/figures
      - reports/report.md
      - reports/results.json  # every figure; reports/metrics.json is its headline
    metrics:
      - reports/metrics.json
    plots:
      - reports/plots/error_quantiles.csv
      - reports/plots/states.csv

plots:
  - reports/plots/error_quantiles.csv:
      title: Test error quantiles per horizon (MLF-ST)
      x: quantile
      y: [model_1s_m, model_2s_m, model_3s_m, cv_3s_m, knn_3s_m, kalman_3s_m]
      x_label: quantile of test windows
      y_label: 3-D error (m)
  - reports/plots/states.csv:
      title: Current state, actual vs predicted (exact label sets)
      template: confusion
      x: actual
      y: predicted
  # the report's figures, as images: `dvc plots show` / `dvc plots diff` (experiments side by side)
  - reports/figures/error_cdf.png
  - reports/figures/intervals.png
  - reports/figures/confusion.png
