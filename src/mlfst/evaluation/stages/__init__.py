"""Stages: the commands that know where things are, and the only code that opens MLflow runs.

`evaluate` (stage evaluate), `leave_out_train` and `leave_out` (stages leave-out-train,
leave-out), `studies` and `study_report` (studies/dvc.yaml, `mlfst study ...`), `folder`
(`mlfst evaluate --flights`); `inputs`: the pipeline files they read (data/windows,
data/splits, data/labelled); `registry`: the model registry's champion and challenger.

Rule: the only modules of the evaluation that import `mlfst.paths`, `mlflow`, `mlfst.tracking`
or the monitor; each run's experiment is `cfg["mlflow"]["experiments"][...]` (conf/config.yaml).
"""
