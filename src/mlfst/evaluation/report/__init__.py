"""Report: the writers of the evaluation's files into a folder the caller names.

`files`: results.json, metrics.json, the DVC plot data (plots/*.csv) and every metric name;
`markdown`: report.md (the opening table and at most five sentences first), the figures and
the console table; `generalise`: its Generalisation section; `regions_anticipation`: its regions and
anticipation sections; `plotting`: headless matplotlib, figures written atomically.

Rule: reads an `Evaluation` and the protocols' summaries; may import result, scoring and the
baselines' and protocols' names (`baselines.suite`, `protocols.base`); never the model, the
stages, MLflow, DVC paths or the monitor. Rewording report.md reruns only the evaluate stage.
"""
