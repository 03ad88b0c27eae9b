"""The evaluation: the trained model and its baselines on held-out flights, into reports.

`evaluate` (the evaluate stage and `mlfst evaluate`) fills a `result.Evaluation` from
`metrics`, `baselines` / `baseline_suite` and `uncertainty` (flight bootstrap intervals);
`generalise` (turned and mirrored flights) and `lco` (leave-configuration-out) test other
splits; `report` writes the markdown; `studies` and `study_report` train and compare the
single-task and other-seed models of studies/dvc.yaml.
"""
