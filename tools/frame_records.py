"""A tick's CAN frames as MCAP message records in one compiled call (`Recorder.frame_batches`).

Each frame becomes the record `Recorder.frame` writes, byte for byte (the Python path stays the
reference, and a test holds the two to the same file bytes): the MCAP message header (opcode 0x05,
record length, channel id, sequence, log time, publish time = log time, little-endian) and the
JSON text

    {"bus":"<bus>","id":<id>,"dlc":<n>,"data":"<hex>","dir":"tx|rx","t_ns":<t>}

with decimal integers and lower-case hex. The recorder's per-message Python work (formatting,
packing, one append per record) is what a whole-robot tick's ~55 frames paid for: here it is one
kernel call per tick, which also copies in front of them the records of the tick's telemetry the
recorder holds, then one write of the records and one of their index entries.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence, Set
from operator import itemgetter
from typing import Any

import numpy as np

from hal.jit import inlined, kernel, registries_without_scipy
from tools.fast_mcap_writer import ENTRY_BYTES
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
_NO_PRE = np.zeros((4, 0), dtype=np.int64)  # `encode_frames` without messages before the frames
_POW10 = np.array([10**k for k in range(20)], dtype=np.uint64)  # 10**19 < 2**64
_PAIRS = np.frombuffer(b"".join(b"%02d" % k for k in range(100)), dtype=np.uint8).copy()


@inlined
def _put_le(out, p, value, nbytes):
    for k in range(nbytes):
        out[p + k] = (value >> (8 * k)) & 255
    return p + nbytes


@kernel
def _put_dec(out, p, value):
    """Decimal digits of `value` >= 0 at `out[p]`; returns the position after them (digits
    counted against powers of ten, written two at a time: a third of the divisions)."""
    v = np.uint64(value)
    n = 1
    while n < 20 and v >= _POW10[n]:
        n += 1
    k = p + n
    while v >= np.uint64(100):
        r = v % np.uint64(100)
        v //= np.uint64(100)
        k -= 2
        out[k] = _PAIRS[2 * r]
        out[k + 1] = _PAIRS[2 * r + 1]
    if v >= np.uint64(10):
        out[k - 2] = _PAIRS[2 * v]
        out[k - 1] = _PAIRS[2 * v + 1]
    else:
        out[k - 1] = np.uint64(48) + v
    return p + n


@inlined
def _put_lit(out, p, lit, row, n):
    for k in range(n):
        out[p + k] = lit[row, k]
    return p + n


STOP_DONE, STOP_CHUNK, STOP_FLUSH = 0, 1, 2
"""Why `encode_frames` stopped: every record written; the chunk in progress is full after the
last one written (close it, then go on); the next frame reaches the recorder's cadence flush
(flush, then go on)."""


@kernel
def encode_frames(pre, pre_data, t, ids, dlc, payload, span_slot, span_len, heads, head_len,
                  tx_ids, state, epoch, base, next_flush, room, lit, out, entries, res, j0, i0,
                  check):
    """The records of m messages already numbered, then of frames i = 0..n-1, into `out`
    (uint8), from message `j0` and frame `i0` on, up to where the writer must act first; returns
    the bytes written. With `check`, the frames are checked first: -1 - i for the first frame i
    the recorder refuses (t < 0, t before its channel's last log time, id out of
    0..0x1FFFFFFF), -1 - n for a tick the Python path must write (a payload over 8 bytes, spans
    that do not cover the frames, buffers too small); then nothing is written and `state` is
    unchanged.

    Message j (column of `pre`, int64 (4, m)): channel id, log time, sequence, data bytes, its
    data the next bytes of `pre_data`; its record is the header and the data as they are.

    The frames come in runs (spans) of one channel: span j = `span_len[j]` frames of local slot
    `span_slot[j]` (row of `heads`: channel id in column 0, the JSON head `{"bus":"<bus>","id":`
    from column 1, `head_len` bytes). Frame i: sim time `t[i]` (ns), CAN id `ids[i]`, `dlc[i]`
    payload bytes taken in order from `payload`; direction tx when its id is in `tx_ids`.
    `state[0, s]`, `state[1, s]`: slot s's next sequence number and last log time (advanced
    frame by frame).

    The writing stops after the record that takes the chunk past `room` bytes (the writer's
    append closes the chunk there) or before a frame stamped at or after `next_flush` (the
    recorder flushes first). `entries` (int64, 3 per record, record order) gets each written
    record's index entry (channel id, log time, `base` + its offset in `out`); `res`: the least
    and greatest log time written, the records written, why it stopped (`STOP_*`), the message
    and the frame to go on from.
    """
    m = pre.shape[1]
    n = t.shape[0]
    n_slots = state.shape[1]
    slot = np.empty(n, dtype=np.int64)
    i = 0
    for j in range(span_len.shape[0]):
        k = span_len[j]
        if k < 0 or i + k > n or span_slot[j] >= n_slots:
            return -1 - n
        for _ in range(k):
            slot[i] = span_slot[j]
            i += 1
    if i != n:
        return -1 - n
    if check:
        prev = state[1].copy()  # the checks first: a refused batch changes nothing
        for i in range(n):
            s = slot[i]
            if t[i] < 0 or t[i] < prev[s] or ids[i] < 0 or ids[i] > MAX_CAN_ID:
                return -1 - i
            prev[s] = t[i]
        for i in range(n):
            if dlc[i] > 8:
                return -1 - n
        if (n * MAX_RECORD_BYTES + m * HEADER_BYTES + pre_data.shape[0] > out.shape[0]
                or 3 * (n + m) > entries.shape[0]):
            return -1 - n
    p = 0
    r = 0  # records written
    lo = np.int64(0)
    hi = np.int64(0)
    stop = STOP_DONE
    q = 0  # position in pre_data
    for j in range(j0):
        q += pre[3, j]
    j = j0
    while j < m and stop == STOP_DONE:
        size = pre[3, j]
        h = _put_le(out, p, MESSAGE_OPCODE, 1)
        h = _put_le(out, h, size + HEADER_BYTES - 9, 8)
        h = _put_le(out, h, pre[0, j], 2)
        h = _put_le(out, h, pre[2, j], 4)
        h = _put_le(out, h, pre[1, j], 8)
        h = _put_le(out, h, pre[1, j], 8)
        out[h : h + size] = pre_data[q : q + size]
        q += size
        lo, hi = _index_entry(entries, r, pre[0, j], pre[1, j], base + p, lo, hi)
        r += 1
        p = h + size
        j += 1
        if p > room:
            stop = STOP_CHUNK
    q = 0  # position in payload
    for k in range(i0):
        q += np.int64(dlc[k])
    i = i0
    while i < n and stop == STOP_DONE:
        if t[i] >= next_flush:
            stop = STOP_FLUSH
            break
        s = slot[i]
        d = np.int64(dlc[i])
        e = _put_json(out, p + HEADER_BYTES, heads, head_len[s], s, ids[i], d, payload, q,
                      _is_tx(tx_ids, ids[i]), t[i], lit)
        q += d
        h = _put_le(out, p, MESSAGE_OPCODE, 1)
        h = _put_le(out, h, e - p - 9, 8)
        h = _put_le(out, h, heads[s, 0], 2)
        h = _put_le(out, h, state[0, s], 4)
        h = _put_le(out, h, t[i] + epoch, 8)
        _put_le(out, h, t[i] + epoch, 8)
        state[0, s] += 1
        state[1, s] = t[i]
        lo, hi = _index_entry(entries, r, heads[s, 0], t[i] + epoch, base + p, lo, hi)
        r += 1
        p = e
        i += 1
        if p > room:
            stop = STOP_CHUNK
    res[0] = lo
    res[1] = hi
    res[2] = r
    res[3] = stop
    res[4] = j
    res[5] = i
    return p


@inlined
def _index_entry(entries, r, cid, log_time, offset, lo, hi):
    """Record r's index entry; the least and greatest log time with it."""
    entries[3 * r] = cid
    entries[3 * r + 1] = log_time
    entries[3 * r + 2] = offset
    if r == 0:
        return log_time, log_time
    return min(lo, log_time), max(hi, log_time)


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


