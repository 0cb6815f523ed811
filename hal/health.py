"""Receive-side checking of E2E-protected frames, and the health every receiver keeps per node.

One `RxStream` per protected message a receiver expects (a cylinder's TPDO, the IMU's gyro and
accel frames, a drive's RPDO). `RxStream.accept(msg, now_ns)` runs the checks in this order and
stops at the first failure, counting it in the node's `NodeHealth` (and naming it in
`NodeHealth.last_reject`):

1. length: DLC and payload length equal the DBC's (`length`);
2. integrity: the profile 1 CRC matches (`crc`);
3. counter value 15 is not a profile 1 counter (`out_of_range`);
4. sequence: counter advanced by 0 (`repeated`) or by more than `max_counter_delta` (`skipped`);
5. freshness: the frame is older than `late_ns` when polled (`late`), or stamped after `now_ns`
   (`early`: on a real bus it would not have arrived yet; in lockstep it means the receiver
   polled before the frame's last bit, e.g. before the TPDO burst ended);
6. range: every payload signal inside its DBC [min, max] (`out_of_range`);
7. rate: no payload signal moved faster than its limit (hal.toml `[plausibility]`, units/s)
   since the last accepted frame (`implausible`; the first frame after a (re)start has no
   reference and is not rate-checked).

A frame is accepted only if it passes all seven: then, and only then, its values, stamp and
sequence reference are stored and the stream is fresh for this poll. Invalid is never fresh:
`end_cycle()`, once per poll, counts a poll without an accepted frame as missed, whether the
node was silent or sent garbage; after `timeout_cycles` consecutive misses the stream is timed
out (counted once per episode) and its counter and rate references are forgotten, so the next
frame resynchronises.

`NodeHealth` also keeps what the node says of itself: its NMT state from the heartbeat (the
DBC's `nmt_state` value table names `operational`), the heartbeat's age against the consumer
timeout (hal.toml `[heartbeat] consumer_timeout_ms`), and its last EMCY (CiA 301: error code
0x0000 means "no error / reset", anything else is an active emergency). `NodeHealth.problems()`
says in words what is wrong with a node right now (empty when it is healthy).
"""

from __future__ import annotations

import types
from collections.abc import Sequence
from dataclasses import asdict, dataclass, fields

import can
import numpy as np

from hal.codec import MessageCodec, field_source
from hal.e2e import COUNTER_MODULO, SEQ_REPEATED, SEQ_SKIPPED, CounterCheck
from hal.rx_kernels import COL_NAMES

EMCY_NO_ERROR = 0x0000  # CiA 301 emergency error code "error reset or no error"


@dataclass
class NodeHealth:
    """Counters and state of one CANopen node as seen by one receiver (frames unless noted).

    `nmt_operational` is the NMT state value that means operational (from the DBC); -1 = none.
    """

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
    implausible: int = 0  # a signal moved faster than its hal.toml rate limit
    timeouts: int = 0  # episodes: transitions into the timed-out state
    timed_out: bool = False
    missed_cycles: int = 0  # consecutive polls without an accepted frame (worst of its streams)
    heartbeats: int = 0
    nmt_state: int = -1  # last heartbeat's NMT state, -1 = none yet
    hb_t_ns: int = -1  # time stamp of the last heartbeat, -1 = none yet
    hb_lost: bool = False  # no heartbeat within the consumer timeout
    hb_timeouts: int = 0  # episodes of hb_lost
    emcy: int = 0
    emcy_active: bool = False  # the last EMCY's error code is not "no error"
    last_emcy_code: int = 0
    last_emcy_register: int = 0
    last_emcy_t_ns: int = -1
    nmt_operational: int = -1
    last_reject: str = ""  # why the last rejected frame was rejected ("" = none yet)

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
            + self.implausible
        )

    @property
    def heard(self) -> bool:
        """The node has delivered at least one accepted frame and is not timed out now."""
        return self.frames_ok > 0 and not self.timed_out

    @property
    def operational(self) -> bool:
        """The last heartbeat said NMT operational and it is not older than the timeout."""
        return self.nmt_state == self.nmt_operational and not self.hb_lost

    @property
    def ok(self) -> bool:
        """Healthy: heard, operational, no active emergency (what the firmware may rely on)."""
        return self.heard and self.operational and not self.emcy_active

    def problems(self, nmt_names: dict[int, str] | None = None) -> list[str]:
        """What is wrong with this node now, one short phrase each (empty when `ok`)."""
        out = []
        if self.timed_out:
            why = f", last rejected: {self.last_reject}" if self.last_reject else ""
            out.append(f"timed out ({self.missed_cycles} cycles without a valid frame{why})")
        elif self.frames_ok == 0:
            out.append("not heard yet")
        if self.hb_lost:
            out.append("heartbeat lost")
        elif self.nmt_state < 0:
            out.append("no heartbeat yet")
        elif self.nmt_state != self.nmt_operational:
            name = (nmt_names or {}).get(self.nmt_state, str(self.nmt_state))
            out.append(f"NMT {name}")
        if self.emcy_active:
            out.append(
                f"EMCY 0x{self.last_emcy_code:04X} (error register 0x{self.last_emcy_register:02X})"
            )
        return out

    def as_dict(self) -> dict:
        return asdict(self)


