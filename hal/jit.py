"""The one numba decorator of every compiled kernel, numba's first dispatch without SciPy, and
the once-per-installation compile split over processes.

`kernel` is numba's `njit` with the cache on and fastmath off: fastmath would let LLVM
reassociate sums, so a kernel's result would no longer be the IEEE result its reference is
tested against (and could differ between machines). The firmware's kernels use it through
`firmware.kernels.jit`.

numba's first dispatch in a process loads its lowering registries, and with them numba imports
SciPy's BLAS (`scipy.linalg`, a few hundred ms) for `np.dot` and friends whenever SciPy is
installed. No kernel uses BLAS or LAPACK, so the warm-ups dispatch inside
`registries_without_scipy`: the registries load as numba loads them without SciPy, and a kernel
calling a BLAS routine would fail to compile, which the kernel tests see.

A fresh installation compiles every kernel once (numba compiles in one thread, holding the
GIL), then loads them from numba's on-disk cache. `load_or_compile` runs the warm-ups ("module:
function" names, grouped in lanes) and, when some would compile, compiles the lanes side by side:
the first in this process, each other one in a child process of its own, which fills the same
cache; this process then loads the children's kernels from it. A warm-up is found cold by
running it inside `cache_only`, where a kernel that is not in the cache raises instead of
compiling, so a warm installation pays only the cache loads it would pay anyway.
"""

from __future__ import annotations

import importlib
import os
import subprocess
import sys
import tempfile
from collections.abc import Callable, Iterator, Sequence
from contextlib import ExitStack, contextmanager
from typing import IO

import numba
from numba.core import event

from hal.errors import WheellegError

kernel = numba.njit(cache=True, fastmath=False, nogil=True, error_model="numpy",
                    no_cfunc_wrapper=True)
"""Decorate a function as a compiled kernel (no C-callable twin: no kernel is passed as a
function pointer, and building one costs about 7 % of a cold compile)."""

_SCIPY_BLAS = "scipy.linalg.cython_blas"  # what numba.np.linalg.ensure_blas imports
_COMPILE = "numba:compile"  # numba's event around compiling one kernel for one signature


@contextmanager
def registries_without_scipy() -> Iterator[None]:
    """numba's registries load (at the first dispatch) as if SciPy were absent: no BLAS import."""
    if _SCIPY_BLAS in sys.modules:  # already imported by someone: nothing to save
        yield
        return
    sys.modules[_SCIPY_BLAS] = None  # an import of it raises ImportError (the import protocol)
    try:
        yield
    finally:
        if sys.modules.get(_SCIPY_BLAS, 0) is None:
            del sys.modules[_SCIPY_BLAS]


class NotCached(WheellegError, RuntimeError):
    """A kernel would have compiled inside `cache_only` (its machine code is not in the cache)."""


class _RefuseCompile(event.Listener):
    def on_start(self, ev: event.Event) -> None:
        fn = ev.data["dispatcher"].py_func
        raise NotCached(f"{fn.__module__}.{fn.__qualname__} is not in numba's cache")

    def on_end(self, ev: event.Event) -> None:
        pass


@contextmanager
def cache_only() -> Iterator[None]:
    """Kernels dispatched inside load from numba's cache; one that would compile raises
    `NotCached` instead (before any work: numba announces a compile before it starts)."""
    listener = _RefuseCompile()
    event.register(_COMPILE, listener)
    try:
        yield
    finally:
        event.unregister(_COMPILE, listener)


def resolve(name: str) -> Callable[[], None]:
    """The warm-up function `name` ("package.module:function")."""
    module, _, attr = name.partition(":")
    return getattr(importlib.import_module(module), attr)


def is_cached(name: str) -> bool:
    """Run warm-up `name` inside `cache_only`: True if it loaded everything from the cache."""
    try:
        with cache_only():
            resolve(name)()
    except NotCached:
        return False
    return True


def parallel_workers() -> int:
    """The processes a cold compile may run side by side: the CPUs this process may use."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def load_or_compile(
    lanes: Sequence[Sequence[str]], *, workers: int | None = None,
    on_cold: Callable[[int, int], None] | None = None,
) -> list[str]:
    """Run every warm-up of `lanes`; the cold ones compile lane by lane in up to `workers`
    processes (default `parallel_workers()`; lane 0 here, the rest in child processes).

    `on_cold(cold_warm_ups, processes)` is told before a compile starts. Returns the warm-ups
    that were cold, in lane order. A child that fails costs only time: its warm-ups then
    compile here."""
    cold = [[n for n in lane if not is_cached(n)] for lane in lanes]
    cold = [lane for lane in cold if lane]
    names = [n for lane in cold for n in lane]
    if not names:
        return []
    n_proc = max(1, min(len(cold), parallel_workers() if workers is None else workers))
    if on_cold is not None:
        on_cold(len(names), n_proc)
    away = cold[1:n_proc]  # one child each; lanes beyond the processes stay here
    here = [n for lane in cold[:1] + cold[n_proc:] for n in lane]
    with ExitStack() as files:
        children = [_spawn(lane, files.enter_context(tempfile.TemporaryFile())) for lane in away]
        for name in here:
            resolve(name)()
        for child, err in children:
            if child.wait() != 0:
                err.seek(0)
                tail = err.read().decode(errors="replace").strip().splitlines() or ["no output"]
                print(f"kernel compile worker failed ({tail[-1]}); compiling here",
                      file=sys.stderr)
    for name in (n for lane in away for n in lane):
        resolve(name)()  # loads what the child compiled
    return names


_CHILD = "import sys; from hal.jit import main; sys.exit(main(sys.argv[1:]))"


def _spawn(lane: Sequence[str], err: IO[bytes]) -> tuple[subprocess.Popen, IO[bytes]]:
    """A child running the warm-ups of `lane`; its stderr goes to `err` (no pipe to fill)."""
    child = subprocess.Popen([sys.executable, "-c", _CHILD, *lane], stdin=subprocess.DEVNULL,
                             stdout=subprocess.DEVNULL, stderr=err)
    return child, err


def main(argv: Sequence[str]) -> int:
    """Run warm-ups `argv` (a compile worker: filling numba's cache is its whole output)."""
    for name in argv:
        resolve(name)()
    return 0
