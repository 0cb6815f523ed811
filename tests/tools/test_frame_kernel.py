"""tools/frame_kernel.py: the kernel's decimal and byte writers against Python's own (the whole
records against the Python path: tests/tools/test_recorder.py)."""

from __future__ import annotations

import numpy as np

from tools.frame_kernel import _put_dec


def test_decimals_are_pythons_for_random_and_edge_values():
    rng = np.random.default_rng(5)
    edges = [0, 1, 9, 10, 11, 99, 100, 101, 999, 1000, 0x7FF, 0x1FFFFFFF, 10**18 - 1, 10**18,
             2**63 - 1]
    values = edges + [int(v) for v in rng.integers(0, 2**63 - 1, 500)] + [
        int(v) for v in rng.integers(0, 10**6, 500)]
    out = np.zeros(40, dtype=np.uint8)
    for v in values:
        end = _put_dec(out, 3, v)
        assert bytes(out[3:end]) == str(v).encode(), v
