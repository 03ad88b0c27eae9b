horizons_s: [1, 2, 3]
# The state is on when its probability reaches this.
threshold: 0.5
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
