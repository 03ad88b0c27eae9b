ws: 30            # input steps (3 s at 10 Hz)
hs: 30            # future steps; t+1, t+2, t+3 s are steps 10, 20, 30
stride_train: 4   # every 4th training window: neighbours are nearly identical
stride_val: 2     # every other validation window (early stopping only)
stride_test: 1    # every test window
# Per-step input channels, columns of the labelled table; rel_e, rel_n, rel_u are positions
# relative to the window's last step, computed per window. e and n are the position east and
# north of the take-off point (height is the third axis): every R1 flight flies one route from
# one site, so where the drone is tells the model what comes next (as it tells kNN). Leave them
# out for a model that must not depend on the route.
features:
  - rel_e
  - rel_n
  - rel_u
  - e
  - n
  - ve
  - vn
  - vu
  - height
  - wind_speed
  - wind_angle_sin
  - wind_angle_cos
  - battery_voltage
  - battery_current
  - orientation_x
  - orientation_y
  - orientation_z
  - orientation_w
  - yaw_sin
  - yaw_cos
  - angular_x
  - angular_y
  - angular_z
  - linear_acceleration_x
  - linear_acceleration_y
  - linear_acceleration_z
# Trajectory target (what the head learns, ENU metres): cv_residual = displacement from the last
# observed position minus the constant-velocity extrapolation (the head learns the correction);
# displacement = the plain displacement; absolute = position relative to take-off (the paper's).
target: cv_residual
