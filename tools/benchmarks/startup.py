"""Start-up: wall time from launching `wheelleg run` to its first lockstep tick, warm.

A fresh interpreter is started the way the console script starts (`tools.cli.main`) with the
README's main job (`run speed-bumps`, one tick); it reports when `Lockstep.step` is first entered,
measured from just before the parent launched it. So the figure holds the interpreter start, the
imports, loading the compiled kernels from numba's cache, planning the run, opening the buses and
the log and booting the firmware. One untimed launch first fills the caches (a cold first run
compiles every kernel: that is the once-per-installation cost, not timed here).

The launches run as Python does by default: the sources' bytecode is cached in `__pycache__` at
their first import. An environment that forbids it (PYTHONDONTWRITEBYTECODE, `-B`) is dropped
for them: there every launch compiles the project's modules from source (~0.3 s here), which a
user's installation pays once.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from tools.benchmarks.timing import summarize_ns

NAME = "startup"
HELP = "warm start of `wheelleg run` to its first tick (fresh interpreter)"
MARK = "first-tick-ns "

_CHILD = f"""
import sys, time
t0 = int(sys.argv[1])
from hal import jit
from tools import harness
if sys.argv[3] == "serial":  # a cold cache compiled in this one process (the comparison)
    jit.parallel_workers = lambda: 1
step = harness.Lockstep.step
def first(self):
    if self.tick == 0:
        print({MARK!r} + str(time.time_ns() - t0), flush=True)
    step(self)
harness.Lockstep.step = first
from tools.cli import main
sys.exit(main(["run", "speed-bumps", "--duration", "0.003", "--no-plot", "--out", sys.argv[2]]))
"""


def first_tick_ns(out: Path, cache: Path | None = None, *, serial: bool = False) -> int:
    """One launch: ns from just before the launch to the first tick. `cache`: numba's cache
    folder (default: next to the sources); `serial`: a cold cache compiles in one process."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
    env.pop("PYTHONDONTWRITEBYTECODE", None)  # Python's default: bytecode cached (docstring)
    if cache is not None:
        env["NUMBA_CACHE_DIR"] = str(cache)
    t0 = time.time_ns()
    done = subprocess.run(
        [sys.executable, "-c", _CHILD, str(t0), str(out), "serial" if serial else "lanes"],
        capture_output=True, text=True, env=env, check=False,
    )
    lines = [ln for ln in done.stdout.splitlines() if ln.startswith(MARK)]
    if done.returncode != 0 or not lines:
        tail = (done.stderr.strip().splitlines() or ["no output"])[-1]
        raise RuntimeError(f"startup benchmark: the run failed: {tail}")
    return int(lines[0][len(MARK):])


def run(quick: bool) -> dict[str, dict]:
    with tempfile.TemporaryDirectory() as d:
        out = Path(d) / "startup.mcap"
        first_tick_ns(out)  # fills the caches
        samples = [first_tick_ns(out) for _ in range(2 if quick else 5)]
    fig = summarize_ns(samples)
    fig["median_s"] = fig["median_us"] / 1e6
    return {"warm start of `wheelleg run` to the first tick": fig}
