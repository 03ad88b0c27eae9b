# @package _global_
# The default model with the route back in: the position east and north of the take-off point
# (`e`, `n`) as inputs. Every R1 flight flies one triangle from one site, so where the drone is
# says what comes next, as it does for the kNN baseline; on a route or site it never saw, that
# memory misleads. Mirroring is off (a mirrored route is another route). Reported beside the
# default: `make repro EXPERIMENT=route_aware`.
windows:
  features: [rel_x, rel_y, rel_z, vel_x, vel_y, vel_z, yaw_rel_sin, yaw_rel_cos, pitch, roll,
             wind_x, wind_y, wind_speed, battery_current_rel, battery_voltage_rel, angular_x,
             angular_y, angular_z, linear_acceleration_x, linear_acceleration_y,
             linear_acceleration_z, e, n]
  augment:
    mirror: 0.0
