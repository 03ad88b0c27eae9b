# @package _global_
# The paper's model and full training protocol (Palamas et al., section III): its stacked-LSTM
# network with the time-distributed head, its inputs in the ENU frame with GPS position (east and
# north of take-off), its position target and MSE loss, lr 1e-4, batch 64, up to 100 epochs with
# early stopping, every training window. Takes hours on a CPU.
defaults:
  - override /model: paper
windows:
  stride_train: 1
  frame: enu
  target: absolute
  features: [rel_e, rel_n, rel_u, e, n, ve, vn, vu, height, wind_speed, wind_angle_sin,
             wind_angle_cos, battery_voltage, battery_current, orientation_x, orientation_y,
             orientation_z, orientation_w, yaw_sin, yaw_cos, angular_x, angular_y, angular_z,
             linear_acceleration_x, linear_acceleration_y, linear_acceleration_z]
  augment:
    mirror: 0.0
train:
  lr: 1.0e-4
  lr_schedule: constant
  traj_loss: mse
  batch_size: 64
  max_epochs: 100
  max_time_min: null
  patience: 10
