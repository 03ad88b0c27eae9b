# Your own fleet's logs instead of the CMU flights: a folder of PX4 ULogs (.ulg), ArduPilot
# DataFlash logs (.bin), MAVLink telemetry logs (.tlog), CMU-format CSVs and CSVs with a column map
# (columns.yaml; mlfst/data/logs/mapped.py), mixed as you like. Every log is a flight (a log
# named by a number is that flight; others are numbered after the largest); a parameters.csv
# beside them is optional (flight, speed, payload, altitude, date, local_time, route).
#   mlfst params data=fleet experiment=portable && dvc repro      (README, "Your own drones")
# The same stages, labels, split by flight, model, report and MLflow runs as for the CMU flights.
raw_dir: data/fleet
# null: every flight of the folder, whatever parameters.csv says of routes
routes: null
resample_hz: 10
max_gap_s: 1.0
min_segment_s: 6.0
airborne:
  # a log without a battery monitor has no current: airborne is then the height alone; a log
  # that began in the air (lifting at its first row, later below that fix) by the current alone
  min_current_a: 10.0
  min_height_m: 0.5
  smooth_s: 1.0
on_bad_flight: skip
# your fleet flies anywhere: no site box (the coordinate and plausibility checks remain)
site: null
# As conf/data/cmu_r1.yaml; the battery voltage range is for a 6S pack and is scaled to each log's
# own pack (its cells: BAT1_N_CELLS in PX4, else estimated from the highest voltage at 4.2 V a
# cell); a log without a battery (or wind) has that range unchecked.
plausibility:
  max_speed_mps: 40.0
  max_jump_speed_mps: 60.0
  max_acceleration_mps2: 50.0
  max_angular_rate_rps: 10.0
  height_m: [-50.0, 500.0]
  quaternion_norm: [0.5, 1.5]
  battery_voltage_v: [18.0, 26.4]
  battery_current_a: [-50.0, 200.0]
  wind_speed_mps: [0.0, 60.0]
  max_glitch_fraction: 0.01
  max_time_jump_s: 60.0
on_glitch: drop_row
