"""The run's kernels: every warm-up is in a compile lane, and on an empty cache the lanes compile
everything a run dispatches, so the next process runs the main job without compiling."""

import json
import os
import subprocess
import sys
import textwrap

import pytest

from firmware.kernels.warmup import PARTS
from hal.jit import resolve
from tools.precompile import LANES

NAMES = [n for lane in LANES for n in lane]

# a fresh interpreter per step, counting the compiles that ran (not those `cache_only` refused)
PROBE = textwrap.dedent('''
    import json, sys
    from numba.core import event
    compiled = []

    class Seen(event.Listener):
        def on_start(self, ev):
            pass

        def on_end(self, ev):  # numba's Event.is_failed reads inverted: look at the exception
            if ev._exc_details is None or ev._exc_details[0] is None:
                fn = ev.data["dispatcher"].py_func
                compiled.append(f"{fn.__module__}.{fn.__qualname__}")

    event.register("numba:compile", Seen())
    from tools.precompile import load_kernels
    cold = load_kernels()
    if sys.argv[1:]:
        from tools.cli import main
        main(sys.argv[1:])
    print(json.dumps({"cold": cold, "compiled": sorted(set(compiled))}))
''')


def test_every_warm_up_is_in_one_lane_and_resolves():
    assert len(NAMES) == len(set(NAMES))
    parts = {f"{p.__module__}:{p.__name__}" for p in PARTS}
    assert parts <= set(NAMES), "a firmware warm-up part no lane compiles"
    assert {"plant.warmup:warm_up", "hal.warmup:warm_up"} <= set(NAMES)
    assert all(callable(resolve(n)) for n in NAMES)


def _probe(cache, *argv):
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    out = subprocess.run([sys.executable, "-c", PROBE, *argv], capture_output=True, text=True,
                         env=env, timeout=900, check=False)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1]), out.stderr


@pytest.mark.slow
def test_an_empty_cache_is_filled_and_the_next_run_compiles_nothing(tmp_path):
    first, err = _probe(tmp_path / "cache")
    assert first["cold"] == NAMES
    assert "compiling the numeric kernels" in err and "failed" not in err
    run = ["run", "speed-bumps", "--duration", "0.006", "--no-plot",
           "--out", str(tmp_path / "run.mcap")]
    second, _ = _probe(tmp_path / "cache", *run)
    assert second == {"cold": [], "compiled": []}, "the warm-ups miss a type the run dispatches"
