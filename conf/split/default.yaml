# By flight, never by window: neighbouring windows share all but one step.
train: 0.70
val: 0.15
test: 0.15
seed: ${seed}