_warm = False


def warm_up() -> None:
    """Load (or compile) the kernel at the recorder's construction, not in the first tick."""
    global _warm
    if not _warm:
        z = np.zeros(1, dtype=np.int64)
        with registries_without_scipy():
            # the arguments as `FrameEncoder.write` passes them (read-only views of bytes)
            u8 = np.frombuffer(bytes(1), dtype=np.uint8)
            encode_frames(np.zeros((4, 0), dtype=np.int64), u8, z, z, u8, u8, u8, z,
                          np.zeros((1, 65), dtype=np.int64), z, z,
                          np.zeros((2, 1), dtype=np.int64), 0, 0, 1, MAX_RECORD_BYTES, LITERALS,
                          np.zeros(MAX_RECORD_BYTES, dtype=np.uint8), np.zeros(3, dtype=np.int64),
                          np.zeros(6, dtype=np.int64), 0, 0, True)
        _warm = True


class FrameEncoder:
    """The compiled path of `Recorder.frame_batches`: per frame channel (bus) a slot, its row
    of the heads table (channel id, then the JSON head's bytes), and the kernel's buffers
    (allocated once, grown only for a larger tick)."""

    def __init__(self) -> None:
        self._slot: dict[str, int] = {}
        self._cids: list[int] = []
        self._rows = np.zeros((0, 1), dtype=np.int64)
        self._head_len = np.zeros(0, dtype=np.int64)
        self._tx: tuple[Any, np.ndarray] = (None, np.zeros(0, dtype=np.int64))
        self._state = np.zeros((2, 0), dtype=np.int64)  # per slot: next sequence, last log time
        self._res = np.zeros(6, dtype=np.int64)  # the kernel's `res`
        self._of_cids: Any = None  # the slots' (sequence or last time) out of a per-channel list
        self._out = np.zeros(0, dtype=np.uint8)
        self._entries = np.zeros(0, dtype=np.int64)
        self._entry_bytes = memoryview(b"")
        # the kernel's output as a little-endian index: on a big-endian machine, the Python path
        self.enabled = sys.byteorder == "little"
        warm_up()

    def add_channel(self, bus: str, cid: int, head: bytes) -> None:
        """Bus `bus` is written on channel `cid` with JSON head `head` (a head too long for the
        record bound, or a slot past 255, stays on the Python path)."""
        if len(head) > MAX_HEAD_BYTES or len(self._cids) > 255:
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
        self._state = np.zeros((2, len(self._cids)), dtype=np.int64)
        self._of_cids = itemgetter(*self._cids)

    def _grow(self, out_bytes: int, records: int) -> None:
        self._out = np.zeros(2 * out_bytes, dtype=np.uint8)
        self._entries = np.zeros(6 * records, dtype=np.int64)
        self._entry_bytes = memoryview(self._entries).cast("B")

    def write(self, writer: Any, frames: Sequence[tuple[int, int, bytes]],
              spans: Sequence[tuple[str, int]], tx_ids: Set[int], seqs: list[int],
              last: list[int], epoch: int, next_flush: int,
              pending: list[tuple[int, int, bytes, int]],
              cadence_flush: Callable[[int], int]) -> int:
        """Write the records of `pending` (messages the recorder numbered but has not appended:
        channel id, log time, data, sequence; the list is emptied) and then of `frames`
        (`Recorder.frame_batches`) through `writer.append_records`, advancing the frame
        channels' `seqs` and `last` log times (lists by channel id); where a frame reaches the
        recorder's next cadence flush (at `next_flush` ns), `cadence_flush(t_ns)` flushes and
        returns the next one. Returns the frames written, or -1 with nothing written and nothing
        advanced where the Python path must write them."""
        n = len(frames)
        if n == 0:
            return 0
        if not writer.fast or not self.enabled:
            return -1
        slot_of = self._slot
        try:
            span_slot = bytes([slot_of[bus] for bus, _ in spans])
        except KeyError:
            return -1  # a new bus: `Recorder.frame` registers its channel
        try:
            ts, ids, datas = zip(*frames, strict=True)
            t_arr = np.fromiter(ts, np.int64, n)
            id_arr = np.fromiter(ids, np.int64, n)
            dlc = bytes(map(len, datas))
            payload = b"".join(datas)
            span_len = np.fromiter([k for _, k in spans], np.int64, len(spans))
            if pending:
                p_cid, p_t, p_data, p_seq = zip(*pending, strict=True)
                pre = np.array((p_cid, p_t, p_seq, tuple(map(len, p_data))), dtype=np.int64)
                pre_data = b"".join(p_data)
            else:
                pre, pre_data = _NO_PRE, b""
        except (TypeError, ValueError, OverflowError):
            return -1  # the Python path says what is wrong
        m = len(pending)
        out_bytes = n * MAX_RECORD_BYTES + m * HEADER_BYTES + len(pre_data)
        if self._out.shape[0] < out_bytes or self._entries.shape[0] < 3 * (n + m):
            self._grow(out_bytes, n + m)
        if self._tx[0] is not tx_ids:
            self._tx = (tx_ids, np.array(sorted(tx_ids), dtype=np.int64))
        state, of_cids, res, out, entry_bytes = (self._state, self._of_cids, self._res,
                                                 self._out, self._entry_bytes)
        state[0] = of_cids(seqs)
        state[1] = of_cids(last)
        args = (pre, np.frombuffer(pre_data, np.uint8), t_arr, id_arr, np.frombuffer(dlc, np.uint8),
                np.frombuffer(payload, np.uint8), np.frombuffer(span_slot, np.uint8), span_len,
                self._rows, self._head_len, self._tx[1], state, epoch)
        j = i = 0
        while True:
            r = encode_frames(*args, writer.chunk_bytes, next_flush, writer.room, LITERALS, out,
                              self._entries, res, j, i, j == i == 0)
            if r < 0:
                return -1  # checked before anything was written: `state` is a scratch copy
            if j == i == 0:
                pending.clear()  # written from here on
            lo, hi, k, stop, j, i = res.tolist()
            if k:
                writer.append_records(out[:r], entry_bytes[: ENTRY_BYTES * k], lo, hi, k)
            for c, s, t in zip(self._cids, state[0].tolist(), state[1].tolist(), strict=True):
                seqs[c] = s
                last[c] = t
            if stop == STOP_DONE:
                return n
            if stop == STOP_FLUSH:
                next_flush = cadence_flush(int(t_arr[i]))
