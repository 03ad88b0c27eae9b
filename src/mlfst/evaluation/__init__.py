"""The evaluation: the trained model and its baselines on held-out flights, into reports.

Five rooms, each a folder that says what is inside, and one rule for who may touch what:

- `scoring/`: pure metrics of predictions against the truth: errors and their summaries
  (`metrics`), flight-bootstrap intervals (`uncertainty`), the regions' coverage and scores
  (`regions_anticipation`, `coverage`), anticipation targets and onset detection (`anticipation`).
- `baselines/`: every baseline, defined (`predictors`) and fitted (`suite`: the point and state
  predictors; `reference`: the baselines' conformal regions) in one place, on windows whose
  geometry comes from one source, the model (`suite.Geometry.of_model`).
- `protocols/`: the generalisation protocols behind one interface (`base.PROTOCOLS`: default,
  joined mid-air, hover hold, another pack, a low take-off, leave one value out), scored on
  one code path (`score.evaluate_windows`, through `base.evaluate_test` or
  `streams.evaluate_stream`) and
  summarised one way (`base.summary`); `leave_out` is the leave-one-value-out split rule.
- `report/`: the writers: results.json, metrics.json and the plot data (`files`, which owns
  every metric name), report.md and the figures (`markdown`, `generalise`, `regions_anticipation`,
  `plotting`).
- `stages/`: the commands dvc.yaml, studies/dvc.yaml and `mlfst evaluate --flights` run
  (`evaluate`, `leave_out_train`, `leave_out`, `studies`, `study_report`, `folder`), the
  pipeline files they read (`inputs`) and the model registry (`registry`).

`result.Evaluation` (one set of windows, every figure) is what scoring makes and the report
reads; it imports nothing of the project.

The rule (tests/test_house_rule.py enforces it on the import graph):

1. Only `stages/` knows DVC paths (`mlfst.paths`), opens MLflow runs or imports `mlflow`,
   `mlfst.tracking` or the monitor (`mlfst.monitor`). Everything else takes arrays, a model and
   the composed configuration, and returns figures or writes the files it is given a folder
   for.
2. Imports go down the list, never up: stages -> report -> protocols -> baselines -> scoring;
   `result` is below them all. Scoring imports no other room and never the model; the report
   never imports the model, the protocols' code or the stages.
3. Every setting is read from the composed configuration (conf/ -> params.yaml) as `cfg[...]`:
   no second default in code.
"""
