# Fits the 20-minute `make repro` budget on 2 CPU cores (16 epochs are about 11 minutes there);
# conf/experiment/paper.yaml is the paper's full protocol.
lr: 1.0e-3
batch_size: 256
max_epochs: 16
# Optional wall-clock cap on training (minutes). null by default: a cap makes the model depend
# on how busy the machine is, epochs and early stopping do not.
max_time_min: null
patience: 4
w_traj: 1.0
w_cls: 1.0
num_threads: 2
# Resume from checkpoints/last.ckpt when it exists (after a killed run, same config).
resume: false
