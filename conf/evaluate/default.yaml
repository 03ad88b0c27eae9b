horizons_s: [1, 2, 3]
# The state is on when its probability reaches this.
threshold: 0.5
# The reported prediction region: a ball that holds the drone this share of the time (split
# conformal on the validation flights; any of 0.50, 0.51, ..., 0.99).
region_level: 0.9
# The online regions (`mlfst monitor`, and replayed over each test flight as model_online): each
# error paired with the radius given h earlier moves that drone's and horizon's log radius by
# online_gamma * (miss - (1 - region_level)); 0 keeps the calibrated radii.
online_gamma: 0.05
# Onsets of these states, alarmed by the anticipation head's probability `horizon_s` ahead
# (one of windows.anticipate_s). An onset counts as announced by an alarm that started at most
# max_lead_s before it, or at most late_s after it (a late one); an alarm is false when the state
# is off from its start through max_lead_s later. The alarm threshold is the one with the best
# recall that keeps to max_false_per_hour on the validation flights.
onsets:
  states: [TURN, ASCEND, DESCEND]
  horizon_s: 1
  max_lead_s: 3.0
  late_s: 1.0
  max_false_per_hour: 2.0
# Flight-level bootstrap: resamples of the test flights for every 95 % interval.
bootstrap: 1000
# Baselines, fitted on the training flights and scored on the model's test windows.
baselines:
  # Training windows sampled (seeded) to fit ridge and the forest and to tune the Kalman
  # filter's noise ratio.
  max_windows: 20000
  ridge_alpha: 1.0
  # kNN remembers training windows (all of them when null) and chooses k on validation windows.
  knn_max_windows: null
  knn_k: [1, 3, 5, 10, 20, 50]
  forest_trees: 100
# Each evaluated model is registered under this name in the project's MLflow store
# (models:/NAME/VERSION, used by `mlfst monitor --model`); empty to skip registration.
registered_model: mlfst
