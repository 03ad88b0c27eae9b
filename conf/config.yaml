# Root of the Hydra configuration. `mlfst params` composes it into params.yaml, which the DVC
# stages read; `dvc exp run -S ...` composes it through DVC's Hydra integration.
defaults:
  - data: cmu_r1
  - labels: default
  - split: default
  - windows: default
  - model: mlfst
  - train: default
  - trainer: default
  - evaluate: default
  - studies: default
  - _self_
  - experiment: null

seed: 42
