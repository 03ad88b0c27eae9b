"""The data side: raw CMU flights to the windows the model trains on, one stage per module.

`schema` (the CMU format) and `validate` (its checks and readers) under `download` and
`prepare` (flights resampled onto one grid, the per-step physics of `mlfst.kinematics`), then
`labels` (flight states), `split` (train / val / test flights), `windows` (input windows, future
targets, scaling) and `batches` (the Lightning data module over them).
"""
