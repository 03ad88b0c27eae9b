"""Scoring: pure metrics of predictions against the truth, nothing else.

`metrics` (3-D, horizontal and vertical errors and their summaries, state metrics, best
baselines), `uncertainty` (the flight bootstrap and its paired intervals),
`regions_anticipation` (the regions' coverage, interval score and NLL; anticipation F1;
onset summaries), `coverage` (the conditional subsets, online radii replayed, coverage per
flight), `anticipation` (future-label targets, transition windows, onset detection).

Rule: numpy, scipy and scikit-learn only, beside `mlfst.STATES` and `mlfst.regions`; never the
model, the monitor, MLflow, DVC paths (`mlfst.paths`), nor another room of the evaluation.
"""
