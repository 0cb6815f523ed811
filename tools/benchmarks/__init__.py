"""Benchmark groups for `wheelleg bench GROUP`.

Each group is one module here exposing `NAME: str`, `HELP: str` and
`run(quick: bool) -> dict[str, dict]` mapping a case name to its figures (see `timing.measure`).
Groups are discovered from this folder.
"""
