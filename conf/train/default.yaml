# Fits the 20-minute `make repro` budget on 2 CPU cores; conf/experiment/paper.yaml is the
# paper's full protocol.
lr: 1.0e-3
batch_size: 256
max_epochs: 30
# Wall-clock cap on training (minutes); null for none.
max_time_min: 11
patience: 4
w_traj: 1.0
w_cls: 1.0
num_threads: 2
# Resume from checkpoints/last.ckpt when it exists (after a killed run, same config).
resume: false
