"""A tick's CAN frames as MCAP message records in one compiled call (`Recorder.frame_batches`).

Each frame becomes the record `Recorder.frame` writes, byte for byte (the Python path stays the
reference, and a test holds the two to the same file bytes): the MCAP message header (opcode 0x05,
record length, channel id, sequence, log time, publish time = log time, little-endian) and the
JSON text

    {"bus":"<bus>","id":<id>,"dlc":<n>,"data":"<hex>","dir":"tx|rx","t_ns":<t>}

with decimal integers and lower-case hex. The recorder's per-message Python work (formatting,
packing, one append per record) is what a whole-robot tick's ~55 frames paid for: here it is one
kernel call, then one write and one index extension per batch of a bus.
"""

from __future__ import annotations

from collections.abc import Sequence, Set
from typing import Any

import numpy as np

from hal.jit import inlined, kernel, registries_without_scipy
from tools.logtools.schema import integer, object_schema, string

CAN_FRAME_SCHEMA = object_schema(
    {
        "bus": string("bus name: leg0..leg3, body", pattern=r"^[A-Za-z0-9_]+$"),
        "id": integer("", "CAN identifier (> 0x7FF means extended)", minimum=0),
        "dlc": integer("bytes", "payload length", minimum=0),
        "data": string("payload, lower-case hex", pattern=r"^([0-9a-f]{2})*$"),
        "dir": string("tx = sent by the firmware, rx = received by it", enum=("tx", "rx")),
        "t_ns": integer("ns", "bus timestamp (sim time) = log_time"),
    },
    title="CAN frame",
)
"""The JSON Schema of a `/can/<bus>` message (`Recorder.frame`)."""

MESSAGE_OPCODE = 0x05
HEADER_BYTES = 31  # opcode (1) + record length (8) + channel (2) + sequence (4) + 2 times (8 + 8)
MAX_HEAD_BYTES = 64  # the JSON head `{"bus":"<bus>","id":` of a bus on this path
MAX_RECORD_BYTES = 192  # header + the longest frame JSON (64-byte head, 8 data bytes, 20 digits)
MAX_CAN_ID = 0x1FFFFFFF

_DLC = np.frombuffer(b',"dlc":', dtype=np.uint8)
_DATA = np.frombuffer(b',"data":"', dtype=np.uint8)
_DIR = np.frombuffer(b'","dir":"', dtype=np.uint8)
_TNS = np.frombuffer(b'","t_ns":', dtype=np.uint8)
_HEX = np.frombuffer(b"0123456789abcdef", dtype=np.uint8)
LITERALS = np.zeros((5, 16), dtype=np.uint8)
"""Rows: the fixed JSON pieces `,"dlc":`, `,"data":"`, `","dir":"`, `","t_ns":` and the hex
digits (lengths 7, 9, 9, 9, 16)."""
for _row, _lit in enumerate((_DLC, _DATA, _DIR, _TNS, _HEX)):
    LITERALS[_row, : _lit.size] = _lit
_LIT_LEN = (7, 9, 9, 9)


@inlined
def _put_le(out, p, value, nbytes):
    for k in range(nbytes):
        out[p + k] = (value >> (8 * k)) & 255
    return p + nbytes


@kernel
def _put_dec(out, p, value):
    """Decimal digits of `value` >= 0 at `out[p]`; returns the position after them."""
    n = 1
    v = value // 10
    while v > 0:
        n += 1
        v //= 10
    v = value
    for k in range(n - 1, -1, -1):
        out[p + k] = 48 + v % 10
        v //= 10
    return p + n


@inlined
def _put_lit(out, p, lit, row, n):
    for k in range(n):
        out[p + k] = lit[row, k]
    return p + n


