# Root of the Hydra configuration. `mlfst params` composes it into params.yaml, which the DVC
# stages read; `dvc exp run -S ...` composes it through DVC's Hydra integration.
defaults:
  - data: cmu_r1
  - labels: default
  - split: default
  - windows: default
  - model: mlfst
  - train: default
  - trainer: default
  - evaluate: default
  - studies: default
  - _self_
  - experiment: null

seed: 42

# MLflow: the experiment each kind of run goes to, named here only (tracking.mlflow_run takes
# one of these; `mlfst tune` reads tune.mlflow_experiment, which is the `tune` entry). A resumed
# run (the evaluate stage on the train stage's run) stays in its own experiment.
mlflow:
  experiments:
    pipeline: mlfst                   # stages train and evaluate
    leave_out: mlfst-leave-out        # stages leave-out-train and leave-out, make studies' leave-outs
    portable: mlfst-portable          # stage portable-train
    studies: mlfst-studies            # make studies: single-task, seeds, the studies report
    evaluate_folder: mlfst-evaluate   # mlfst evaluate --flights FOLDER
    tune: mlfst-tune                  # mlfst tune
