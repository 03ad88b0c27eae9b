"""Protocols: the generalisation protocols behind one interface, on one code path.

`base`: PROTOCOLS (each one's title and where its windows come from), `evaluate_test` (a
split's test windows), `summary` (what every protocol reports) and `headline` (its metric
names). `score`: `evaluate_windows`, the one code path every protocol is scored on. `streams`:
the protocols whose windows are streams built from the test flights (`run_streams`).
`leave_out`: leave one value out's split rule (stages `leave-out-train`, `leave-out` run it).

Rule: may import result, scoring, baselines, `mlfst.data` and the model; never report, stages,
MLflow, DVC paths or the monitor. The evaluate stage gathers the protocols side by side
(`stages.evaluate.gather_protocols`).
"""
