"""Fault injection between the lockstep buses and their ends, and between the plant and its devices.

`FaultInjector.install(network, timelines, plant)` wraps, in place, every firmware-side and
plant-side python-can end of `tools.harness.BusNetwork` in a `FaultyBus`, swaps the timeline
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

This module decides which fault acts on which frame; the parts live beside it: `faulty_bus`
(the wrapped python-can end), `frame_faults` (the per-kind frame rewrites), `babble` (the flood
and its bus timeline), `plant_faults` (the plant-side faults), `frame_ids` (whose frame is it).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, MutableMapping, Sequence
from typing import Any

import can
import numpy as np

from hal.codec import Protocol
from hal.timeline import BusTimeline
from hal.tx import MODE_BRAKE
from tools.faults.babble import PLANT_END, BabbleTimeline, babble_frames
from tools.faults.fault_spec import FOREVER_NS, FaultSpec
from tools.faults.fault_state import FaultState
from tools.faults.faulty_bus import FaultyBus
from tools.faults.frame_faults import can_frame, corrupt, drop_this, rewrite_signal
from tools.faults.frame_ids import FrameIds
from tools.faults.plant_faults import PLANT_KINDS, FaultyPlant
from tools.logtools.schema import integer, object_schema, string
from tools.realtime_bus import CAN_ERR_BUSOFF

FAULTS_TOPIC = "/faults"
INVALID_KINDS = ("range", "corrupt", "delay", "rate")  # a reading no controller may use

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


class FaultInjector:
    """All faults of one run; see the module docstring."""

    def __init__(self, specs: Sequence[FaultSpec], protocol: Protocol, seed: int) -> None:
        self.protocol = protocol
        ss = np.random.SeedSequence([int(seed) & 0xFFFFFFFF, 0xFA17])
        self.states = [FaultState(s, np.random.default_rng(c))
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
        self._ids = FrameIds(protocol)
        self.last_command: dict[tuple[str, int], tuple[float, float]] = {}
        self._held_by_bus: dict[str, deque] = {}
        self._plant_t: Callable[[], int] = lambda: 0
        # buses whose drives read the bus as a flood leaves it (babble, ends=all)
        self._flooded: dict[str, list[FaultState]] = {}
        for st in self.states:
            if st.spec.kind == "babble" and st.spec.opt("ends") == "all":
                self._flooded.setdefault(st.spec.bus, []).append(st)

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
        if plant is not None:
            self._plant_t = lambda: plant.t_ns
            if any(s.spec.kind in PLANT_KINDS for s in self.states):
                return FaultyPlant(plant, self.states, self._ids)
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
        if telemetry is not None and self.states:  # a fault-free log has no /faults channel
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
    def mark(self, st: FaultState, now: int) -> None:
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
                data = corrupt(st, codec, bytes(msg.data), fid)
                if data != msg.data:  # the counter's first frozen frame is the true one
                    msg.data = bytearray(data)
                    st.frames += 1
                    self.mark(st, now)
            elif k in ("stuck", "range", "rate") and s.signal in codec.payload_names:
                first = fid not in st.frozen
                msg.data = bytearray(rewrite_signal(st, codec, bytes(msg.data), fid))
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
                if k == "bus_off" or drop_this(st):
                    st.frames += 1
                    return None
                continue
            if info is None or (s.node >= 0 and info[0] != s.node):
                continue
            node, _kind, codec = info
            if k == "drop" and s.opt("dir") == "tx":
                if drop_this(st):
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
                msg.data = bytearray(rewrite_signal(st, codec, bytes(msg.data), fid))
                st.frames += 1
        return msg

    def to_plant(self, bus: str, queue: deque) -> can.Message | None:
        """The next frame the drives' end of `bus` reads from `queue` (frames off the wire, in
        order), or None. On a flooded bus (babble, ends=all) the drives read the bus as the flood
        leaves it: the flood's own frames, merged in by stamp, and a frame the flood held back
        (SYNC, a command) only once the sim time has passed its stamp, with everything behind it
        waiting. The time is the later of the firmware's clock and the plant's (the harness
        services the devices at the firmware's phases and between the plant's substeps)."""
        floods = self._flooded.get(bus)
        if floods is None:
            return queue.popleft() if queue else None
        now = max(self.now(), self._plant_t())
        extra = [m for st in floods for m in babble_frames(st, min(now, st.spec.end_ns),
                                                           PLANT_END)]
        if extra:
            merged = sorted([*queue, *extra], key=lambda m: m.timestamp)  # stable: wire order
            queue.clear()
            queue.extend(merged)
        if not queue:
            return None
        head = queue[0]
        key = (head.arbitration_id, round(head.timestamp * 1e9))
        for st in floods:
            if key in st.delayed:
                if key[1] > now:
                    return None  # still on its way: the flood held it back
                st.delayed.discard(key)
        return queue.popleft()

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
                out.append(can_frame(codec.frame_id, data, s.start_ns))
                st.frames += 1
            elif s.kind == "bus_off" and not st.done_once:
                st.done_once = True
                out.append(can.Message(arbitration_id=CAN_ERR_BUSOFF, is_error_frame=True,
                                       is_extended_id=False, dlc=8, data=bytes(8),
                                       timestamp=s.start_ns / 1e9))
                st.frames += 1
            elif s.kind == "babble":
                out += babble_frames(st, min(now, s.end_ns))  # the firmware end's copy
        return out

    def _held(self, bus: str) -> deque:
        return self._held_by_bus.setdefault(bus, deque())
