# @package _global_
# Written by `mlfst tune`: the best trial of Optuna study 'default' in
# sqlite:///optuna.db, the storage of that time; `make tune` now keeps its studies in
# optuna-journal.log (conf/tune/default.yaml: storage), so a rerun starts a new study there.
# Trial 8, best of 24 finished (12 complete, 12 pruned), objective 0.6105
# = val FDE@3s / constant velocity's (0.561) + (1 - val macro F1 0.951), on short trials.
# Parameters: loss_ratio=0.8801, ws=30, lr=0.001611.
# The untuned conf/ defaults scored 0.6200 on the same budget (trial 0).
# Base overrides: (none).
# Below: where that trial's config differs from conf/'s defaults (the short-trial
# budget tune.trial is not part of it). Reproduce: make repro EXPERIMENT=tuned
train:
  lr: 0.001610974801517128
  w_traj: 0.936203589821021
  w_cls: 1.0637964101789792
