"""Sweeps and Monte Carlo over the run path, on Dask.

`sweep_spec` reads a sweep file, `plan` expands it into deterministic points (validated before
anything runs), `engine` runs callables on a Dask cluster, `worker` runs one point through
`tools.lockstep_runner.run_scenario`, `table` keeps the results (Parquet), `summary` and
`sweep_report` read them, `criteria` parses `--pass` expressions.
"""
