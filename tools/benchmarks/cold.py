"""Cold first run: `wheelleg run` to its first tick on an empty kernel cache, once per case.

What a fresh installation pays once: every compiled kernel of the run compiled, in the lanes of
`tools.precompile` (two processes) and, for comparison in the same run, all in one process;
then the warm start on the cache the first launch filled. Each cold case is one launch (tens of
seconds, so no repetitions); on a shared machine read it with the load average it reports, and
with the CPU s the launch used (all its processes): the wall of two lanes is at least half of it.
"""

from __future__ import annotations

import os
import resource
import tempfile
from pathlib import Path

from tools.benchmarks.startup import first_tick_ns
from tools.benchmarks.timing import summarize_ns

NAME = "cold"
HELP = "cold first run of `wheelleg run` (empty kernel cache): compile lanes vs one process"


def _children_cpu_s() -> float:
    use = resource.getrusage(resource.RUSAGE_CHILDREN)  # every waited-for descendant
    return use.ru_utime + use.ru_stime


def _cold(d: Path, name: str, serial: bool) -> dict:
    load, cpu = os.getloadavg()[0], _children_cpu_s()
    fig = summarize_ns([first_tick_ns(d / f"{name}.mcap", d / name, serial=serial)])
    return {**fig, "median_s": fig["median_us"] / 1e6, "cpu_s": _children_cpu_s() - cpu,
            "load_avg_1min": load}


def run(quick: bool) -> dict[str, dict]:
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        res = {"cold first run, compile lanes": _cold(d, "lanes", False)}
        if not quick:
            res["cold first run, one process"] = _cold(d, "serial", True)
        warm = summarize_ns([first_tick_ns(d / "warm.mcap", d / "lanes") for _ in range(2)])
        res["warm start on that cache"] = {**warm, "median_s": warm["median_us"] / 1e6}
    return res
