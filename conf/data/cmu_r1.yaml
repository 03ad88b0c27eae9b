# The CMU M100 package-delivery flights (the paper's Dataset-1), route R1 only.
raw_dir: data/raw
routes: [R1]
resample_hz: 10
# Rows further apart than this start a new segment; nothing is interpolated across a gap.
max_gap_s: 1.0
# A segment shorter than this many seconds (after resampling) is dropped and recorded.
min_segment_s: 6.0
airborne:
  # The drone draws well over this current only when its motors lift it (hover is about 18 A).
  min_current_a: 10.0
  # ... and is at least this high above its take-off altitude (GPS altitude drifts on the ground).
  min_height_m: 0.5
  # Short flickers of the airborne flag (seconds) are removed with a centred median filter.
  smooth_s: 1.0
