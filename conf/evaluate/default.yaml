horizons_s: [1, 2, 3]
# The state is on when its probability reaches this.
threshold: 0.5
# The reported prediction region: a ball that holds the drone this share of the time (split
# conformal on the validation flights; any of 0.50, 0.51, ..., 0.99).
region_level: 0.9
# The online regions (`mlfst monitor`, and replayed over each test flight as model_online): each
# error paired with the radius given h earlier moves that drone's and horizon's log radius by
# online_gamma * (miss - (1 - region_level)), never below the calibrated radius; 0 keeps the
# calibrated radii.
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
  # ridge's alpha: the candidate with the lowest mean 3-D error on validation windows
  ridge_alphas: [0.01, 0.1, 1.0, 10.0, 100.0, 1000.0, 10000.0]
  # fit every learned baseline on its training windows and their mirror images, as the model
  # is trained (needs heading-frame features that all have a mirror image; off otherwise)
  mirror: true
  # kNN remembers training windows (all of them when null) and chooses k on validation windows.
  knn_max_windows: null
  knn_k: [1, 3, 5, 10, 20, 50]
  # The state and anticipation forests. 50 trees: on the validation windows macro F1 0.9621
  # against 0.9625 with 100 (anticipation F1 within 0.003), in half the fit time.
  forest_trees: 50
  # gradient-boosted trees on window summaries, one per horizon and axis (early stopping)
  boosting:
    max_iter: 200
    learning_rate: 0.1
# Each evaluated model is registered under this name in the project's MLflow store
# (models:/NAME/VERSION, used by `mlfst monitor --model`); empty to skip registration.
registered_model: mlfst
# Leave-one-value-out: a model trained with every flight of one planned value held out, and
# scored on those flights. `make repro` trains `pipeline` (the top edge of the altitude grid: no
# training flight climbs that high); `make studies` the others (studies/dvc.yaml): a speed edge,
# an inner speed, an inner altitude, and one date.
leave_out:
  pipeline: altitude=100
  studies: [speed=12, speed=8, altitude=50, date=2019-07-15]
# The protocols built from the test flights (`mlfst.data.streams`), each seeded by `seed`.
protocols:
  joined_midair:
    drift_m: [3.0, 7.0]     # size of the linear altitude drift over the stream (seeded sign)
    min_left_s: 60.0        # the join leaves at least this much of the flight
  hover_hold:
    hold_s: 120.0           # each stream: a real hover stretch held this long (streams.held)
    min_stretch_s: 1.0      # the shortest stretch held (after trimming its edges)
    trim_s: 0.2
    drift_m: [0.0, 7.0]     # downward altitude drift over the stream
  another_pack:
    current_scale: [0.5, 2.0]
    current_offset_a: [-3.0, 3.0]
    cells: [3, 4, 8, 12]    # the M100's pack is 6S
  low_takeoff:
    cut_m: [1.0, 5.0]       # the take-off cut at a seeded height above the ground (streams.cut_climb)
    after_s: 3.0            # each stream ends this long after the drone flies off
    depart_mps: 1.0         # flying off: the horizontal speed first reaches this
