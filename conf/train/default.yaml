# Fits the 12-minute `make repro` budget on 2 CPU cores (BENCHMARKS.md);
# conf/experiment/paper.yaml is the paper's full protocol.
lr: 1.0e-3
# constant, or one_cycle: warm up to 2 x lr, then anneal over max_epochs
lr_schedule: one_cycle
batch_size: 256
max_epochs: 10   # over windows.stride_train 2: as many steps as 20 epochs at stride 4
# Optional wall-clock cap on training (minutes). null by default: a cap makes the model depend
# on how busy the machine is, epochs and early stopping do not.
max_time_min: null
patience: 6
# euclidean: mean distance in metres between predicted and true positions (what the evaluation
# measures); mse: the paper's, on the standardised target
traj_loss: euclidean
w_traj: 1.0
w_cls: 1.0
# State anticipation: BCE of the labels at windows.anticipate_s ahead, beside the state at t.
w_ahead: 1.0
# Spread head: the negative log-likelihood of the 3-D error under an exponential of mean
# `spread` (error / spread + log spread). Its input is the trunk's output detached, so it learns
# how far off the trajectory head tends to be without changing what the trunk learns.
w_spread: 1.0
# torch threads for training. The figures depend on it (a float sum split over threads adds in
# another order), so it is a parameter DVC records: a fresh clone's `make repro` gives the
# committed figures to the digit (`make repro-check`). One thread, because on a shared or busy
# 2-core machine two spinning OpenMP threads run many times slower; training takes about a
# minute longer on a quiet one.
num_threads: 1
# Resume from checkpoints/last.ckpt when it exists (after a killed run, same config).
resume: false
