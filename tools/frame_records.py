"""The recorder's CAN frame channels (`FrameChannels`), and a tick's frames as MCAP message
records in one compiled call (`Recorder.frame_batches` through `FrameEncoder`).

Each frame becomes the record `Recorder.frame` writes, byte for byte (the Python path stays the
reference, and a test holds the two to the same file bytes; the kernel and the record layout:
`tools.frame_kernel`). The recorder's per-message Python work (formatting, packing, one append
per record) is what a whole-robot tick's ~55 frames paid for: here it is one kernel call per
tick, which also copies in front of them the records of the tick's telemetry the recorder holds,
then one write of the records and one of their index entries.
"""

from __future__ import annotations

import re
import sys
from collections.abc import Callable, Sequence, Set
from operator import itemgetter
from typing import Any

import numpy as np

from hal.jit import registries_without_scipy
from tools.fast_mcap_writer import ENTRY_BYTES
from tools.frame_kernel import (
    HEADER_BYTES,
    LITERALS,
    MAX_HEAD_BYTES,
    MAX_RECORD_BYTES,
    STOP_DONE,
    STOP_FLUSH,
    encode_frames,
)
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

_BUS_NAME = re.compile(r"^[A-Za-z0-9_]+$")
_FRAME = b'%s%d,"dlc":%d,"data":"%s","dir":"%s","t_ns":%d}'  # after {"bus":"<bus>","id":
_DIRECTIONS = {"tx": b"tx", "rx": b"rx"}
_NO_PRE = np.zeros((4, 0), dtype=np.int64)  # `encode_frames` without messages before the frames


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
        # the slots' entries (sequence or last time) of a per-channel list: one slice when the
        # frame channels' ids are consecutive (the buses registered one after the other)
        self._of_cids: Any = None
        self._run: slice | None = None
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
        c0 = self._cids[0]
        consecutive = self._cids == list(range(c0, c0 + len(self._cids)))
        self._run = slice(c0, c0 + len(self._cids)) if consecutive else None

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
        args = self._inputs(writer, frames, spans, tx_ids, pending)
        if args is None:
            return -1
        state, res, out, entry_bytes = self._state, self._res, self._out, self._entry_bytes
        run = self._run
        state[0] = seqs[run] if run else self._of_cids(seqs)
        state[1] = last[run] if run else self._of_cids(last)
        j = i = 0
        while True:
            r = encode_frames(*args, state, epoch, writer.chunk_bytes, next_flush, writer.room,
                              LITERALS, out, self._entries, res, j, i, j == i == 0)
            if r < 0:
                return -1  # checked before anything was written: `state` is a scratch copy
            if j == i == 0:
                pending.clear()  # written from here on
            lo, hi, k, stop, j, i = res.tolist()
            if k:
                writer.append_records(out[:r], entry_bytes[: ENTRY_BYTES * k], lo, hi, k)
            if run:
                seqs[run], last[run] = state.tolist()
            else:
                for c, s, t in zip(self._cids, *state.tolist(), strict=True):
                    seqs[c] = s
                    last[c] = t
            if stop == STOP_DONE:
                return n
            if stop == STOP_FLUSH:
                next_flush = cadence_flush(int(args[2][i]))

    def _inputs(self, writer: Any, frames: Sequence[tuple[int, int, bytes]],
                spans: Sequence[tuple[str, int]], tx_ids: Set[int],
                pending: list[tuple[int, int, bytes, int]]) -> tuple | None:
        """The kernel's first arguments (up to the tables) for a tick, its buffers grown to fit;
        None where the Python path must write it (a new bus, a value the kernel cannot take)."""
        if not writer.fast or not self.enabled:
            return None
        n, slot_of = len(frames), self._slot
        try:
            span_slot = bytes([slot_of[bus] for bus, _ in spans])
            ts, ids, datas = zip(*frames, strict=True)
            dlc = bytes(map(len, datas))
            if pending:
                p_cid, p_t, p_data, p_seq = zip(*pending, strict=True)
                pre = np.array((p_cid, p_t, p_seq, tuple(map(len, p_data))), dtype=np.int64)
                pre_data = b"".join(p_data)
            else:
                pre, pre_data = _NO_PRE, b""
            args = (pre, np.frombuffer(pre_data, np.uint8), np.fromiter(ts, np.int64, n),
                    np.fromiter(ids, np.int64, n), np.frombuffer(dlc, np.uint8),
                    np.frombuffer(b"".join(datas), np.uint8), np.frombuffer(span_slot, np.uint8),
                    np.fromiter([k for _, k in spans], np.int64, len(spans)))
        except (KeyError, TypeError, ValueError, OverflowError):
            return None  # a new bus (`Recorder.frame` registers it), or the Python path says why
        m = len(pending)
        out_bytes = n * MAX_RECORD_BYTES + m * HEADER_BYTES + len(pre_data)
        if self._out.shape[0] < out_bytes or self._entries.shape[0] < 3 * (n + m):
            self._grow(out_bytes, n + m)
        if self._tx[0] is not tx_ids:
            self._tx = (tx_ids, np.array(sorted(tx_ids), dtype=np.int64))
        return (*args, self._rows, self._head_len, self._tx[1])


