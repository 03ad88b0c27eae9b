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
# A flight that fails a check (mlfst validate lists them all) is skipped and recorded in
# reports/data_quality.json (skip), or stops the stage with the file, row and column (error).
on_bad_flight: skip
# Where the flights are (the CMU take-off site near Pittsburgh, with a wide margin): a fix outside
# is an error, reported as "latitude and longitude swapped" when it lies inside exchanged.
# null: no site check (the checks of the coordinate ranges remain).
site:
  lat: [40.0, 41.0]
  lon: [-80.5, -79.0]
