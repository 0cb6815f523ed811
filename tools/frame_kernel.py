"""The compiled kernel of `tools.frame_records`: a tick's held telemetry records and its CAN frames'
records (MCAP message header + the frame's JSON text), written in one call.

A frame's record is the one `Recorder.frame` writes, byte for byte: the MCAP message header
(opcode 0x05, record length, channel id, sequence, log time, publish time = log time,
little-endian) and

    {"bus":"<bus>","id":<id>,"dlc":<n>,"data":"<hex>","dir":"tx|rx","t_ns":<t>}

with decimal integers and lower-case hex. The Python path (`Recorder.frames`) is the reference;
tests hold the two to the same file bytes.
"""

from __future__ import annotations

import numpy as np

from hal.jit import inlined, kernel

MESSAGE_OPCODE = 0x05
HEADER_BYTES = 31  # opcode (1) + record length (8) + channel (2) + sequence (4) + 2 times (8 + 8)
MAX_HEAD_BYTES = 64  # the JSON head `{"bus":"<bus>","id":` of a bus on this path
MAX_RECORD_BYTES = 192  # header + the longest frame JSON (64-byte head, 8 data bytes, 20 digits)
MAX_CAN_ID = 0x1FFFFFFF

STOP_DONE, STOP_CHUNK, STOP_FLUSH = 0, 1, 2
"""Why `encode_frames` stopped: every record written; the chunk in progress is full after the
last one written (close it, then go on); the next frame reaches the recorder's cadence flush
(flush, then go on)."""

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
_POW10 = np.array([10**k for k in range(20)], dtype=np.uint64)  # 10**19 < 2**64
_PAIRS = np.frombuffer(b"".join(b"%02d" % k for k in range(100)), dtype=np.uint8).copy()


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
    n = t.shape[0]
    slot = np.empty(n, dtype=np.int64)
    if not _slots(span_slot, span_len, state.shape[1], slot):
        return -1 - n
    if check:
        refused = _refused(t, ids, dlc, slot, state, pre, pre_data, out, entries)
        if refused < 0:
            return refused
    res[:4] = 0  # least and greatest log time, records, why it stopped
    p, j = _write_held(pre, pre_data, base, room, out, entries, res, j0)
    i = i0
    if res[3] == STOP_DONE:
        p, i = _write_frames(t, ids, dlc, payload, slot, heads, head_len, tx_ids, state, epoch,
                             base, next_flush, room, lit, out, entries, res, i0, p)
    res[4] = j
    res[5] = i
    return p


@inlined
def _slots(span_slot, span_len, n_slots, slot):
    """Each frame's slot from the spans into `slot`; False if the spans do not cover it."""
    n = slot.shape[0]
    i = 0
    for j in range(span_len.shape[0]):
        k = span_len[j]
        if k < 0 or i + k > n or span_slot[j] >= n_slots:
            return False
        for _ in range(k):
            slot[i] = span_slot[j]
            i += 1
    return i == n


@inlined
def _refused(t, ids, dlc, slot, state, pre, pre_data, out, entries):
    """0, or `encode_frames`' code for a tick it does not write."""
    n = t.shape[0]
    prev = state[1].copy()
    for i in range(n):
        s = slot[i]
        if t[i] < 0 or t[i] < prev[s] or ids[i] < 0 or ids[i] > MAX_CAN_ID:
            return -1 - i
        prev[s] = t[i]
    for i in range(n):
        if dlc[i] > 8:
            return -1 - n
    m = pre.shape[1]
    if (n * MAX_RECORD_BYTES + m * HEADER_BYTES + pre_data.shape[0] > out.shape[0]
            or 3 * (n + m) > entries.shape[0]):
        return -1 - n
    return 0


@inlined
def _write_held(pre, pre_data, base, room, out, entries, res, j0):
    """The held messages' records from `j0` on (see `encode_frames`); (bytes, next message)."""
    q = 0  # position in pre_data
    for j in range(j0):
        q += pre[3, j]
    p = 0
    j = j0
    while j < pre.shape[1] and res[3] == STOP_DONE:
        size = pre[3, j]
        h = _put_le(out, p, MESSAGE_OPCODE, 1)
        h = _put_le(out, h, size + HEADER_BYTES - 9, 8)
        h = _put_le(out, h, pre[0, j], 2)
        h = _put_le(out, h, pre[2, j], 4)
        h = _put_le(out, h, pre[1, j], 8)
        h = _put_le(out, h, pre[1, j], 8)
        _copy(out, h, pre_data, q, size)
        q += size
        _index_entry(entries, res, pre[0, j], pre[1, j], base + p)
        p = h + size
        j += 1
        if p > room:
            res[3] = STOP_CHUNK
    return p, j


@inlined
def _write_frames(t, ids, dlc, payload, slot, heads, head_len, tx_ids, state, epoch, base,
                  next_flush, room, lit, out, entries, res, i0, p):
    """The frames' records from `i0` on at `out[p]` (see `encode_frames`); (bytes, next
    frame)."""
    q = 0  # position in payload
    for k in range(i0):
        q += np.int64(dlc[k])
    i = i0
    while i < t.shape[0] and res[3] == STOP_DONE:
        if t[i] >= next_flush:
            res[3] = STOP_FLUSH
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
        _index_entry(entries, res, heads[s, 0], t[i] + epoch, base + p)
        p = e
        i += 1
        if p > room:
            res[3] = STOP_CHUNK
    return p, i


@inlined
def _index_entry(entries, res, cid, log_time, offset):
    """The next record's index entry; the least and greatest log time and the count in `res`."""
    r = res[2]
    entries[3 * r] = cid
    entries[3 * r + 1] = log_time
    entries[3 * r + 2] = offset
    if r == 0 or log_time < res[0]:
        res[0] = log_time
    if r == 0 or log_time > res[1]:
        res[1] = log_time
    res[2] = r + 1


@inlined
def _copy(out, p, src, q, size):
    """`out[p:p + size] = src[q:q + size]` with unsigned indices (no negative-index
    wraparound per byte: 4-5x faster than the slice assignment here)."""
    d = np.uint64(p)
    f = np.uint64(q)
    for k in range(np.uint64(size)):
        out[d + k] = src[f + k]


@inlined
def _put_le(out, p, value, nbytes):
    d = np.uint64(p)  # unsigned indices: no negative-index wraparound per byte (`_copy`)
    v = value
    for k in range(np.uint64(nbytes)):
        out[d + k] = v & 255
        v >>= 8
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
    d = np.uint64(p)
    for k in range(np.uint64(n)):
        out[d + k] = lit[row, k]
    return p + n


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
    d = np.uint64(e)
    for k in range(np.uint64(head_len)):
        out[d + k] = heads[s, np.uint64(1) + k]
    e = _put_dec(out, e + head_len, can_id)
    e = _put_lit(out, e, lit, 0, 7)
    e = _put_dec(out, e, dlc)
    e = _put_lit(out, e, lit, 1, 9)
    d = np.uint64(e)
    f = np.uint64(q)
    for k in range(np.uint64(dlc)):
        b = payload[f + k]
        out[d + np.uint64(2) * k] = lit[4, b >> 4]
        out[d + np.uint64(2) * k + np.uint64(1)] = lit[4, b & 15]
    e += 2 * dlc
    e = _put_lit(out, e, lit, 2, 9)
    out[e] = 116 if tx else 114  # t / r
    out[e + 1] = 120  # x
    e = _put_lit(out, e + 2, lit, 3, 9)
    e = _put_dec(out, e, t)
    out[e] = 125  # }
    return e + 1
