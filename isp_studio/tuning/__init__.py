"""Tools that run many headless closed loops: `sweep` (a preset over scenarios × seeds).

Nothing here imports viser; the runs are `runtime.Session`s in worker processes
(`tuning.workers`).
"""
