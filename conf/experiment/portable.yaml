# @package _global_
# The default model on the channels every PX4 and ArduPilot log has: position, velocity, attitude,
# body rates and accelerations. No wind (an autopilot logs no anemometer) and no battery (many
# logs have no battery monitor: voltage and current 0 throughout). The readers of autopilot logs
# pick it when a log lacks those channels (docs/DESIGN.md, "Your own drones"); reported beside the
# default in BENCHMARKS.md: `make repro EXPERIMENT=portable`.
windows:
  features: [rel_x, rel_y, rel_z, vel_x, vel_y, vel_z, yaw_rel_sin, yaw_rel_cos, pitch, roll,
             angular_x, angular_y, angular_z, linear_acceleration_x, linear_acceleration_y,
             linear_acceleration_z]
