ws: 30            # input steps (3 s at 10 Hz)
hs: 30            # future steps; t+1, t+2, t+3 s are steps 10, 20, 30
# every other training window (neighbours are nearly identical), each seen for train.max_epochs:
# twice the windows of stride 4 for half the epochs, the same steps, beat it on the validation
# and calibration flights at two seeds (BENCHMARKS.md)
stride_train: 2
stride_val: 2     # every other validation window (early stopping only)
stride_test: 1    # every test window
# The frame of the inputs and of the trajectory target. heading: each window turned about the up
# axis into the frame of the drone's yaw at its last step t (x ahead, y left, z up), so nothing
# says where on Earth or which way the drone flies; predictions are turned back to ENU.
# enu: east, north, up (the paper's variant).
frame: heading
# Per-step input channels (mlfst/kinematics.py computes the derived ones per window):
#   rel_x, rel_y, rel_z: position relative to t, heading frame
#   vel_x, vel_y, vel_z: velocity, heading frame
#   yaw_rel_sin, yaw_rel_cos: yaw relative to the yaw at t
#   pitch, roll: attitude without its yaw (about the body's x axis, right, and y, forward)
#   wind_x, wind_y: the anemometer's flow as a vector in the heading frame
#   battery_current_rel, battery_voltage_rel: the change from the value at t over the window's
#     mean level (throttle changes, whatever the pack or airframe)
#   and, as they are: wind speed, body-frame rates and accelerations (physical units; FRD:
#     x forward, y right, z down).
# No input at an absolute level that ties the model to one route, airframe, pack or mission: no
# position or heading (experiment=route_aware adds e and n back), no height above the first fix
# (a log that starts in the air, or whose GPS altitude drifts, would move it), no battery level.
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
# Trajectory target (what the head learns, metres in `frame`): cv_residual = displacement from
# the last observed position minus the constant-velocity extrapolation (the head learns the
# correction); displacement = the plain displacement; absolute = position relative to take-off
# (the paper's; frame enu only).
target: cv_residual
# State anticipation: the anticipation head predicts the five-state label this many seconds
# after t (each at most hs / resample_hz).
anticipate_s: [1, 2, 3]
# Training windows only: each is mirrored (x -> -x in the heading frame: left and right swap, the
# M100 flies along its body y axis) with this probability,
# so that a route flown one way round teaches turns both ways. Rotation and translation need no
# augmentation: the heading frame and the positions relative to t are invariant to them.
# hold_s: each training flight's longest airborne hover held for this many seconds (seeded
# blocks of its steps, data/streams.py's hover hold), added as a flight of its own. R1's hovers
# all end in a departure within seconds; without these, a hover teaches that a departure is
# coming.
# low_takeoffs: this many copies of each training flight's take-off, each levelling off at a
# seeded height in low_takeoff_m metres above the ground (data/streams.py's cut_climb, the low
# take-off protocol's construction), added as flights of their own. Every R1 take-off climbs on
# to 21 m or more; without these, a climb a few metres up teaches that it goes on to cruise.
augment:
  mirror: 0.5
  hold_s: 60.0
  low_takeoffs: 1
  low_takeoff_m: [1.0, 5.0]
# A still window's fallback (kinematics.with_still_fallback): where the window's positions never
# move faster than speeds_mps[0] over lag_s seconds and the anticipation head expects no change
# of state (change score below change[0]), the prediction is that last lag_s's drift held on,
# blended linearly into the model's up to speeds_mps[1] or change[1]. R1's hovers all end in a
# departure, which nothing in a still window announces; a spin-up to take off is announced (the
# throttle), and there the model's prediction stays. Chosen on the validation and calibration
# flights and their held hovers (BENCHMARKS.md). null: the model's prediction everywhere.
still:
  lag_s: 1.0
  speeds_mps: [0.05, 0.2]
  change: [0.2, 0.5]
