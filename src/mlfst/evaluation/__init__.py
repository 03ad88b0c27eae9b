"""The evaluation: the trained model and its baselines on held-out flights, into reports.

`evaluate` (the evaluate stage and `mlfst evaluate`) fills a `result.Evaluation` from
`metrics`, `baselines` / `baseline_suite` and `uncertainty` (flight bootstrap intervals);
`protocols` (streams built by `streams` from the test flights: joined mid-air, a held hover,
another battery) and `leave_out` (leave one planned value out) are the generalisation
protocols, `generalise` their summaries; `report` writes the markdown (`report_generalise` its
Generalisation section); `studies` and `study_report` train and compare the single-task and
other-seed models of studies/dvc.yaml.
"""
