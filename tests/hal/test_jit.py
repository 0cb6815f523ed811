"""`hal.jit`: `cache_only` refuses to compile, `load_or_compile` fills an empty cache from a
child process (forked or a fresh interpreter) and the parent then loads what the child compiled
(on a tiny kernel module); a slice assignment's shape mismatch raises the constant message; the
first dispatch imports neither SciPy's BLAS nor cffi."""

import json
import os
import subprocess
import sys
import textwrap

import numba
import numpy as np
import pytest

from hal.jit import NotCached, cache_only

MODULE = textwrap.dedent('''
    import numpy as np
    from hal.jit import kernel

    @kernel
    def _double(a):
        for i in range(a.size):
            a[i] *= 2.0

    @kernel
    def _negate(a):
        for i in range(a.size):
            a[i] = -a[i]

    def warm_double():
        _double(np.ones(3))

    def warm_negate():
        _negate(np.ones(3))

    def warm_negate_not_in_a_child():
        import os
        if os.getpid() != int(os.environ["PARENT_PID"]):
            raise RuntimeError("this warm-up fails in a child")
        warm_negate()
''')

# a fresh interpreter per step: what a process has compiled it keeps in memory
PROBE = textwrap.dedent('''
    import json, sys
    from numba.core import event
    compiled = []

    class Seen(event.Listener):  # compiles that ran (not those `cache_only` refused)
        def on_start(self, ev):
            pass

        def on_end(self, ev):  # numba's Event.is_failed reads inverted: look at the exception
            if ev._exc_details is None or ev._exc_details[0] is None:
                compiled.append(ev.data["dispatcher"].py_func.__name__)

    event.register("numba:compile", Seen())
    import os
    os.environ["PARENT_PID"] = str(os.getpid())
    import hal.jit
    from hal.jit import load_or_compile
    hal.jit._FORK = sys.argv[3] == "fork"
    lanes = json.loads(sys.argv[1])
    cold = load_or_compile(lanes, workers=int(sys.argv[2]))
    print(json.dumps({"cold": cold, "compiled_here": sorted(set(compiled))}))
''')


def _run(tmp_path, lanes, workers=2, start="fork"):
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache"),
           "PYTHONPATH": os.pathsep.join([str(tmp_path), *sys.path])}
    out = subprocess.run([sys.executable, "-c", PROBE, json.dumps(lanes), str(workers), start],
                         capture_output=True, text=True, env=env, timeout=300, check=False)
    assert out.returncode == 0, out.stderr[-2000:]
    return json.loads(out.stdout.strip().splitlines()[-1]), out.stderr


@pytest.fixture
def module(tmp_path):
    (tmp_path / "tiny_kernels.py").write_text(MODULE)
    return "tiny_kernels"


def test_cache_only_refuses_to_compile_a_kernel_not_in_the_cache():
    @numba.njit(cache=False)  # never in a cache, whatever ran before
    def _never_compiled(x):
        return x + 1.0

    with pytest.raises(NotCached, match="_never_compiled"), cache_only():
        _never_compiled(1.0)
    assert _never_compiled(1.0) == 2.0  # outside, it compiles as usual


@pytest.mark.parametrize("start", ["fork", "spawn"])
def test_a_child_fills_the_empty_cache_and_the_parent_loads_its_lane(tmp_path, module, start):
    lanes = [[f"{module}:warm_double"], [f"{module}:warm_negate"]]
    first, err = _run(tmp_path, lanes, start=start)
    assert first["cold"] == [f"{module}:warm_double", f"{module}:warm_negate"]
    assert first["compiled_here"] == ["_double"], "lane 1 belongs to the child"
    assert "failed" not in err
    second, _ = _run(tmp_path, lanes)
    assert second == {"cold": [], "compiled_here": []}, "a warm cache compiles nothing"


def test_one_process_compiles_every_lane_itself(tmp_path, module):
    lanes = [[f"{module}:warm_double"], [f"{module}:warm_negate"]]
    first, _ = _run(tmp_path, lanes, workers=1)
    assert first["compiled_here"] == ["_double", "_negate"]


@pytest.mark.parametrize("start", ["fork", "spawn"])
def test_a_failed_child_costs_only_time(tmp_path, module, start):
    lanes = [[f"{module}:warm_double"], [f"{module}:warm_negate_not_in_a_child"]]
    first, err = _run(tmp_path, lanes, start=start)
    assert "kernel compile worker failed (RuntimeError: this warm-up fails in a child)" in err
    assert first["compiled_here"] == ["_double", "_negate"], "the child's lane compiled here"


def test_a_slice_assignment_of_another_shape_raises_the_constant_message():
    @numba.njit(cache=False)  # compiled here: the message is chosen when a kernel compiles
    def _assign(a, b):
        a[1:3] = b

    a = np.zeros(4)
    _assign(a, np.ones(2))
    assert a.tolist() == [0.0, 1.0, 1.0, 0.0]
    with pytest.raises(ValueError, match=r"^cannot assign slice from input of different size$"):
        _assign(a, np.ones(3))


FIRST_DISPATCH = textwrap.dedent('''
    import sys
    import numpy as np
    import numba
    from hal.jit import registries_without_scipy
    kernel = numba.njit(cache=False)(lambda a: a.sum())
    with registries_without_scipy():
        kernel(np.ones(2))
    print(sorted(m for m in ("cffi", "scipy.linalg", "scipy.linalg.cython_blas")
                 if m in sys.modules))
    import cffi  # importable again after the first dispatch
''')


def test_the_first_dispatch_imports_neither_scipy_blas_nor_cffi():
    out = subprocess.run([sys.executable, "-c", FIRST_DISPATCH], capture_output=True, text=True,
                         timeout=300, check=False)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "[]"
