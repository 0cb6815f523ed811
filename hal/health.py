"""Receive-side checking of E2E-protected frames, and the counters that record every rejection.

One `RxStream` per protected message a receiver expects (a cylinder's TPDO, the IMU's gyro and
accel frames, a drive's RPDO). `RxStream.accept(msg, now_ns)` runs the checks in this order and
stops at the first failure, counting it in the node's `NodeHealth`:

1. length: DLC and payload length equal the DBC's (`length`);
2. integrity: the profile 1 CRC matches (`crc`);
3. counter value 15 is not a profile 1 counter (`out_of_range`);
4. sequence: counter advanced by 0 (`repeated`) or by more than `max_counter_delta` (`skipped`);
5. freshness: the frame is older than `late_ns` when polled (`late`), or stamped after `now_ns`
   (`early`: on a real bus it would not have arrived yet; in lockstep it means the receiver
   polled before the frame's last bit, e.g. before the TPDO burst ended);
6. plausibility: each payload signal inside its DBC [min, max] (`out_of_range`; the frame is
   still the node's latest sign of life, and signals in range stay usable).

`end_cycle()` is called once per poll: a stream with no frame passing steps 1-5 during that poll
has missed a cycle; after `timeout_cycles` consecutive misses it is timed out (counted once per
episode), and its counter reference is forgotten so the next frame resynchronises.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import can

from hal.codec import MessageCodec
from hal.e2e import SEQ_REPEATED, SEQ_SKIPPED, CounterCheck


@dataclass
class NodeHealth:
    """Counters of one CANopen node as seen by one receiver (frames, not cycles, unless noted)."""

    name: str
    node_id: int
    frames_ok: int = 0
    length: int = 0
    crc: int = 0
    repeated: int = 0
    skipped: int = 0
    late: int = 0
    early: int = 0
    out_of_range: int = 0
    timeouts: int = 0  # episodes: transitions into the timed-out state
    timed_out: bool = False
    missed_cycles: int = 0  # consecutive polls without a usable frame (the worst of its streams)
    heartbeats: int = 0
    nmt_state: int = -1  # last heartbeat's NMT state, -1 = none yet
    emcy: int = 0
    last_emcy_code: int = 0

    @property
    def rejected(self) -> int:
        """Frames rejected for any reason."""
        return (
            self.length
            + self.crc
            + self.repeated
            + self.skipped
            + self.late
            + self.early
            + self.out_of_range
        )

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass
class BusHealth:
    """Per-bus counters of frames that belong to no expected node."""

    name: str
    unknown_id: int = 0  # identifier not in the DBC for this bus (also remote / 29-bit frames)
    not_for_us: int = 0  # a protocol frame this receiver does not consume (e.g. another master's)
    error_frames: int = 0

    def as_dict(self) -> dict:
        return asdict(self)


class RxStream:
    """Checker and last accepted payload of one E2E-protected message from one node."""

    __slots__ = (
        "bad",
        "check",
        "codec",
        "fresh",
        "has_data",
        "health",
        "late_ns",
        "missed",
        "ok",
        "t_ns",
        "timed_out",
        "timeout_cycles",
        "values",
    )

    def __init__(
        self,
        codec: MessageCodec,
        health: NodeHealth,
        *,
        timeout_cycles: int,
        late_ns: int,
        max_counter_delta: int,
    ) -> None:
        self.codec = codec
        self.health = health
        self.check = CounterCheck(max_counter_delta)
        self.timeout_cycles = timeout_cycles
        self.late_ns = late_ns
        self.missed = 0
        self.timed_out = False
        self.fresh = False
        self.has_data = False
        self.ok = False  # the last frame was accepted
        self.t_ns = 0
        self.bad = 0  # out-of-range mask of the last accepted frame
        self.values: list[float] = [0.0] * len(codec.payload_names)

    def accept(self, msg: can.Message, now_ns: int) -> bool:
        """Check one frame; on success store its payload, stamp and range mask. See module doc."""
        h = self.health
        c = self.codec
        data = msg.data
        if msg.dlc != c.dlc or len(data) != c.dlc:
            h.length += 1
            self.ok = False
            return False
        if not c.crc_ok(data):
            h.crc += 1
            self.ok = False
            return False
        counter = c.counter(data)
        if counter > 14:
            h.out_of_range += 1
            self.ok = False
            return False
        seq = self.check.check(counter)
        if seq == SEQ_REPEATED:
            h.repeated += 1
            self.ok = False
            return False
        if seq == SEQ_SKIPPED:
            h.skipped += 1
            self.ok = False
            return False
        t = round(msg.timestamp * 1e9)  # = hal.bus.timestamp_ns, inlined on the hot path
        if now_ns - t > self.late_ns:
            h.late += 1
            self.ok = False
            return False
        if t > now_ns:
            h.early += 1
            self.ok = False
            return False
        self.fresh = True
        values, bad = c.decode_payload(data)
        self.bad = bad
        if bad:
            h.out_of_range += 1
        else:
            h.frames_ok += 1
        self.values = values
        self.t_ns = t
        self.has_data = True
        self.ok = True
        return True

    def end_cycle(self) -> None:
        """Account one poll: reset or advance the miss count, enter/leave the timed-out state."""
        if self.fresh:
            self.fresh = False
            self.missed = 0
            self.timed_out = False
            return
        self.missed += 1
        if self.missed >= self.timeout_cycles and not self.timed_out:
            self.timed_out = True
            self.health.timeouts += 1
            self.check.reset()

    def usable(self, mask: int) -> bool:
        """True if the payload signals in `mask` can be handed on as valid right now."""
        return self.has_data and self.ok and not self.timed_out and not (self.bad & mask)
