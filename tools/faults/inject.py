"""Fault injection between the lockstep buses and their ends, and between the plant and its devices.

`FaultInjector.install(network, timelines, plant)` wraps, in place, every firmware-side and
plant-side python-can end of `tools.harness.VirtualNetwork` in a `FaultyBus`, swaps the timeline
of a bus with a babbling node for a `BabbleTimeline`, and returns the plant as the drives see it
(`FaultyPlant`); `bind(clock, telemetry)` gives it the sim time and the `/faults` channel. Nothing
in firmware/ or plant/ is changed or called differently: faults live on the wire (frames are
dropped, held, rewritten or added where the receiving end reads them) and at the plant's public
command/sample calls (a jammed strut, a biased load cell).

Where a fault acts (rx = frames travelling to the firmware, tx = frames from it):

- the firmware end's `recv` applies rx faults, by the frame's bus stamp against the fault window;
  the recorder's frame log (the timeline's tap) keeps the frames as their sender put them on the
  bus, so `wheelleg replay` re-applies the log's fault specs to reproduce what the firmware read;
- the plant end's `recv` applies tx faults (lost, frozen or rewritten commands; bus-off);
- rewritten frames are re-encoded with the DBC codec and the frame's own alive counter, so the
  CRC is valid: a stuck or out-of-range value arrives in an E2E-correct frame.

Every fault's onset and end are published on `/faults` (what, where, when, frames affected) as
soon as the sim time passes them. Randomness (drop probability, flipped bits) comes from one
numpy Generator per fault spawned from the run seed and the fault's index.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, MutableMapping, Sequence
from typing import Any

import can
import numpy as np

from hal.codec import MessageCodec, Protocol
from hal.timeline import BusTimeline, frame_bits
from tools.faults.spec import FOREVER_NS, FaultSpec
from tools.logtools.schema import integer, object_schema, string

FAULTS_TOPIC = "/faults"
INVALID_KINDS = ("range", "corrupt", "delay", "rate")  # a reading no controller may use
CAN_ERR_BUSOFF = 0x40  # SocketCAN error class bit of bus-off (tools/realtime.py reads the same)
PLANT_KINDS = ("strut_jam", "loadcell_bias", "loadcell_dead")
MODE_BRAKE = 0

FAULT_SCHEMA = object_schema(
    {
        "event": string("start/end of the fault window, or frame: an invalid reading (out of "
                        "range, corrupted, late, an implausible jump) handed to the firmware "
                        "at this poll", enum=("start", "end", "frame")),
        "fault": string("the fault spec as given (KIND:TARGET@START[+DURATION][,...])"),
        "kind": string("fault kind (docs/faults.md)"),
        "target": string("BUS[.NODE[.SIGNAL]]"),
        "start_ns": integer("ns", "window start (sim time)"),
        "end_ns": integer("ns", "window end, exclusive; 2^62 = until the end of the run"),
        "frames": integer("count", "frames dropped, held, rewritten or added so far", minimum=0),
    },
    title="an injected fault: onset and end, with the frames it touched",
)


class _State:
    """Run-time state of one fault: its generator, frames touched, frozen values."""

    def __init__(self, spec: FaultSpec, rng: np.random.Generator) -> None:
        self.spec = spec
        self.rng = rng
        self.frames = 0
        self.frozen: dict[int, Any] = {}  # frame id -> frozen payload / counter
        self.done_once = False
        self.bitrate = 1_000_000  # of its bus (babble timing), set by `install`


class FaultInjector:
    """All faults of one run; see the module docstring."""

    def __init__(self, specs: Sequence[FaultSpec], protocol: Protocol, seed: int) -> None:
        self.protocol = protocol
        ss = np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 0xFA17])
        self.states = [_State(s, np.random.default_rng(c))
                       for s, c in zip(specs, ss.spawn(len(specs)), strict=True)]
        self._now: Callable[[], int] = lambda: 0
        self._tel: Any = None
        # (t_ns, order, "start"|"end", state), emitted in time order
        ev = []
        for i, st in enumerate(self.states):
            ev.append((st.spec.start_ns, 2 * i, "start", st))
            if st.spec.end_ns < FOREVER_NS:
                ev.append((st.spec.end_ns, 2 * i + 1, "end", st))
        self._events = deque(sorted(ev, key=lambda e: (e[0], e[1])))
        self._next_event = self._events[0][0] if self._events else FOREVER_NS
        self._ids = _FrameIds(protocol)
        self.last_command: dict[tuple[str, int], tuple[float, float]] = {}
        self._held_by_bus: dict[str, deque] = {}

    @property
    def specs(self) -> tuple[FaultSpec, ...]:
        return tuple(s.spec for s in self.states)

    # -- plugging in ----------------------------------------------------------------------------
    def install(
        self,
        network: Any,
        timelines: MutableMapping[str, BusTimeline] | None = None,
        plant: Any = None,
    ) -> Any:
        """Wrap `network.firmware` / `network.plant` (dicts of python-can ends) in place; swap the
        timeline of a babbled bus; return what the plant's devices should use as the plant.
        Without faults nothing is wrapped: a fault-free run is the harness's own."""
        if not self.states:
            return plant
        for name in list(network.firmware):
            network.firmware[name] = self.wrap_bus(name, "fw", network.firmware[name])
            network.plant[name] = self.wrap_bus(name, "plant", network.plant[name])
        if timelines is not None:
            for st in self.states:
                if st.spec.kind == "babble" and st.spec.bus in timelines:
                    st.bitrate = timelines[st.spec.bus].bitrate
                    timelines[st.spec.bus] = BabbleTimeline(st.bitrate, st)
        if plant is not None and any(s.spec.kind in PLANT_KINDS for s in self.states):
            return FaultyPlant(plant, self)
        return plant

    def wrap_bus(self, name: str, end: str, bus: can.BusABC) -> can.BusABC:
        """One end ("fw" | "plant") of bus `name` with the faults in between: the per-bus form
        of `install`, for a harness that takes a bus-wrapper callable."""
        if end not in ("fw", "plant"):
            raise ValueError(f"end must be 'fw' or 'plant' (got {end!r})")
        return FaultyBus(bus, self, name, end) if self.states else bus

    def bind(self, now_ns: Callable[[], int], telemetry: Any = None) -> None:
        """The sim time source (the firmware's clock) and the sink of `/faults` (optional)."""
        self._now = now_ns
        self._tel = telemetry
        if telemetry is not None:
            telemetry.declare(FAULTS_TOPIC, FAULT_SCHEMA)

    def now(self) -> int:
        return self._now()

    def poll_events(self, now: int) -> None:
        """Publish every onset/end the sim time has passed (in time order)."""
        while now >= self._next_event:
            t, _o, what, st = self._events.popleft()
            if self._tel is not None:
                s = st.spec
                self._tel.publish(FAULTS_TOPIC, t, {
                    "event": what, "fault": s.text, "kind": s.kind, "target": s.target,
                    "start_ns": s.start_ns, "end_ns": s.end_ns, "frames": st.frames,
                })
            self._next_event = self._events[0][0] if self._events else FOREVER_NS

    # -- frame faults ---------------------------------------------------------------------------
    def mark(self, st: _State, now: int) -> None:
        """Publish that an invalid reading of fault `st` reaches the firmware at poll `now`."""
        if self._tel is None:
            return
        s = st.spec
        self._tel.publish(FAULTS_TOPIC, now, {
            "event": "frame", "fault": s.text, "kind": s.kind, "target": s.target,
            "start_ns": s.start_ns, "end_ns": s.end_ns, "frames": st.frames,
        })

    def on_rx(self, bus: str, msg: can.Message, out: list, now: int) -> None:
        """A frame on its way to the firmware: append what the firmware reads to `out`."""
        t = round(msg.timestamp * 1e9)
        fid = msg.arbitration_id
        info = self._ids.rx(bus, fid)
        for st in self.states:
            s = st.spec
            if s.bus != bus or not s.start_ns <= t < s.end_ns:
                continue
            k = s.kind
            if k == "bus_off":
                st.frames += 1
                return
            if info is None:
                continue
            node, kind, codec = info
            mine = s.node < 0 or s.node == node
            if not mine:
                continue
            pdo = kind in ("TPDO", "GYRO", "ACCEL")
            if k == "silent" or (k == "imu_loss" and kind in ("GYRO", "ACCEL")):
                st.frames += 1
                return
            if k == "drive_nmt":
                if pdo:
                    st.frames += 1
                    return
                if kind == "HB":
                    msg.data = bytearray(codec.encode((s.opt("state"),)))
                    st.frames += 1
                continue
            if not pdo:
                continue
            if k == "drop" and s.opt("dir") == "rx":
                count = s.opt("count")
                if (count == 0 or st.frames < count) and st.rng.random() < s.opt("p"):
                    st.frames += 1
                    return
            elif k == "delay":
                st.frames += 1
                self._held(bus).append((t + s.opt("by"), msg, st))
                return
            elif k == "corrupt":
                data = _corrupt(st, codec, bytes(msg.data), fid)
                if data != msg.data:  # the counter's first frozen frame is the true one
                    msg.data = bytearray(data)
                    st.frames += 1
                    self.mark(st, now)
            elif k in ("stuck", "range", "rate") and s.signal in codec.payload_names:
                first = fid not in st.frozen
                msg.data = bytearray(_rewrite_signal(st, codec, bytes(msg.data), fid))
                st.frames += 1
                if k == "range" or (k == "rate" and first):
                    self.mark(st, now)
        out.append(msg)

    def on_tx(self, bus: str, msg: can.Message) -> can.Message | None:
        """A frame from the firmware on its way to the drives: what they read, or None."""
        t = round(msg.timestamp * 1e9)
        fid = msg.arbitration_id
        info = self._ids.tx(bus, fid)
        for st in self.states:
            s = st.spec
            if s.bus != bus:
                continue
            k = s.kind
            active = s.start_ns <= t < s.end_ns
            if k == "drive_ignore" and info is not None and info[0] == s.node and not active \
                    and t < s.start_ns:
                self.last_command[(bus, s.node)] = tuple(info[2].decode_payload(msg.data)[0])
            if not active:
                continue
            if k == "bus_off" or (k == "drop" and s.opt("dir") == "tx" and s.node < 0):
                if k == "bus_off" or _take(st):
                    st.frames += 1
                    return None
                continue
            if info is None or (s.node >= 0 and info[0] != s.node):
                continue
            node, _kind, codec = info
            if k == "drop" and s.opt("dir") == "tx":
                if _take(st):
                    st.frames += 1
                    return None
            elif k == "drive_nmt":
                st.frames += 1
                return None
            elif k == "drive_brake":
                _mode, force = codec.decode_payload(msg.data)[0]
                msg.data = bytearray(codec.encode((MODE_BRAKE, force), codec.counter(msg.data)))
                st.frames += 1
            elif k == "drive_ignore":
                held = self.last_command.get((bus, node))
                if held is not None:
                    msg.data = bytearray(codec.encode(held, codec.counter(msg.data)))
                    st.frames += 1
            elif k in ("stuck", "range", "rate") and s.signal in codec.payload_names:
                msg.data = bytearray(_rewrite_signal(st, codec, bytes(msg.data), fid))
                st.frames += 1
        return msg

    def injected(self, bus: str, now: int) -> list[can.Message]:
        """Frames a fault adds to the firmware's end by `now`: EMCY, bus-off, babble, held."""
        out: list[can.Message] = []
        held = self._held_by_bus.get(bus)
        if held:
            while held and held[0][0] <= now:
                _t, msg, st = held.popleft()
                out.append(msg)
                self.mark(st, now)
        for st in self.states:
            s = st.spec
            if s.bus != bus or now < s.start_ns:
                continue
            if s.kind == "drive_emcy" and not st.done_once:
                st.done_once = True
                codec = self.protocol.node_message(self._ids.node(s.node), "EMCY")
                data = codec.encode((s.opt("code"), s.opt("register"), 0))
                out.append(_frame(codec.frame_id, data, s.start_ns))
                st.frames += 1
            elif s.kind == "bus_off" and not st.done_once:
                st.done_once = True
                out.append(can.Message(arbitration_id=CAN_ERR_BUSOFF, is_error_frame=True,
                                       is_extended_id=False, dlc=8, data=bytes(8),
                                       timestamp=s.start_ns / 1e9))
                st.frames += 1
            elif s.kind == "babble":
                out += _babble_frames(st, min(now, s.end_ns))
        return out

    def _held(self, bus: str) -> deque:
        return self._held_by_bus.setdefault(bus, deque())

    # -- plant faults ---------------------------------------------------------------------------
    def plant_command(self, leg: int, strut: int, force: float, mode: int, t: int):
        for st in self.states:
            s = st.spec
            if s.kind == "strut_jam" and s.active(t) and self._ids.leg_strut(s) == (leg, strut):
                st.frames += 1
                return 0.0, MODE_BRAKE
        return force, mode

    def plant_forces(self, leg: int, forces: np.ndarray, t: int) -> np.ndarray:
        out = forces
        for st in self.states:
            s = st.spec
            if s.kind not in ("loadcell_bias", "loadcell_dead") or not s.active(t):
                continue
            lg, strut = self._ids.leg_strut(s)
            if lg != leg:
                continue
            if out is forces:
                out = np.array(forces, dtype=float)
            out[strut] = (out[strut] + s.opt("bias_n") if s.kind == "loadcell_bias"
                          else s.opt("value_n"))
            st.frames += 1
        return out


