"""One batch of E2E-protected frames (a leg's six TPDOs or six RPDOs) encoded in one compiled call.

The senders of the lockstep cycle send their frames in batches of one message kind, one frame per
node: the six drives answer a SYNC with six TPDOs, the firmware commands six RPDOs. Every message
of a batch has the same payload layout; only the data ID (so the CRC seed) and the alive counter
differ. `BatchEncoder.encode` packs the whole batch with `encode_rows`, a numba kernel over
preallocated arrays: the arithmetic of the generated `MessageCodec.encode` (hal/codec.py, the
reference the tests hold it to, bit for bit) without Python's per-operation cost:

    raw_j = round((x_j - offset_j) / scale_j), saturated to the bit field   (ties to even)
    v = OR_j (raw_j & mask_j) << start_j  |  (counter & 15) << counter_shift
    CRC = profile 1 CRC-8 over the data ID bytes, then every byte but the CRC byte (hal/e2e.py)

A value whose scaled form is not finite has no raw count: the batch is then encoded by the
reference, which raises as it always did (the senders never hand over one: the drives' samples
are finite, the actuator brakes a non-finite command before encoding).

`BatchEncoder.encode_from(rows)` is `encode` of a payload handed over as one array per signal
(a drive's sample): `encode_from_rows` copies them into `values` and calls `encode_rows` in the
same compiled call, and the frames come back as one tuple cut from the buffer by one
`struct` call.
"""

from __future__ import annotations

import struct
from collections.abc import Sequence

import numpy as np

from hal.codec import MessageCodec
from hal.e2e import COUNTER_MODULO, CRC8_TABLE
from hal.errors import ProtocolError
from hal.jit import kernel, registries_without_scipy

# columns of the per-signal layout array `sig`
SIG_OFFSET, SIG_SCALE, SIG_MIN, SIG_MAX, SIG_START, SIG_MASK = range(6)

_TABLE = np.array(CRC8_TABLE, dtype=np.int64)
MAX_SIGNAL_BITS = 52  # a bit field's mask and limits must be exact in the float64 layout array


@kernel
def encode_rows(x, counters, sig, ctr_shift, crc_byte, seeds, table, modulo, out):
    """Frame i (row i of `out`, uint8 (n, dlc)) from column i of `x` (float64 (signals, n)) and
    alive counter `counters[i]`. Returns the number of values whose scaled form is not finite:
    0 means every row of `out` is valid and every counter has advanced (mod `modulo`); otherwise
    `out` is garbage and the counters are as they were."""
    n, dlc = out.shape
    bad = 0
    for i in range(n):
        v = np.uint64(0)
        for j in range(sig.shape[0]):
            y = (x[j, i] - sig[j, SIG_OFFSET]) / sig[j, SIG_SCALE]
            if not np.isfinite(y):
                bad += 1
                continue
            r = np.rint(y)  # round half to even, as Python's round
            if r < sig[j, SIG_MIN]:
                r = sig[j, SIG_MIN]
            elif r > sig[j, SIG_MAX]:
                r = sig[j, SIG_MAX]
            v |= (np.uint64(np.int64(r)) & np.uint64(sig[j, SIG_MASK])) << np.uint64(
                sig[j, SIG_START])
        k = counters[i]
        if crc_byte >= 0:
            v |= np.uint64(k & 15) << np.uint64(ctr_shift)
        crc = seeds[i]
        for b in range(dlc):
            byte = (v >> np.uint64(8 * b)) & np.uint64(255)
            out[i, b] = byte
            if b != crc_byte:
                crc = table[crc ^ byte]
        if crc_byte >= 0:
            out[i, crc_byte] = crc
    if bad == 0:
        for i in range(n):
            counters[i] = (counters[i] + 1) % modulo
    return bad


@kernel
def encode_from_rows(rows, x, counters, sig, ctr_shift, crc_byte, seeds, table, modulo, out):
    """`encode_rows` of `x` after copying `rows` (a tuple of one float64 array per payload
    signal, one value per frame) into its rows. Returns -1, with nothing copied or encoded,
    when a row's length is not the batch's (the caller then copies as numpy would)."""
    n = x.shape[1]
    for j in range(len(rows)):
        if rows[j].shape[0] != n:
            return -1
    for j in range(len(rows)):
        r = rows[j]
        for i in range(n):
            x[j, i] = r[i]
    return encode_rows(x, counters, sig, ctr_shift, crc_byte, seeds, table, modulo, out)


_warm = False
_warm_from: set[tuple[int, int]] = set()


def warm_up_from(n_signals: int, n_frames: int) -> None:
    """Load (or compile) `encode_from_rows` for payloads of `n_signals` float64 rows of
    `n_frames` values (the types `BatchEncoder.encode_from` passes; once a process each)."""
    if (n_signals, n_frames) in _warm_from:
        return
    with registries_without_scipy():
        rows = tuple(np.zeros(n_frames) for _ in range(n_signals))
        encode_from_rows(rows, np.zeros((n_signals, n_frames)),
                         np.zeros(n_frames, dtype=np.int64), np.ones((n_signals, 6)), 0, 0,
                         np.zeros(n_frames, dtype=np.int64), _TABLE, COUNTER_MODULO,
                         np.zeros((n_frames, 1), dtype=np.uint8))
    _warm_from.add((n_signals, n_frames))


