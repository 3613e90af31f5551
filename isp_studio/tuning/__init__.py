"""Tools that run many headless closed loops: `sweep` (a preset over scenarios × seeds),
`tune` (an Optuna study over a preset's parameters under its promises) and `compare` (two
presets on the same runs).

Nothing here imports viser; the runs are `runtime.Session`s in worker processes
(`tuning.workers`).
"""