def _take(st: _State) -> bool:
    s = st.spec
    count = s.opt("count")
    return (count == 0 or st.frames < count) and st.rng.random() < s.opt("p")


def _frame(fid: int, data: bytes, t_ns: int) -> can.Message:
    return can.Message(arbitration_id=fid, is_extended_id=False, dlc=len(data), data=data,
                       timestamp=t_ns / 1e9)


def _corrupt(st: _State, codec: MessageCodec, data: bytes, fid: int) -> bytes:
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


def _rewrite_signal(st: _State, codec: MessageCodec, data: bytes, fid: int) -> bytes:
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


def _babble_frames(st: _State, upto_ns: int) -> list[can.Message]:
    """The babbler's frames stamped up to `upto_ns` not delivered yet (see BabbleTimeline)."""
    s = st.spec
    dur, period = _babble_timing(s, st.bitrate)
    k0 = st.frozen.get(-1, 0)
    out = []
    k = k0
    while s.start_ns + k * period + dur <= upto_ns:
        out.append(_frame(s.opt("id"), bytes(s.opt("dlc")), s.start_ns + k * period + dur))
        k += 1
    st.frozen[-1] = k
    st.frames += k - k0
    return out


def _babble_timing(s: FaultSpec, bitrate: int) -> tuple[int, int]:
    """(frame duration incl. interframe space, frame period) of a babbler, ns."""
    dur = -(-frame_bits(s.opt("dlc")) * 1_000_000_000 // bitrate)
    return dur, max(dur, round(dur / s.opt("load")))


class BabbleTimeline(BusTimeline):
    """A bus timeline with a babbling node: its frames (identifier `id`, every `period`) win
    arbitration against every higher identifier, so a frame that would start during one waits for
    its end (a flood at load 1 blocks the bus for the whole window). The babbler's own schedule is
    fixed (it does not back off behind frames that won the bus in a gap): an approximation that
    only makes the flood slightly heavier than `load`."""

    def __init__(self, bitrate: int, state: _State) -> None:
        super().__init__(bitrate)
        self._st = state
        s = state.spec
        self.babble_id = s.opt("id")
        self.babble_dur, self.babble_period = _babble_timing(s, bitrate)

    def _free_at(self, t: int) -> int:
        """When a lower-priority frame ready at `t` gets the bus."""
        s = self._st.spec
        if not s.start_ns <= t < s.end_ns:
            return t
        if self.babble_period == self.babble_dur:
            return s.end_ns  # a continuous flood: nothing of lower priority gets on
        b = s.start_ns + (t - s.start_ns) // self.babble_period * self.babble_period
        return b + self.babble_dur if t < b + self.babble_dur else t

    def stamp_and_send(
        self, bus: can.BusABC, messages: Sequence[can.Message], earliest_ns: int
    ) -> list[int]:
        order = sorted(range(len(messages)), key=lambda i: messages[i].arbitration_id)
        stamps = [0] * len(messages)
        for i in order:
            msg = messages[i]
            t = max(self.busy_until_ns, earliest_ns)
            if msg.arbitration_id > self.babble_id:
                t = self._free_at(t)
                self.busy_until_ns = max(self.busy_until_ns, t)
            stamps[i] = super().stamp_and_send(bus, [msg], t)[0]
        return stamps


class FaultyBus(can.BusABC):
    """One end of a lockstep bus with the injector between it and the wire (see module doc)."""

    def __init__(self, raw: can.BusABC, injector: FaultInjector, name: str, end: str) -> None:
        self.raw = raw
        self._inj = injector
        self.name = name
        self._end = end
        self._out: deque[can.Message] = deque()
        super().__init__(channel=getattr(raw, "channel_info", name))

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.raw.send(msg, timeout)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if self._end == "plant":
            while (msg := self.raw.recv(0)) is not None:
                msg = self._inj.on_tx(self.name, msg)
                if msg is not None:
                    return msg
            return None
        if not self._out:
            inj = self._inj
            now = inj.now()
            inj.poll_events(now)
            got: list[can.Message] = inj.injected(self.name, now)
            while (msg := self.raw.recv(0)) is not None:
                inj.on_rx(self.name, msg, got, now)
            self._out.extend(got)
        return self._out.popleft() if self._out else None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.recv(timeout), False

    def shutdown(self) -> None:
        self.raw.shutdown()
        super().shutdown()


class FaultyPlant:
    """The plant as its CAN devices see it: jammed struts, biased or dead load cells."""

    def __init__(self, plant: Any, injector: FaultInjector) -> None:
        self._plant = plant
        self._inj = injector

    def __getattr__(self, name: str) -> Any:
        return getattr(self._plant, name)

    def command_strut(self, leg: int, strut: int, force_n: float, mode: int,
                      t_apply_ns: int) -> None:
        f, m = self._inj.plant_command(leg, strut, force_n, mode, t_apply_ns)
        self._plant.command_strut(leg, strut, f, m, t_apply_ns)

    def sample_struts(self, leg: int):
        lengths, vel, forces = self._plant.sample_struts(leg)
        return lengths, vel, self._inj.plant_forces(leg, forces, self._plant.t_ns)


class _FrameIds:
    """(bus, frame id) -> (node id, message kind, codec), for frames to (`rx`) and from (`tx`) the
    firmware; the leg buses share one table, the body bus has its own."""

    def __init__(self, protocol: Protocol) -> None:
        self._nodes = {n.node_id: n for n in (*protocol.cylinders, protocol.imu)}
        leg_rx, leg_tx, body_rx = {}, {}, {}
        for n in protocol.cylinders:
            for kind in ("TPDO", "HB", "EMCY"):
                c = protocol.node_message(n, kind)
                leg_rx[c.frame_id] = (n.node_id, kind, c)
            c = protocol.node_message(n, "RPDO")
            leg_tx[c.frame_id] = (n.node_id, "RPDO", c)
        for kind in ("GYRO", "ACCEL", "HB", "EMCY"):
            c = protocol.node_message(protocol.imu, kind)
            body_rx[c.frame_id] = (protocol.imu.node_id, kind, c)
        self._rx = {"leg": leg_rx, "body": body_rx}
        self._tx = {"leg": leg_tx, "body": {}}

    def rx(self, bus: str, fid: int):
        return self._rx["body" if bus == "body" else "leg"].get(fid)

    def tx(self, bus: str, fid: int):
        return self._tx["body" if bus == "body" else "leg"].get(fid)

    def node(self, node_id: int):
        return self._nodes[node_id]

    def leg_strut(self, s: FaultSpec) -> tuple[int, int]:
        return int(s.bus[3:]), self._nodes[s.node].strut
