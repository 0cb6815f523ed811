"""When each frame occupies the wire: CAN frame length and a per-bus busy-until timeline.

Classic CAN frame length in bits (Davis, Burns, Bril, Lukkien 2007, "Controller Area Network
(CAN) schedulability analysis: refuted, revisited and revised", Eq. 15):

    C = g + 8n + 13 + floor((g + 8n - 1) / 4)

with n data bytes, g = 34 control bits exposed to stuffing for an 11-bit identifier (SOF, ID,
RTR, IDE, r0, DLC, CRC-15) and g = 54 for a 29-bit one, and 13 bits not stuffed (CRC delimiter,
ACK slot and delimiter, 7-bit EOF, 3-bit interframe space). The floor term is the worst-case
count of stuff bits (one after every 4 equal bits, as a stuff bit itself starts a new run).
An 8-byte standard frame is 34 + 64 + 13 + 24 = 135 bits: 135 us at 1 Mbit/s.

`BusTimeline` uses this worst-case length for every frame (not the exact stuffing of the actual
bits): stamps are a conservative, data-independent upper bound, and the same bits always give
the same stamps, which keeps runs deterministic and cheap.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import can

from hal.lockstep_bus import LockstepBus

STANDARD_CONTROL_BITS = 34
EXTENDED_CONTROL_BITS = 54
UNSTUFFED_TRAILER_BITS = 13
INTERFRAME_BITS = 3


def frame_bits(dlc: int, extended: bool = False, worst_case: bool = True) -> int:
    """Bits a classic CAN data frame of `dlc` bytes occupies, including the 3-bit interframe space.

    `worst_case=False` gives the length without any stuff bits (the lower bound).
    """
    if not 0 <= dlc <= 8:
        raise ValueError(f"classic CAN DLC must be 0..8 (got {dlc})")
    g = EXTENDED_CONTROL_BITS if extended else STANDARD_CONTROL_BITS
    bits = g + 8 * dlc + UNSTUFFED_TRAILER_BITS
    if worst_case:
        bits += (g + 8 * dlc - 1) // 4
    return bits


class BusTimeline:
    """Busy-until bookkeeping of one bus at `bitrate` bit/s (shared by every node on that bus).

    A frame starts when it is ready (`earliest_ns`) and the bus is idle; its time stamp is the
    end of its EOF (its last bit leaves the wire), and the bus stays busy for the 3-bit
    interframe space after that.
    """

    def __init__(self, bitrate: int) -> None:
        if bitrate <= 0:
            raise ValueError(f"bitrate must be positive (got {bitrate})")
        self.bitrate = int(bitrate)
        self.busy_until_ns = 0
        self.frames = 0
        self.bits = 0
        self.send_errors = 0
        self.last_send_error = ""
        # duration of a frame of each DLC and of its interframe space, in integer ns (rounded up)
        self._dur = tuple(self.bits_ns(frame_bits(n)) for n in range(9))
        self._ifs = self.bits_ns(INTERFRAME_BITS)
        self._bits = tuple(frame_bits(n) for n in range(9))
        # an optional observer of every frame put on this bus: tap(msg, t_ns). The lockstep
        # harness records from here instead of a third bus endpoint, which would cost one more
        # deep copy of every frame in python-can's virtual bus.
        self.tap: Callable[[can.Message, int], None] | None = None
        # the same observer for a whole batch at once: tap_frames([(t_ns, arbitration_id, data)])
        # in wire order, after the batch is on the wire (one call instead of one per frame)
        self.tap_frames: Callable[[list[tuple[int, int, bytes]]], None] | None = None

    def bits_ns(self, bits: int) -> int:
        """Time of `bits` bits on this bus, ns, rounded up."""
        return -(-bits * 1_000_000_000 // self.bitrate)

    def stamp_and_send(
        self, bus: can.BusABC, messages: Sequence[can.Message], earliest_ns: int
    ) -> list[int]:
        """Send a batch that is ready at `earliest_ns`, lowest identifier first (CAN arbitration).

        Sets each `msg.timestamp` (s) and returns each message's stamp in ns, in the order of
        `messages`. A frame the bus refuses (`can.CanError`, e.g. bus-off) takes no wire time,
        is not tapped, gets stamp -1 and is counted in `send_errors` (`last_send_error` says why).
        """
        n = len(messages)
        if n == 1:
            order: Sequence[int] = (0,)
        else:
            ids = [m.arbitration_id for m in messages]
            order = range(n) if ids == sorted(ids) else sorted(range(n), key=ids.__getitem__)
        if bus.__class__ is LockstepBus:
            stamps = self._send_plain(bus, messages, order, earliest_ns)
            if stamps is not None:
                return stamps
        dur_of, ifs, bits_of, tap = self._dur, self._ifs, self._bits, self.tap
        tapped: list[tuple[int, int, bytes]] | None = [] if self.tap_frames is not None else None
        stamps = [0] * n
        t = self.busy_until_ns if self.busy_until_ns > earliest_ns else earliest_ns
        bits_total = 0
        for i in order:
            msg = messages[i]
            if msg.is_extended_id:
                bits = frame_bits(msg.dlc, True)
                dur = self.bits_ns(bits)
            else:
                bits = bits_of[msg.dlc]
                dur = dur_of[msg.dlc]
            end = t + dur - ifs
            msg.timestamp = end / 1e9
            try:
                bus.send(msg)
            except can.CanError as e:
                stamps[i] = -1
                self.send_errors += 1
                self.last_send_error = str(e).splitlines()[0] if str(e) else type(e).__name__
                n -= 1
                continue
            stamps[i] = end
            t = end + ifs
            if tap is not None:
                tap(msg, end)
            if tapped is not None:
                tapped.append((end, msg.arbitration_id, bytes(msg.data)))
            bits_total += bits
        self.frames += n
        self.bits += bits_total
        if n:  # a batch the bus refused entirely leaves the wire as it was
            self.busy_until_ns = t
        if tapped:
            self.tap_frames(tapped)  # type: ignore[misc]
        return stamps

    def _send_plain(
        self, bus: LockstepBus, messages: Sequence[can.Message], order: Sequence[int],
        earliest_ns: int,
    ) -> list[int] | None:
        """`stamp_and_send` of a batch of plain data frames (standard identifier, `bytes` payload
        of `dlc` bytes, no flags) to a lockstep bus that takes it whole: the same stamps, the
        same deliveries in the same order and the same taps, with one delivery call for the
        batch. None (nothing sent, nothing stamped) when the batch is not that: the caller then
        sends frame by frame."""
        dur_of, ifs, bits_of = self._dur, self._ifs, self._bits
        stamps = [0] * len(messages)
        frames: list[tuple[float, int, bytes]] = []
        tapped: list[tuple[int, int, bytes]] = []
        t = self.busy_until_ns if self.busy_until_ns > earliest_ns else earliest_ns
        bits_total = 0
        for i in order:
            msg = messages[i]
            data, dlc = msg.data, msg.dlc
            if (data.__class__ is not bytes or dlc != len(data) or msg.is_extended_id
                    or msg.is_remote_frame or msg.is_error_frame or msg.is_fd
                    or msg.bitrate_switch or msg.error_state_indicator):
                return None  # the time stamps set so far are set again frame by frame
            end = t + dur_of[dlc] - ifs
            stamps[i] = end
            msg.timestamp = ts = end / 1e9
            fid = msg.arbitration_id
            frames.append((ts, fid, data))
            tapped.append((end, fid, data))
            t = end + ifs
            bits_total += bits_of[dlc]
        if not bus.send_frames(frames):
            return None
        self.frames += len(frames)
        self.bits += bits_total
        if frames:
            self.busy_until_ns = t
        tap, tap_frames = self.tap, self.tap_frames
        if tap is not None:
            for i in order:
                tap(messages[i], stamps[i])
        if tap_frames is not None and tapped:
            tap_frames(tapped)
        return stamps


class TxQueue:
    """A node's transmit queue in front of a `BusTimeline`: what a send is on an MCU, a driver
    enqueue. `stamp_and_send` only keeps the batch (its frames' payloads as they are now, since
    the drivers reuse their messages); `flush` puts every kept batch on the wire in the order it
    was queued, through the timeline's own `stamp_and_send` (same stamps, arbitration and
    serialisation time as an immediate send, same taps). The lockstep harness flushes after each
    firmware phase, so the simulated wire's bookkeeping is not counted in the firmware's time.

    The timeline is looked up in `timelines` at each flush (a fault may replace a bus's timeline
    before the run starts). A frame the bus refuses is counted by the timeline when it is
    flushed: `send_errors` / `last_send_error` are the timeline's.
    """

    def __init__(self, timelines: Mapping[str, BusTimeline], name: str) -> None:
        self._timelines = timelines
        self.name = name
        self._pending: list[tuple[can.BusABC, Sequence[can.Message], tuple, int]] = []

    @property
    def timeline(self) -> BusTimeline:
        return self._timelines[self.name]

    @property
    def send_errors(self) -> int:
        return self._timelines[self.name].send_errors

    @property
    def last_send_error(self) -> str:
        return self._timelines[self.name].last_send_error

    @property
    def pending(self) -> int:
        """Batches queued and not yet on the wire."""
        return len(self._pending)

    def stamp_and_send(
        self, bus: can.BusABC, messages: Sequence[can.Message], earliest_ns: int
    ) -> list[int]:
        """Queue a batch ready at `earliest_ns`; returns [] (the stamps are set by `flush`)."""
        self._pending.append((bus, messages, tuple(m.data for m in messages), earliest_ns))
        return []

    def flush(self) -> None:
        """Put every queued batch on the wire, oldest first."""
        if not self._pending:
            return
        tl = self._timelines[self.name]
        for bus, messages, payloads, earliest_ns in self._pending:
            for m, data in zip(messages, payloads, strict=True):
                m.data = data
            tl.stamp_and_send(bus, messages, earliest_ns)
        self._pending.clear()
