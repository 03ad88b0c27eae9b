# @package _global_
# The paper's full training protocol (Palamas et al., section III): lr 1e-4, batch 64, up to
# 100 epochs with early stopping, every training window. Takes hours on a CPU.
windows:
  stride_train: 1
train:
  lr: 1.0e-4
  batch_size: 64
  max_epochs: 100
  max_time_min: null
  patience: 10