@dataclass
class BusHealth:
    """Per-bus counters of frames that belong to no expected node, and the controller state.

    The state comes from the bus object (`can.BusABC.state`) and from SocketCAN-style error
    frames (`hal.lockstep_bus.CAN_ERR_*`), whichever reports worse; `hal.rx` updates it.
    """

    name: str
    unknown_id: int = 0  # identifier not in the DBC for this bus (also remote / 29-bit frames)
    not_for_us: int = 0  # a protocol frame this receiver does not consume (e.g. another master's)
    error_frames: int = 0
    bus_off: bool = False
    error_passive: bool = False
    bus_off_events: int = 0  # episodes of bus_off

    @property
    def state(self) -> str:
        """"bus-off", "error-passive" or "active"."""
        if self.bus_off:
            return "bus-off"
        return "error-passive" if self.error_passive else "active"

    def as_dict(self) -> dict:
        return asdict(self)


# reasons a frame is rejected, as named in NodeHealth.last_reject (= the counter's name)
REJECT_REASONS = (
    "length", "crc", "out_of_range", "repeated", "skipped", "late", "early", "implausible",
)  # fmt: skip


def _row_field(q: int, kind: str) -> property:
    """Attribute `q` of a health row, as the dataclass field's type (bool, int, or a reason)."""
    if kind == "bool":
        return property(lambda h: bool(h._row[q]),
                        lambda h, x: h._row.__setitem__(q, bool(x)))
    if kind == "str":  # last_reject: the reason's index in REJECT_REASONS, -1 = ""
        return property(lambda h: REJECT_REASONS[h._row[q]] if h._row[q] >= 0 else "",
                        lambda h, x: h._row.__setitem__(q, REJECT_REASONS.index(x) if x else -1))
    return property(lambda h: int(h._row[q]), lambda h, x: h._row.__setitem__(q, x))


class NodeHealthRow(NodeHealth):
    """A `NodeHealth` whose counters and state live in `row` (int64, `hal.rx_kernels.COL_NAMES`
    columns), the row of a receiver's array the compiled receive path updates; the same fields,
    read and written as attributes (the other fields stay plain)."""

    def __init__(self, row: np.ndarray, *args: object, **kw: object) -> None:
        self._row = row
        super().__init__(*args, **kw)


_KINDS = {f.name: str(f.type) for f in fields(NodeHealth)}
for _q, _name in enumerate(COL_NAMES):
    setattr(NodeHealthRow, _name, _row_field(_q, _KINDS[_name]))
if COL_NAMES[: len(REJECT_REASONS)] != REJECT_REASONS:
    raise AssertionError("hal.rx_kernels.COL_NAMES must start with REJECT_REASONS")


