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
  # ... and is at least this high above its take-off altitude (GPS altitude drifts on the ground);
  # a log that began in the air has none, and is airborne by the current alone (prepare.began_in_air).
  min_height_m: 0.5
  # Short flickers of the airborne flag (seconds) are removed with a centred median filter.
  smooth_s: 1.0
# A flight that fails a check (mlfst validate lists them all) is skipped and recorded in
# reports/data_quality.json (skip), or stops the stage with the file, row and column (error).
on_bad_flight: skip
# Where the flights are (the CMU take-off site near Pittsburgh, with a wide margin): a flight whose
# fixes lie mostly outside is an error, reported as "latitude and longitude swapped" when they lie
# inside exchanged; a few fixes outside are glitch rows (on_glitch). alt: position_z (m) the site's
# flights log (the real ones: 258 to 377 m). null: no site check (the checks of the coordinate
# ranges and the plausibility checks remain).
site:
  lat: [40.0, 41.0]
  lon: [-80.5, -79.0]
  alt: [0.0, 1500.0]
# Physically impossible telemetry (a DJI M100 flies at up to about 18-22 m/s). Generous: the
# largest values in the 182 CMU flights with a GPS fix are in brackets, and no real flight comes
# near a limit. A row beyond one is a glitch.
plausibility:
  max_speed_mps: 40.0          # |logged velocity| (12.9 m/s)
  # distance between consecutive fixes over the time between them; GNSS jitter over the 0.06 to
  # 0.1 s between rows reaches 35 m/s
  max_jump_speed_mps: 60.0
  max_acceleration_mps2: 50.0  # |logged linear acceleration|, gravity included (20.4 m/s^2)
  max_angular_rate_rps: 10.0   # |logged angular velocity| (3.8 rad/s)
  # altitude relative to the ground (-13.8 to 107.7 m above take-off): a ground_alt column or
  # the monitor's --ground-alt when given, else the first good fix when it is on the ground;
  # a first fix in the air widens the lower limit by the upper (the ground may be up to 500 m
  # below it), so a drone joined mid-air can descend and land
  height_m: [-50.0, 500.0]
  quaternion_norm: [0.5, 1.5]  # the logged quaternion's length (1 +- 2e-7); zero: no attitude
  battery_voltage_v: [18.0, 26.4]    # the 6S pack: 3.0 to 4.4 V a cell (18.8 to 25.9 V)
  battery_current_a: [-50.0, 200.0]  # (-0.3 to 47.2 A)
  wind_speed_mps: [0.0, 60.0]        # the anemometer (0 to 18.1 m/s)
  # More glitch rows than this fraction of a flight's rows: the flight is bad (on_bad_flight),
  # a column is wrong rather than a row or two.
  max_glitch_fraction: 0.01
  # A stamp more than this ahead of the last good row is a glitch (a clock a day ahead), unless
  # 10 rows in a row follow it (the log went on after a pause: a new segment).
  max_time_jump_s: 60.0
# A glitch row (a single GNSS spike is common in real logs): drop_row drops it (prepare records
# every dropped row in reports/data_quality.json; the resampler interpolates across the 0.1 s it
# leaves, as across any row spacing under max_gap_s), skip_flight skips the flight (recorded),
# error stops the stage. mlfst validate reports glitch rows as errors whatever this says.
on_glitch: drop_row