@kernel
def encode_frames(t, ids, dlc, payload, slot, heads, head_len, tx_ids, seq, last, epoch, base,
                  lit, out, index, per_slot):
    """Records of frames i = 0..n-1 into `out` (uint8); returns the bytes written, or -1 - i for
    the first frame i the recorder refuses (t < 0, t before its channel's last log time, id out
    of 0..0x1FFFFFFF), with nothing written and `seq`/`last` unchanged.

    `index` gets each record's message index entry (log time `t[i] + epoch`, `base` + its byte
    offset in `out`), grouped by slot (slot 0's in frame order, then slot 1's, ...), and
    `per_slot[s]` the number of records of slot s.

    Frame i: sim time `t[i]` (ns), CAN id `ids[i]`, `dlc[i]` payload bytes taken in order from
    `payload`, its channel's local slot `slot[i]` (row of `heads`: channel id in column 0, the
    JSON head `{"bus":"<bus>","id":` from column 1, `head_len` bytes); direction tx when its id
    is in `tx_ids`. `seq[slot]`, `last[slot]`: next sequence number and last log time (advanced).
    """
    n = t.shape[0]
    prev = np.empty(max(n, last.shape[0]), dtype=np.int64)
    prev[: last.shape[0]] = last  # the checks first: a refused batch changes nothing
    for i in range(n):
        s = slot[i]
        if t[i] < 0 or t[i] < prev[s] or ids[i] < 0 or ids[i] > MAX_CAN_ID:
            return -1 - i
        prev[s] = t[i]
    p = 0
    q = 0  # position in payload
    for i in range(n):
        s = slot[i]
        e = _put_json(out, p + HEADER_BYTES, heads, head_len[s], s, ids[i], dlc[i], payload, q,
                      _is_tx(tx_ids, ids[i]), t[i], lit)
        q += dlc[i]
        h = _put_le(out, p, MESSAGE_OPCODE, 1)
        h = _put_le(out, h, e - p - 9, 8)
        h = _put_le(out, h, heads[s, 0], 2)
        h = _put_le(out, h, seq[s], 4)
        h = _put_le(out, h, t[i] + epoch, 8)
        _put_le(out, h, t[i] + epoch, 8)
        seq[s] += 1
        last[s] = t[i]
        prev[i] = p  # the record's offset, for the index
        p = e
    _group_index(t, slot, prev, epoch, base, index, per_slot)
    return p


@kernel
def _is_tx(tx_ids, can_id):
    found = False
    for j in range(tx_ids.shape[0]):
        found = found or tx_ids[j] == can_id
    return found


@inlined
def _put_json(out, e, heads, head_len, s, can_id, dlc, payload, q, tx, t, lit):
    """`{"bus":"<bus>","id":<id>,"dlc":<n>,"data":"<hex>","dir":"tx|rx","t_ns":<t>}` at
    `out[e]`; returns the position after it."""
    for k in range(head_len):
        out[e + k] = heads[s, 1 + k]
    e = _put_dec(out, e + head_len, can_id)
    e = _put_lit(out, e, lit, 0, 7)
    e = _put_dec(out, e, dlc)
    e = _put_lit(out, e, lit, 1, 9)
    for k in range(dlc):
        b = payload[q + k]
        out[e] = lit[4, b >> 4]
        out[e + 1] = lit[4, b & 15]
        e += 2
    e = _put_lit(out, e, lit, 2, 9)
    out[e] = 116 if tx else 114  # t / r
    out[e + 1] = 120  # x
    e = _put_lit(out, e + 2, lit, 3, 9)
    e = _put_dec(out, e, t)
    out[e] = 125  # }
    return e + 1


@kernel
def _group_index(t, slot, offsets, epoch, base, index, per_slot):
    """`index` rows (log time, `base` + record offset) grouped by slot, frame order within one;
    `per_slot` the count of each slot."""
    n = t.shape[0]
    per_slot[:] = 0
    for i in range(n):
        per_slot[slot[i]] += 1
    first = np.zeros(per_slot.shape[0], dtype=np.int64)
    for s in range(1, per_slot.shape[0]):
        first[s] = first[s - 1] + per_slot[s - 1]
    for i in range(n):
        k = first[slot[i]]
        first[slot[i]] = k + 1
        index[k, 0] = t[i] + epoch
        index[k, 1] = base + offsets[i]


_warm = False


def warm_up() -> None:
    """Load (or compile) the kernel at the recorder's construction, not in the first tick."""
    global _warm
    if not _warm:
        z = np.zeros(1, dtype=np.int64)
        heads = np.zeros((1, 65), dtype=np.int64)
        with registries_without_scipy():
            # the payload as the recorder passes it: a read-only view of the joined bytes
            payload = np.frombuffer(bytes(1), dtype=np.uint8)
            encode_frames(z, z, z, payload, z, heads, z, z, z.copy(),
                          z.copy(), 0, 0, LITERALS, np.zeros(MAX_RECORD_BYTES, dtype=np.uint8),
                          np.zeros((1, 2), dtype=np.int64), np.zeros(1, dtype=np.int64))
        _warm = True