def _accept_source(
    codec: MessageCodec, late_ns: int, max_delta: int, limits: Sequence[float | None]
) -> str:
    """Python source of `accept(self, msg, now_ns)` and `accept_frame(self, ts, data, now_ns)`
    for one stream: `RxStream.accept_reference` (steps 1-7 of the module doc) unrolled with every
    constant inlined (the frame's layout and CRC from the codec, the stream's late window,
    counter tolerance and rate limits), so a frame costs one call. `accept_frame` is the same
    check of a plain data frame given as its time stamp (s) and payload (its DLC is its length,
    `hal.lockstep_bus`). The tests hold both to the reference on a corpus of good and bad
    frames."""
    checks = _accept_checks(codec, late_ns, max_delta, limits)
    n = codec.dlc
    msg_head = [
        f"def accept(self, msg, now_ns):  # {codec.name}",
        "    data = msg.data",
        f"    if msg.dlc != {n} or len(data) != {n}:",
        "        return self._reject('length')",
        "    ts = msg.timestamp",
    ]
    frame_head = [
        f"def accept_frame(self, ts, data, now_ns):  # {codec.name}",
        f"    if len(data) != {n}:",
        "        return self._reject('length')",
    ]
    return "\n".join(msg_head + checks) + "\n\n\n" + "\n".join(frame_head + checks) + "\n"


def _accept_checks(
    codec: MessageCodec, late_ns: int, max_delta: int, limits: Sequence[float | None]
) -> list[str]:
    """The lines of `_accept_source` after the length check (`data`, `ts` bound)."""
    pay = codec.payload_specs
    body, vals = field_source(pay)
    cb = codec.crc_byte
    got = f"(v >> {8 * cb}) & 255" if cb else "v & 255"
    src = [
        "    v = int.from_bytes(data, 'little')",
        f"    if ({got}) != ({codec.crc_expr}):",
        "        return self._reject('crc')",
        f"    counter = (v >> {codec.counter_shift}) & 15",
        "    if counter > 14:",
        "        return self._reject('out_of_range')",
        "    chk = self.check",
        "    last = chk.last",
        "    chk.last = counter",
        "    if last >= 0:",
        f"        delta = (counter - last) % {COUNTER_MODULO}",
        "        if delta == 0:",
        "            chk.last = last",
        "            return self._reject('repeated')",
        f"        if delta > {max_delta}:",
        "            return self._reject('skipped')",
        "    t = round(ts * 1e9)",
        "    if t > now_ns:",
        "        return self._reject('early')",
        f"    if now_ns - t > {late_ns}:",
        "        return self._reject('late')",
        *body,
    ]
    if pay:
        ok = " and ".join(f"{s.raw_min} <= r{i} <= {s.raw_max}" for i, s in enumerate(pay))
        bads = " | ".join(
            f"(0 if {s.raw_min} <= r{i} <= {s.raw_max} else {1 << i})" for i, s in enumerate(pay)
        )
        src += [
            f"    if not ({ok}):",
            f"        self.bad = {bads}",
            "        return self._reject('out_of_range')",
        ]
    src.append("    self.bad = 0")
    src += [f"    x{i} = {e}" for i, e in enumerate(vals)]
    rate = [
        f"abs(x{i} - last[{i}]) > {lim!r} * dt_s" for i, lim in enumerate(limits) if lim is not None
    ]
    if rate:
        src += [
            "    if self.has_data:",
            "        last = self.values",
            "        dt_s = (t - self.t_ns) * 1e-9",
            f"        if {' or '.join(rate)}:",
            "            return self._reject('implausible')",
        ]
    src += [
        f"    self.values = [{', '.join(f'x{i}' for i in range(len(pay)))}]",
        "    self.t_ns = t",
        "    self.has_data = self.ok = self.fresh = True",
        "    self.health.frames_ok += 1",
        "    return True",
    ]
    return src


_ACCEPT_CACHE: dict[tuple, object] = {}


def _compiled_accept(codec: MessageCodec, late_ns: int, max_delta: int, limits: tuple) -> tuple:
    key = (codec.source, late_ns, max_delta, limits)  # the source is the whole layout and CRC
    fn = _ACCEPT_CACHE.get(key)
    if fn is None:
        scope = dict(codec.crc_scope)
        source = _accept_source(codec, late_ns, max_delta, limits)
        exec(compile(source, f"<accept {codec.name}>", "exec"), scope)
        fn = _ACCEPT_CACHE[key] = (scope["accept"], scope["accept_frame"])
    return fn


