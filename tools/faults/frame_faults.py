"""Per-kind frame transforms: whether a frame is dropped, and how its payload is rewritten.

A rewritten frame is re-encoded with the DBC codec and the frame's own alive counter, so its CRC
is valid: a stuck or out-of-range value arrives in an E2E-correct frame.
"""

from __future__ import annotations

import math

import can

from hal.codec import MessageCodec
from tools.faults.fault_state import FaultState


def drop_this(st: FaultState) -> bool:
    """A `drop` fault takes this frame: within its first `count` (0 = all), with probability p."""
    s = st.spec
    count = s.opt("count")
    return (count == 0 or st.frames < count) and st.rng.random() < s.opt("p")


def can_frame(fid: int, data: bytes, t_ns: int) -> can.Message:
    """A standard-identifier data frame stamped at `t_ns` (sim time, ns)."""
    return can.Message(arbitration_id=fid, is_extended_id=False, dlc=len(data), data=data,
                       timestamp=t_ns / 1e9)


def corrupt(st: FaultState, codec: MessageCodec, data: bytes, fid: int) -> bytes:
    """`data` with its CRC inverted, its alive counter frozen (CRC recomputed) or random payload
    bits flipped (the CRC byte kept), as the fault's `what` says."""
    what = st.spec.opt("what")
    if what == "crc":
        b = bytearray(data)
        b[codec.crc_byte] ^= 0xFF
        return bytes(b)
    if what == "counter":
        values, _bad = codec.decode_payload(data)
        frozen = st.frozen.setdefault(fid, codec.counter(data))
        return codec.encode(values, frozen)
    b = bytearray(data)
    n_bits = 8 * len(b)
    skip = range(8 * codec.crc_byte, 8 * codec.crc_byte + 8)
    choices = [i for i in range(n_bits) if i not in skip]
    for i in st.rng.choice(choices, size=min(st.spec.opt("bits"), len(choices)), replace=False):
        b[i // 8] ^= 1 << (i % 8)
    return bytes(b)


def rewrite_signal(st: FaultState, codec: MessageCodec, data: bytes, fid: int) -> bytes:
    """Re-encode `data` with one signal changed, the frame's own counter, a fresh CRC."""
    s = st.spec
    values, _bad = codec.decode_payload(data)
    i = codec.payload_names.index(s.signal)
    v = values[i]
    if s.kind == "stuck":
        given = s.opt("value")
        values[i] = st.frozen.setdefault(fid, v if math.isnan(given) else given)
    elif s.kind == "range":
        given = s.opt("value")
        sig = codec.spec.signal(s.signal)
        values[i] = sig.maximum + (sig.maximum - sig.minimum) if math.isnan(given) else given
    else:
        st.frozen[fid] = True  # the jump is implausible at its first frame only
        values[i] = v + s.opt("step")
    counter = codec.counter(data) if codec.e2e else 0
    return codec.encode(values, counter)
