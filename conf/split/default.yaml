# By flight, never by window: neighbouring windows share all but one step.
train: 0.70
val: 0.15
test: 0.15
seed: ${seed}
# The share of the validation flights that calibrate the regions and the onset thresholds
# (stride 1); the rest stop training early and choose the checkpoint. 0: the same flights do both.
calibrate: 0.5
