# `mlfst tune` (make tune): an Optuna study over the loss weights, the window size and the
# learning rate. Not part of the pipeline's config (params.yaml): `mlfst tune` composes it as
# `+tune=default`; override anything here as `tune.<key>=...`, e.g. `tune.space.lr.high=1e-2`.
#
# Budget: 24 trials, sized for under 30 minutes on 2 CPU cores on the real data. A trial trains
# at most 3 epochs on every 16th training window (about 14k windows, a quarter of the pipeline's
# epoch; an epoch at WS=60 costs twice one at WS=30) and validates on every 8th validation
# window; median pruning stops poor trials after their first epochs. BENCHMARKS.md has the
# measured time.

study: default
# The study's total of finished (complete or pruned) trials: a rerun with the same study name
# continues until there are this many; raise it to extend a finished study.
n_trials: 24
workers: 1
# Optuna storage: a path is a journal file (Optuna's JournalFileBackend; relative to the
# repository root) for workers on this machine; a database URL, e.g.
# postgresql+psycopg://user:password@host/optuna (the `postgres` extra), for workers on several.
storage: optuna-journal.log
seed: ${seed}
mlflow_experiment: ${mlflow.experiments.tune}  # named in conf/config.yaml
# Windows per (WS, HS, strides), built by the windows stage's code once and reused by later trials.
cache_dir: data/tune_cache
# Where the best trial is written, as a Hydra overlay: `make repro EXPERIMENT=tuned`.
tuned_path: conf/experiment/tuned.yaml
# A new study's first trial is the untuned base config (when it lies in the search space), on
# the same short-trial budget: the figure the tuned trials are compared with.
baseline_trial: true

# Minimised: val mean 3-D error at horizon_s / the constant-velocity baseline's on the same
# validation windows, plus (1 - val macro F1). Neither term depends on the loss weights.
objective:
  horizon_s: 3

sampler:              # seeded TPE
  n_startup_trials: 8
  constant_liar: true   # parallel workers do not all sample next to a running trial
pruner:               # median of the completed trials' value at the same epoch
  n_startup_trials: 4
  n_warmup_steps: 0
  interval_steps: 1
# Database storage: each running trial beats every heartbeat_s; one whose worker died (kill -9,
# a lost machine) is failed once its beat is grace_s old, and retried with the same parameters.
# With a journal file (one host) a dead worker's trial is failed at once (its pid is gone).
heartbeat_s: 10
grace_s: 60

# The search space: each entry is an Optuna parameter of that name, which sets either
#   key: one config value (a dotted key of the pipeline config), or
#   ratio: [a, b], the ratio a/b of two config values, keeping the base config's a + b (so only
#          the balance of the two loss weights changes);
# with type float | int (low, high, optional log, int step) or categorical (choices).
# Set an entry to null to leave it out, e.g. `tune.space.lr=null`.
# With model=paper and windows.ws < windows.hs, a trial uses model.traj_head=flat (the paper's
# head needs hs <= ws); the tuned config then says so. The default window model takes any WS.
space:
  loss_ratio:
    ratio: [train.w_traj, train.w_cls]
    type: float
    low: 0.05
    high: 20.0
    log: true
  ws:
    key: windows.ws
    type: categorical
    choices: [10, 20, 30, 45, 60]
  lr:
    key: train.lr
    type: float
    low: 3.0e-4
    high: 3.0e-3
    log: true

# Merged over every trial's config (not written to the tuned config): the short-trial budget.
# Validation always covers all the cache's validation windows (the baseline is computed on them).
trial:
  windows:
    stride_train: 16
    stride_val: 8
  train:
    max_epochs: 3
    patience: 2
    max_time_min: 2.5
    resume: false
    limit_train_batches: 1.0
    limit_val_batches: 1.0