def warm_up() -> None:
    """Load (or, on a fresh installation, compile) the kernel now, not in a sender's first cycle
    (once a process; the argument types are the ones `BatchEncoder.encode` passes)."""
    global _warm
    if not _warm:
        with registries_without_scipy():
            encode_rows(np.zeros((1, 1)), np.zeros(1, dtype=np.int64), np.ones((1, 6)), 0, 0,
                        np.zeros(1, dtype=np.int64), _TABLE, COUNTER_MODULO,
                        np.zeros((1, 1), dtype=np.uint8))
        _warm = True


class BatchEncoder:
    """Encodes one frame of each of `codecs` (same payload layout and DLC) per call.

    `values` holds the batch's payload, one row per payload signal (`payload_names` order), one
    column per codec; `counters` the alive counter each frame gets next (advanced by `encode`).
    """

    def __init__(self, codecs: Sequence[MessageCodec]) -> None:
        self.codecs = tuple(codecs)
        if not self.codecs:
            raise ProtocolError("batch encoder: no messages")
        c0 = self.codecs[0]
        layout = [(s.start, s.length, s.signed, s.scale, s.offset) for s in c0.payload_specs]
        for c in self.codecs[1:]:
            same = [(s.start, s.length, s.signed, s.scale, s.offset) for s in c.payload_specs]
            if (c.dlc, c.e2e, c.crc_byte, c.counter_shift, same) != (
                c0.dlc, c0.e2e, c0.crc_byte, c0.counter_shift, layout
            ):
                raise ProtocolError(f"batch encoder: {c.name} is not laid out as {c0.name}")
        if any(s.length > MAX_SIGNAL_BITS for s in c0.payload_specs):
            raise ProtocolError(
                f"batch encoder: {c0.name} has a signal over {MAX_SIGNAL_BITS} bits")
        self.dlc = c0.dlc
        self._sig = np.array(
            [[s.offset, s.scale, s.field_min, s.field_max, s.start, (1 << s.length) - 1]
             for s in c0.payload_specs],
            dtype=np.float64,
        ).reshape(len(c0.payload_specs), 6)
        self._ctr_shift = c0.counter_shift
        self._crc_byte = c0.crc_byte if c0.e2e else -1
        self._seeds = np.array([c.seed for c in self.codecs], dtype=np.int64)
        n = len(self.codecs)
        self.values = np.zeros((len(c0.payload_specs), n))
        self.counters = np.zeros(n, dtype=np.int64)
        self._out = np.zeros((n, self.dlc), dtype=np.uint8)
        self._cuts = tuple((i * self.dlc, (i + 1) * self.dlc) for i in range(n))
        self._unpack = struct.Struct(f"{self.dlc}s" * n).unpack_from  # the frames of `_out`
        self._row_types = (np.ndarray,) * len(c0.payload_specs)
        self._from_args = (self.values, self.counters, *self.layout_args)
        warm_up()

    @property
    def layout_args(self) -> tuple:
        """`encode_rows`'s arguments after (x, counters), `out` last: for a kernel that fills
        `values` and encodes the batch in the same compiled call (then `frames()`)."""
        return (self._sig, self._ctr_shift, self._crc_byte, self._seeds, _TABLE, COUNTER_MODULO,
                self._out)

    def frames(self) -> list[bytes]:
        """The frames the last successful `encode_rows` wrote, codec order."""
        buf = self._out.tobytes()
        return [buf[a:b] for a, b in self._cuts]

    def encode(self) -> list[bytes]:
        """The batch's frames from `values` and `counters` (then advanced), codec order."""
        if encode_rows(self.values, self.counters, *self.layout_args):
            return self.encode_reference()  # a non-finite value: the reference says what
        return self.frames()

    def encode_from(self, rows: Sequence[Sequence[float]]) -> Sequence[bytes]:
        """`encode` of the payload `rows` (one per payload signal, one value per codec): copied
        into `values`, encoded, the counters advanced; the frames in codec order. Arrays go
        through `encode_from_rows` (load it first with `warm_up_from` for their types); any
        other sequence is copied by numpy, then encoded by `encode`."""
        if rows.__class__ is tuple and tuple(map(type, rows)) == self._row_types:
            bad = encode_from_rows(rows, *self._from_args)
            if bad == 0:
                return self._unpack(self._out)
            if bad > 0:
                return self.encode_reference()  # a non-finite value: the reference says what
        if len(rows) != len(self.values):
            raise ProtocolError(f"batch encoder: {len(rows)} payload rows for "
                                f"{len(self.values)} signals")
        for j, row in enumerate(rows):
            self.values[j] = row  # numpy's broadcasting and errors
        return self.encode()

    def encode_reference(self) -> list[bytes]:
        """`encode` by the codecs' own (generated Python) encoders: what the kernel must equal."""
        cols = self.values.T.tolist()
        out = []
        for i, c in enumerate(self.codecs):
            k = int(self.counters[i])
            out.append(c.encode(cols[i], k))
            self.counters[i] = (k + 1) % COUNTER_MODULO
        return out