class FrameChannels:
    """The frame channels of `Recorder` (``/can/<bus>``): `frame`, its batch `frames` (the
    Python reference) and `frame_batches` (a tick through `FrameEncoder`). The recorder gives
    the channels, the records' numbering and the writer (`_append`, `_hold`, ...) and its error
    type (`error`)."""

    error: type[Exception] = ValueError

    def frame(self, bus: str, t_ns: int, can_id: int, data: bytes, direction: str) -> None:
        """One CAN frame on topic ``/can/<bus>``; `direction` "tx" = sent by the firmware."""
        head = self._frame_head.get(bus)
        if head is None:
            if not isinstance(bus, str) or not _BUS_NAME.match(bus):
                raise self.error(f"bus name {bus!r}: letters, digits and '_' only")
            cid = self._by_topic.get("/can/" + bus) or self.channel("/can/" + bus, CAN_FRAME_SCHEMA)
            head = self._frame_head[bus] = (cid, f'{{"bus":"{bus}","id":'.encode())
            self._frame_encoder.add_channel(bus, *head)
        d = _DIRECTIONS.get(direction)
        if d is None:
            raise self.error(f"frame direction {direction!r}: expected 'tx' or 'rx'")
        if not 0 <= can_id <= 0x1FFFFFFF:
            raise self.error(f"CAN id {can_id:#x} out of range")
        self._append(head[0], t_ns, _FRAME % (head[1], can_id, len(data), data.hex().encode(), d,
                                              t_ns))

    def frames(self, frames: Sequence[tuple[str, int, int, bytes, str]]) -> None:
        """`frame(bus, t_ns, can_id, data, direction)` of each entry in order, in one call: the
        same checks, records and bytes (a new bus, a flush due, a tap, a bad field: `frame`)."""
        self._open_writer()
        heads, last, seqs, epoch = self._frame_head, self._last, self._seq, self.sim_epoch_ns
        dirs, fmt, next_flush = _DIRECTIONS, _FRAME, -1 if self._taps else self._next_flush
        batch: list[tuple[int, int, bytes, int]] = []
        for bus, t_ns, can_id, data, direction in frames:
            head = heads.get(bus)
            d = dirs.get(direction)
            if (head is None or d is None or t_ns >= next_flush
                    or not 0 <= can_id <= 0x1FFFFFFF or t_ns < last[head[0]]):
                self.messages += len(batch)
                self._hold(batch)
                batch.clear()
                self.frame(bus, t_ns, can_id, data, direction)
                next_flush = -1 if self._taps else self._next_flush  # frame() may have flushed
                continue
            cid = head[0]
            last[cid] = t_ns
            seq = seqs[cid]
            seqs[cid] = seq + 1
            batch.append((cid, t_ns + epoch,
                          fmt % (head[1], can_id, len(data), data.hex().encode(), d, t_ns), seq))
        self.messages += len(batch)
        self._hold(batch)

    def frame_batches(self, frames: Sequence[tuple[int, int, bytes]],
                      spans: Sequence[tuple[str, int]], tx_ids: Set[int], *,
                      compiled: bool = True) -> None:
        """`frames` of [(t_ns, id, data)] in runs `spans` [(bus, count)], "tx" for `tx_ids`."""
        n = -1 if not compiled or self._taps else self._frame_encoder.write(
            self._live_writer(), frames, spans, tx_ids, self._seq, self._last, self.sim_epoch_ns,
            self._next_flush, self._pending, self._flush_before)
        if n >= 0:
            self.messages += n
            return
        buses = [bus for bus, k in spans for _ in range(k)]
        self.frames([(bus, t, cid, data, "tx" if cid in tx_ids else "rx")
                     for bus, (t, cid, data) in zip(buses, frames, strict=True)])

    def _flush_before(self, t_ns: int) -> int:
        """The cadence flush `_append` makes before a message at `t_ns`; the next flush time."""
        self._cadence_flush(t_ns)
        return self._next_flush
