"""The one numba decorator of every compiled kernel, numba's first dispatch without SciPy, the
constant message of a slice shape mismatch, and the once-per-installation compile split over
processes.

`kernel` is numba's `njit` with the cache on and fastmath off: fastmath would let LLVM
reassociate sums, so a kernel's result would no longer be the IEEE result its reference is
tested against (and could differ between machines). The firmware's kernels use it through
`firmware.kernels.jit`.

numba's first dispatch in a process loads its lowering registries, and with them numba imports
SciPy's BLAS (`scipy.linalg`, a few hundred ms) for `np.dot` and friends whenever SciPy is
installed, and cffi (with pycparser's lexer, ~70 ms) to type cffi functions. No kernel uses
BLAS, LAPACK or cffi, so the warm-ups dispatch inside `registries_without_scipy`: the registries
load as numba loads them without SciPy and cffi, and a kernel calling a BLAS routine would fail
to compile, which the kernel tests see.

A fresh installation compiles every kernel once (numba compiles in one thread, holding the
GIL), then loads them from numba's on-disk cache. `load_or_compile` runs the warm-ups ("module:
function" names, grouped in lanes) and, when some would compile, compiles the lanes side by side:
the first in this process, each other one in a child process of its own (forked: it starts
with this process's imports), which fills the same cache; this process then loads the
children's kernels from it. A warm-up is found cold by running it inside `cache_only`, where a
kernel that is not in the cache raises instead of compiling, so a warm installation pays only
the cache loads it would pay anyway.

A kernel's array slice assignment calls numba's shape-mismatch error, whose CPU overload formats
the shapes into its message; compiling those string overloads cost a few CPU s in every
compiling process. From a process's first compile on, the mismatch raises numba's constant
message instead (`_PlainShapeMessage`).
"""

from __future__ import annotations

import importlib
import os
import subprocess
import sys
import tempfile
import threading
import traceback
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

inlined = numba.njit(cache=True, fastmath=False, nogil=True, error_model="numpy",
                     no_cfunc_wrapper=True, inline="always")
"""Decorate a small helper of kernels as a kernel inlined into its callers' numba IR: it is
typed with each call, not compiled once per distinct argument type (numba compiles a separate
specialisation for every literal argument, e.g. a constant reason code or byte count). The
operations and their order are the callee's, so the result is the same as a call."""

_UNUSED = (
    "scipy.linalg.cython_blas",  # what numba.np.linalg.ensure_blas imports
    "cffi",  # what numba.core.typing.cffi_utils imports (building pycparser's lexer)
)
"""Modules numba's registries import when installed, for features no kernel uses."""
_COMPILE = "numba:compile"  # numba's event around compiling one kernel for one signature
_SHAPE_MESSAGE = "cannot assign slice from input of different size"  # numba's generic target's


def _raise_shape_mismatch(src_shapes: tuple, index_shape: tuple) -> None:
    """What a compiled slice assignment calls when the shapes differ (lowered by `_plain`)."""
    raise ValueError(_SHAPE_MESSAGE)


@numba.extending.overload(_raise_shape_mismatch)
def _plain(src_shapes: object, index_shape: object) -> Callable:
    def impl(src_shapes: object, index_shape: object) -> None:
        raise ValueError(_SHAPE_MESSAGE)

    return impl


class _PlainShapeMessage(event.Listener):
    """At a process's first compile, a slice assignment's shape mismatch gets a constant message.

    numba's CPU target builds the message from the shapes with f-strings, `str.join` and integer
    formatting: compiling those string overloads costs a few CPU s in every compiling process
    (they are not disk-cached) for a message that no correct kernel ever raises. The mismatch
    still raises ValueError, with the message numba's generic target gives."""

    done = False  # stays registered: removing a listener during numba's broadcast skips the next

    def on_start(self, ev: event.Event) -> None:
        if not self.done:
            from numba.np import arrayobj

            if hasattr(arrayobj, "raise_with_shape_context"):  # the stub `fancy_setslice` calls
                arrayobj.raise_with_shape_context = _raise_shape_mismatch
            self.done = True

    def on_end(self, ev: event.Event) -> None:
        pass


event.register(_COMPILE, _PlainShapeMessage())


@contextmanager
def registries_without_scipy() -> Iterator[None]:
    """numba's registries load (at the first dispatch) as if SciPy's BLAS and cffi were absent."""
    absent = [m for m in _UNUSED if m not in sys.modules]  # one imported already: nothing to save
    for m in absent:
        sys.modules[m] = None  # an import of it raises ImportError (the import protocol)
    try:
        yield
    finally:
        for m in absent:
            if sys.modules.get(m, 0) is None:
                del sys.modules[m]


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


class _Forked:
    """A forked compile worker, waited for like a `subprocess.Popen`."""

    def __init__(self, pid: int) -> None:
        self.pid = pid

    def wait(self) -> int:
        return os.waitstatus_to_exitcode(os.waitpid(self.pid, 0)[1])


def _spawn(lane: Sequence[str], err: IO[bytes]) -> tuple[_Forked | subprocess.Popen, IO[bytes]]:
    """A child running the warm-ups of `lane`; its stderr goes to `err` (no pipe to fill).

    Forked where the platform forks and this process runs one thread (a fork copies only the
    calling thread, so another's locks could stay held): the child starts with the imports and
    numba's registries already loaded, about a second of a fresh interpreter. Otherwise a fresh
    interpreter."""
    if _FORK and threading.active_count() == 1:
        sys.stdout.flush()
        sys.stderr.flush()  # else the child would write the parent's pending output again
        pid = os.fork()
        if pid == 0:  # the child: run the lane, leave without the parent's exit handlers
            code = 1
            try:
                os.dup2(err.fileno(), 2)
                os.dup2(os.open(os.devnull, os.O_WRONLY), 1)
                code = main(lane)
            except BaseException:
                traceback.print_exc()
            finally:
                sys.stderr.flush()
                os._exit(code)
        return _Forked(pid), err
    child = subprocess.Popen([sys.executable, "-c", _CHILD, *lane], stdin=subprocess.DEVNULL,
                             stdout=subprocess.DEVNULL, stderr=err)
    return child, err


_FORK = hasattr(os, "fork")  # POSIX; elsewhere a compile worker is a fresh interpreter


def main(argv: Sequence[str]) -> int:
    """Run warm-ups `argv` (a compile worker: filling numba's cache is its whole output)."""
    for name in argv:
        resolve(name)()
    return 0
