# `make studies` (studies/dvc.yaml): the default pipeline again with these seeds (split and
# training), for the spread of the headline figures over test flights; seed 42, the default,
# is the pipeline's own run.
seeds: [1, 2, 3]
