# @package _global_
# Written by `mlfst tune`: the best trial of Optuna study 'default' in
# sqlite:///optuna.db
# Trial 13, best of 24 finished (11 complete, 13 pruned), objective 0.7228
# = val FDE@3s / constant velocity's (0.672) + (1 - val macro F1 0.949), on short trials.
# Parameters: loss_ratio=0.8193, ws=10, lr=0.002412.
# The untuned conf/ defaults scored 0.7963 on the same budget (trial 0).
# Base overrides: (none).
# Below: where that trial's config differs from conf/'s defaults (the short-trial
# budget tune.trial is not part of it). Reproduce: make repro EXPERIMENT=tuned
windows:
  ws: 10
model:
  traj_head: flat
train:
  lr: 0.002412344835639146
  w_traj: 0.9006987035529527
  w_cls: 1.0993012964470472