class FrameEncoder:
    """The compiled path of `Recorder.frame_batches`: per frame channel (bus) a slot, its row
    of the heads table (channel id, then the JSON head's bytes), and the kernel's buffers."""

    def __init__(self) -> None:
        self._slot: dict[str, int] = {}
        self._cids: list[int] = []
        self._rows = np.zeros((0, 1), dtype=np.int64)
        self._head_len = np.zeros(0, dtype=np.int64)
        self._tx: tuple[Any, np.ndarray] = (None, np.zeros(0, dtype=np.int64))
        self._out = np.zeros(0, dtype=np.uint8)
        self._index = np.zeros((0, 2), dtype=np.int64)
        warm_up()

    def add_channel(self, bus: str, cid: int, head: bytes) -> None:
        """Bus `bus` is written on channel `cid` with JSON head `head` (a head too long for the
        record bound stays on the Python path)."""
        if len(head) > MAX_HEAD_BYTES:
            return
        self._slot[bus] = len(self._cids)
        self._cids.append(cid)
        width = max(self._rows.shape[1], len(head) + 1)
        rows = np.zeros((len(self._cids), width), dtype=np.int64)
        rows[:-1, : self._rows.shape[1]] = self._rows
        rows[-1, 0] = cid
        rows[-1, 1 : len(head) + 1] = np.frombuffer(head, dtype=np.uint8)
        self._rows = rows
        self._head_len = np.append(self._head_len, len(head))

    def write(self, writer: Any, frames: Sequence[tuple[int, int, bytes]],
              spans: Sequence[tuple[str, int]], tx_ids: Set[int], seqs: list[int],
              last: list[int], epoch: int, next_flush: int) -> int:
        """Write the records of `frames` (`Recorder.frame_batches`) through
        `writer.append_records`, advancing the channels' `seqs` and `last` log times (lists by
        channel id); returns the records written, or -1 with nothing written and nothing
        advanced where the Python path must write them (among them a tick reaching the
        recorder's next cadence flush at `next_flush` ns)."""
        n = len(frames)
        try:
            slots = [self._slot[bus] for bus, _ in spans]
        except KeyError:
            return -1  # a new bus: `Recorder.frame` registers its channel
        if n == 0 or not writer.fast:
            return -1 if n else 0
        ts, ids, datas = zip(*frames, strict=True)
        if max(ts) >= next_flush:
            return -1
        if self._out.shape[0] < n * MAX_RECORD_BYTES:
            self._out = np.zeros(2 * n * MAX_RECORD_BYTES, dtype=np.uint8)
            self._index = np.zeros((2 * n, 2), dtype=np.int64)
        if self._tx[0] is not tx_ids:
            self._tx = (tx_ids, np.array(sorted(tx_ids), dtype=np.int64))
        cids = self._cids
        seq = np.array([seqs[c] for c in cids], dtype=np.int64)
        last_t = np.array([last[c] for c in cids], dtype=np.int64)
        per_slot = np.zeros(len(cids), dtype=np.int64)
        try:
            payload = np.frombuffer(b"".join(datas), dtype=np.uint8)
            t_arr = np.array(ts, dtype=np.int64)
            id_arr = np.array(ids, dtype=np.int64)
        except (TypeError, ValueError, OverflowError):
            return -1
        dlc = np.fromiter(map(len, datas), dtype=np.int64, count=n)
        if dlc.max() > 8:
            return -1
        r = encode_frames(t_arr, id_arr, dlc, payload,
                          np.repeat(np.array(slots, dtype=np.int64), [k for _, k in spans]),
                          self._rows, self._head_len, self._tx[1], seq, last_t, epoch,
                          writer.chunk_bytes, LITERALS, self._out, self._index, per_slot)
        if r < 0 or not writer.append_records(
            self._out[:r].tobytes(),
            [(c, k) for c, k in zip(cids, per_slot.tolist(), strict=True) if k],
            self._index[:n].ravel().tolist(),
        ):
            return -1
        for k, c in enumerate(cids):
            seqs[c] = int(seq[k])
            last[c] = int(last_t[k])
        return n
