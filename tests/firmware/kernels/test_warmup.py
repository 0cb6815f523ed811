"""The boot warm-up loads every kernel without making numba import SciPy's BLAS."""

import subprocess
import sys
import textwrap

import pytest

pytest.importorskip("scipy")  # without SciPy there is nothing to keep out


def test_warm_up_loads_the_kernels_without_importing_scipy_linalg():
    # a fresh interpreter: numba's registries load once a process, at its first dispatch
    code = textwrap.dedent("""
        import sys
        from firmware.kernels.warmup import warm_up
        warm_up()
        assert "scipy.linalg" not in sys.modules, "numba imported scipy.linalg at warm-up"
        assert "scipy.linalg.cython_blas" not in sys.modules  # the block is lifted again
        import scipy.linalg.cython_blas  # and SciPy stays importable for anyone else
        print("ok")
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "ok"
