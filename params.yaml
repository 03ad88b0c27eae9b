data:
  raw_dir: data/raw
  routes:
  - R1
  resample_hz: 10
  max_gap_s: 1.0
  min_segment_s: 6.0
  airborne:
    min_current_a: 10.0
    min_height_m: 0.5
    smooth_s: 1.0
  on_bad_flight: skip
  site:
    lat:
    - 40.0
    - 41.0
    lon:
    - -80.5
    - -79.0
    alt:
    - 0.0
    - 1500.0
  plausibility:
    max_speed_mps: 40.0
    max_jump_speed_mps: 60.0
    max_acceleration_mps2: 50.0
    max_angular_rate_rps: 10.0
    height_m:
    - -50.0
    - 500.0
    quaternion_norm:
    - 0.5
    - 1.5
    battery_voltage_v:
    - 18.0
    - 26.4
    battery_current_a:
    - -50.0
    - 200.0
    wind_speed_mps:
    - 0.0
    - 60.0
    max_glitch_fraction: 0.01
    max_time_jump_s: 60.0
  on_glitch: drop_row
labels:
  smooth_s: 1.0
  centred: true
  ascend_min_vu_mps: 0.5
  descend_max_vu_mps: -0.5
  hmsl_min_speed_mps: 1.0
  turn_min_yaw_rate_dps: 8.0
  hmsl_excludes_turn: true
split:
  train: 0.7
  val: 0.15
  test: 0.15
  seed: 42
  calibrate: 0.5
windows:
  ws: 30
  hs: 30
  stride_train: 2
  stride_val: 2
  stride_test: 1
  frame: heading
  features:
  - rel_x
  - rel_y
  - rel_z
  - vel_x
  - vel_y
  - vel_z
  - yaw_rel_sin
  - yaw_rel_cos
  - pitch
  - roll
  - wind_x
  - wind_y
  - wind_speed
  - battery_current_rel
  - battery_voltage_rel
  - angular_x
  - angular_y
  - angular_z
  - linear_acceleration_x
  - linear_acceleration_y
  - linear_acceleration_z
  target: cv_residual
  anticipate_s:
  - 1
  - 2
  - 3
  augment:
    mirror: 0.5
    hold_s: 60.0
    low_takeoffs: 1
    low_takeoff_m:
    - 1.0
    - 5.0
  still:
    lag_s: 1.0
    speeds_mps:
    - 0.05
    - 0.2
    change:
    - 0.2
    - 0.5
model:
  arch: window
  hidden: 512
  layers: 2
  head_hidden: 256
  state_hidden: 64
  dropout: 0.0
train:
  lr: 0.001
  lr_schedule: one_cycle
  batch_size: 256
  max_epochs: 10
  max_time_min: null
  patience: 6
  traj_loss: euclidean
  w_traj: 1.0
  w_cls: 1.0
  w_ahead: 1.0
  w_spread: 1.0
  num_threads: 1
  resume: false
trainer:
  accelerator: auto
  devices: 1
  strategy: auto
  sync_batchnorm: true
  num_nodes: 1
  precision: 32-true
evaluate:
  horizons_s:
  - 1
  - 2
  - 3
  threshold: 0.5
  region_level: 0.9
  online_gamma: 0.05
  onsets:
    states:
    - TURN
    - ASCEND
    - DESCEND
    horizon_s: 1
    max_lead_s: 3.0
    late_s: 1.0
    max_false_per_hour: 2.0
  bootstrap: 1000
  baselines:
    max_windows: 20000
    ridge_alphas:
    - 0.01
    - 0.1
    - 1.0
    - 10.0
    - 100.0
    - 1000.0
    - 10000.0
    mirror: true
    knn_max_windows: null
    knn_k:
    - 1
    - 3
    - 5
    - 10
    - 20
    - 50
    forest_trees: 50
    boosting:
      max_iter: 200
      learning_rate: 0.1
  registered_model: mlfst
  leave_out:
    pipeline: altitude=100
    studies:
    - speed=12
    - speed=8
    - altitude=50
    - date=2019-07-15
  protocols:
    joined_midair:
      drift_m:
      - 3.0
      - 7.0
      min_left_s: 60.0
    hover_hold:
      hold_s: 120.0
      min_stretch_s: 1.0
      trim_s: 0.2
      drift_m:
      - 0.0
      - 7.0
    another_pack:
      current_scale:
      - 0.5
      - 2.0
      current_offset_a:
      - -3.0
      - 3.0
      cells:
      - 3
      - 4
      - 8
      - 12
    low_takeoff:
      cut_m:
      - 1.0
      - 5.0
      after_s: 3.0
      depart_mps: 1.0
studies:
  seeds:
  - 1
  - 2
  - 3
seed: 42
mlflow:
  experiments:
    pipeline: mlfst
    leave_out: mlfst-leave-out
    portable: mlfst-portable
    studies: mlfst-studies
    evaluate_folder: mlfst-evaluate
    tune: mlfst-tune
