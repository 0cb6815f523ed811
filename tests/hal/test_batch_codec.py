"""hal/batch_codec.py: the compiled batch encoder gives the generated codecs' bytes, bit for bit."""

import random
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from hal.batch_codec import BatchEncoder, encode_rows, warm_up_from
from hal.codec import load_protocol
from hal.errors import ProtocolError

PROTO = load_protocol()
TPDO = [PROTO.node_message(n, "TPDO") for n in PROTO.cylinders]
RPDO = [PROTO.node_message(n, "RPDO") for n in PROTO.cylinders]


def _values(rng, codecs, n_rows):
    """Per payload signal: values inside, at and beyond the DBC range, and exact ties."""
    out = []
    for s in codecs[0].payload_specs:
        lo, hi = s.minimum, s.maximum
        span = hi - lo
        row = []
        for _ in range(n_rows):
            kind = rng.random()
            if kind < 0.6:
                x = rng.uniform(lo, hi)
            elif kind < 0.8:
                x = rng.uniform(lo - span, hi + span)  # saturates
            elif kind < 0.9:  # an exact tie between two raw counts: round half to even
                x = (rng.randint(int(lo / s.scale), int(hi / s.scale)) + 0.5) * s.scale + s.offset
            else:
                x = rng.choice([lo, hi, 0.0, -0.0, 1e300, -1e300])
            row.append(x)
        out.append(row)
    return np.array(out)


@pytest.mark.parametrize("codecs", [TPDO, RPDO], ids=["TPDO", "RPDO"])
def test_the_kernel_encodes_exactly_as_the_generated_codecs(codecs):
    rng = random.Random(3)
    fast, ref = BatchEncoder(codecs), BatchEncoder(codecs)
    start = np.array([rng.randrange(15) for _ in codecs], dtype=np.int64)
    fast.counters[:], ref.counters[:] = start, start
    for _ in range(500):
        fast.values[:] = ref.values[:] = _values(rng, codecs, len(codecs))
        assert fast.encode() == ref.encode_reference()
        assert (fast.counters == ref.counters).all()
    assert set(fast.counters.tolist()) <= set(range(15))


@pytest.mark.parametrize("codecs", [TPDO, RPDO], ids=["TPDO", "RPDO"])
def test_encoding_from_rows_is_the_generated_codecs_bit_for_bit(codecs):
    """`encode_from` (rows copied and encoded in one compiled call) against the generated
    codecs, for array rows and, through numpy's copy, for lists and a broadcast row."""
    rng = random.Random(5)
    warm_up_from(len(codecs[0].payload_specs), len(codecs))
    fast, ref = BatchEncoder(codecs), BatchEncoder(codecs)
    for k in range(400):
        vals = _values(rng, codecs, len(codecs))
        rows = tuple(vals) if k % 5 else tuple(r.tolist() for r in vals)
        if k % 17 == 3:
            rows = (vals[0][:1], *rows[1:])  # one value for every frame: numpy broadcasts it
            vals[0] = vals[0][0]
        ref.values[:] = vals
        assert tuple(fast.encode_from(rows)) == tuple(ref.encode_reference())
        assert (fast.values == vals).all() and (fast.counters == ref.counters).all()
    with pytest.raises(ValueError):
        fast.encode_from((vals[0][:2], *rows[1:]))
    with pytest.raises(ProtocolError, match="payload rows"):
        fast.encode_from(tuple(vals[:-1]))


def test_a_non_finite_row_value_raises_as_encode_does():
    """The kernel refuses the batch and the reference raises, counters as `encode` leaves them."""
    rows = (np.ones(6), np.ones(6), np.array([1.0, 2.0, np.inf, 0.0, 0.0, 0.0]))
    fast, ref = BatchEncoder(TPDO), BatchEncoder(TPDO)
    fast.counters[:] = ref.counters[:] = 4
    ref.values[:] = rows
    with pytest.raises(OverflowError):
        ref.encode()
    with pytest.raises(OverflowError):
        fast.encode_from(rows)
    assert fast.counters.tolist() == ref.counters.tolist() == [5, 5, 4, 4, 4, 4]


def test_a_non_finite_value_raises_as_the_reference_and_leaves_the_counters():
    enc = BatchEncoder(TPDO)
    enc.counters[:] = 7
    enc.values[:] = 1.0
    enc.values[2, 3] = np.nan
    raw = np.zeros((6, 8), dtype=np.uint8)
    assert encode_rows(enc.values, enc.counters, enc._sig, TPDO[0].counter_shift,
                       TPDO[0].crc_byte, enc._seeds, np.arange(256), 15, raw) == 1
    assert (enc.counters == 7).all()
    with pytest.raises(ValueError):
        enc.encode()
    with pytest.raises(ValueError):
        TPDO[3].encode((1.0, 1.0, float("nan")), 7)


def test_messages_of_different_layouts_are_refused():
    with pytest.raises(ProtocolError, match="not laid out as"):
        BatchEncoder([TPDO[0], RPDO[1]])
    with pytest.raises(ProtocolError, match="no messages"):
        BatchEncoder([])


def test_the_first_encoder_loads_its_kernel_without_importing_scipy_linalg():
    """Built first in a process (the plant devices are, before the firmware boots), it is the
    first numba dispatch: it must not make numba import SciPy's BLAS (hal/jit.py)."""
    pytest.importorskip("scipy")
    code = textwrap.dedent("""
        import sys
        from hal.batch_codec import BatchEncoder
        from hal.codec import load_protocol
        p = load_protocol()
        BatchEncoder([p.node_message(n, "TPDO") for n in p.cylinders])
        assert "scipy.linalg" not in sys.modules, "numba imported scipy.linalg"
        print("ok")
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "ok"