class RxStream:
    """Checker and last accepted payload of one E2E-protected message from one node.

    `rate_limits`: per payload signal, its largest plausible |rate of change| (units/s) or None.
    """

    __slots__ = (
        "accept",
        "accept_frame",
        "bad",
        "check",
        "codec",
        "fresh",
        "has_data",
        "health",
        "late_ns",
        "missed",
        "ok",
        "rate_limits",
        "t_ns",
        "timed_out",
        "timeout_cycles",
        "unpack",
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
        rate_limits: Sequence[float | None] | None = None,
    ) -> None:
        self.codec = codec
        self.unpack = codec.unpack
        self.health = health
        self.check = CounterCheck(max_counter_delta)
        self.timeout_cycles = timeout_cycles
        self.late_ns = late_ns
        self.missed = 0
        self.timed_out = False
        self.fresh = False
        self.has_data = False  # values hold an accepted frame's payload (since the last timeout)
        self.ok = False  # the last frame was accepted
        self.t_ns = 0
        self.bad = 0  # out-of-range mask of the last frame that reached the range check
        self.values: list[float] = [0.0] * len(codec.payload_names)  # of the last accepted frame
        limits = tuple(rate_limits) if rate_limits is not None else (None,) * len(self.values)
        if len(limits) != len(self.values):
            raise ValueError(f"{codec.name}: one rate limit per payload signal")
        self.rate_limits = limits
        # accept(msg, now_ns) -> bool: the generated form of `accept_reference`;
        # accept_frame(ts, data, now_ns) -> bool: the same for a plain frame (hal.lockstep_bus)
        fn, fn_frame = _compiled_accept(codec, late_ns, max_counter_delta, limits)
        self.accept = types.MethodType(fn, self)
        self.accept_frame = types.MethodType(fn_frame, self)

    def _reject(self, reason: str) -> bool:
        h = self.health
        setattr(h, reason, getattr(h, reason) + 1)
        h.last_reject = reason
        self.ok = False
        return False

    def accept_reference(self, msg: can.Message, now_ns: int) -> bool:
        """Check one frame; on success store its payload and stamp (module doc, steps 1-7).

        The plain form of the generated `accept`, which is what receivers call."""
        data = msg.data
        c = self.codec
        if msg.dlc != c.dlc or len(data) != c.dlc:
            return self._reject("length")
        if not c.crc_ok(data):
            return self._reject("crc")
        counter = c.counter(data)
        if counter > 14:
            return self._reject("out_of_range")
        seq = self.check.check(counter)
        if seq == SEQ_REPEATED:
            return self._reject("repeated")
        if seq == SEQ_SKIPPED:
            return self._reject("skipped")
        # from here on the frame was received in sequence: the counter reference has moved
        t = round(msg.timestamp * 1e9)  # = hal.bus.timestamp_ns
        if t > now_ns:
            return self._reject("early")
        if now_ns - t > self.late_ns:
            return self._reject("late")
        values, bad = c.decode_payload(data)
        self.bad = bad
        if bad:
            return self._reject("out_of_range")
        if self.has_data:
            dt_s = (t - self.t_ns) * 1e-9
            for x, x0, lim in zip(values, self.values, self.rate_limits, strict=True):
                if lim is not None and abs(x - x0) > lim * dt_s:
                    return self._reject("implausible")
        self.values = values
        self.t_ns = t
        self.has_data = self.ok = self.fresh = True
        self.health.frames_ok += 1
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
            self.ok = False
            self.has_data = False  # no rate reference across a timeout
            self.health.timeouts += 1
            self.check.reset()

    def usable(self, now_ns: int) -> bool:
        """True if the stored payload can be handed on as valid at `now_ns`: the last frame was
        accepted, the stream is not timed out and the payload is not older than `late_ns`."""
        return self.ok and now_ns - self.t_ns <= self.late_ns  # ok is False once timed out
