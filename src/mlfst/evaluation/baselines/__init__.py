"""Baselines: every reference predictor, defined and fitted in one place.

`predictors`: the pure cores (hold, constant velocity and acceleration, finite difference,
Kalman, ridge, kNN, boosting; the causal rule and the forest for states; persistence, the rule
held and the forest for anticipation). `suite`: `BaselineSuite`, fitted on a split's training
windows (k and alpha on its validation windows) for windows of the model's geometry
(`Geometry.of_model`, the one source of WS, HS, hz, scaling, target and anticipation horizons),
and the display names. `reference`: what the calibration flights give, the baselines' conformal
regions and the onset series.

Rule: may import scoring, `mlfst.data`, `mlfst.kinematics` and the model (for its geometry and
predictions); never protocols, report, stages, MLflow, DVC paths or the monitor.
"""
