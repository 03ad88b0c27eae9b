horizons_s: [1, 2, 3]
# Ridge regression baseline: fitted on at most this many training windows.
ridge_alpha: 1.0
ridge_max_windows: 20000
# The state is on when its probability reaches this.
threshold: 0.5
# Each evaluated model is registered under this name in the project's MLflow store
# (models:/NAME/VERSION, used by `mlfst monitor --model`); empty to skip registration.
registered_model: mlfst
