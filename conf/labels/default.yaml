# The paper's annotation rule made concrete: a state is on when its smoothed kinematic signal
# passes a threshold. The smoother is centred: labels are offline ground truth, and the model
# only ever sees the input window.
smooth_s: 1.0
# Where the smoothing window sits: centred (offline ground truth: the label at t averages
# rows up to (round(smooth_s * hz) - 1) // 2 steps after t, 0.4 s at 1 s and 10 Hz, and TURN's
# central-difference yaw rate one step more, 0.5 s) or trailing (only rows up to t: the causal
# rule's). `mlfst.data.labels.label_lookahead_s` gives the look-ahead per state; the README
# and the report state it.
centred: true
ascend_min_vu_mps: 0.5       # smoothed vertical speed above this: ASCEND
descend_max_vu_mps: -0.5     # ... below this: DESCEND
hmsl_min_speed_mps: 1.0      # smoothed horizontal speed above this: horizontal movement
turn_min_yaw_rate_dps: 8.0   # |smoothed yaw rate| above this (airborne only): TURN
# HMSL means horizontal movement on a straight line: off while the drone turns.
hmsl_excludes_turn: true
