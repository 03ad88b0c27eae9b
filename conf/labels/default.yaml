# The paper's annotation rule made concrete: a state is on when its smoothed kinematic signal
# passes a threshold. The smoother is centred: labels are offline ground truth, and the model
# only ever sees the input window.
smooth_s: 1.0
ascend_min_vu_mps: 0.5       # smoothed vertical speed above this: ASCEND
descend_max_vu_mps: -0.5     # ... below this: DESCEND
hmsl_min_speed_mps: 1.0      # smoothed horizontal speed above this: horizontal movement
turn_min_yaw_rate_dps: 8.0   # |smoothed yaw rate| above this (airborne only): TURN
# HMSL means horizontal movement on a straight line: off while the drone turns.
hmsl_excludes_turn: true
