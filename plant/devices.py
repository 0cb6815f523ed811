"""The plant's CAN devices: six cylinder drives per leg bus and the body IMU.

They are the only way the plant talks to anyone, and they speak only the DBC through `hal`'s
codecs (a real drive implements the same protocol):

- a cylinder drive answers each SYNC with its TPDO (strut length, velocity, force sampled from the
  plant at the SYNC, i.e. when the SYNC frame ended), sent in arbitration order right after it;
- it applies each RPDO (mode, force) at the RPDO frame's time stamp, after checking length, CRC,
  alive counter and range like a real drive: a bad command frame is ignored and counted, the
  drive keeps its previous command; after `missed_command_syncs` SYNCs without a valid command
  it brakes (mode 0), the safe state;
- every node sends its heartbeat (NMT state 5 = operational) every `heartbeat_period_ns`;
- the IMU sends its gyro and accel frames every `plant.imu_period_ns`.

Lockstep and arbitration: frames are committed to a bus timeline in the order the calls happen,
so a frame can never overtake one stamped before it. Within a batch the order is exact (lowest
identifier first). Heartbeats (0x70x, the lowest priority on a leg bus) are therefore sent only
in a `service` call that did not answer a SYNC: after the cycle's RPDOs, where real arbitration
puts them too (the commands are ready before the TPDO burst ends and outrank them). A heartbeat
is stamped at max(due, bus idle), at the first such call at or after its due time.

The plant can only be sampled at its current time, so the IMU sends, per `service` call, the
newest sample due by `now_ns` and counts older due samples it could not send in `overruns`:
call `service` at least every `imu_period_ns` (e.g. after each plant substep) for the full rate.

`PlantGateway.service(now_ns)` does one pass over every bus: drain and act on the frames received,
then send what is due up to `now_ns`. The plant interface used (and nothing else):

    plant.n_legs; plant.t_ns; plant.imu_period_ns
    plant.command_strut(leg, strut, force_n, mode, t_apply_ns)
    plant.sample_struts(leg) -> (lengths_m (6,), velocities_mps (6,), forces_n (6,))
    plant.sample_imu() -> (gyro_radps (3,), accel_mps2 (3,)) | None   # None on the single-leg rig
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from functools import partial
from typing import Any

import can
import numpy as np

from hal.batch_codec import BatchEncoder
from hal.codec import NodeInfo, Protocol
from hal.e2e import next_counter
from hal.errors import BusError
from hal.hal_config import HalConfig
from hal.health import BusHealth, NodeHealth, RxStream
from hal.lockstep_bus import Frame
from hal.timeline import BusTimeline

NMT_OPERATIONAL = 5


def _message(codec) -> can.Message:
    return can.Message(
        arbitration_id=codec.frame_id, is_extended_id=False, dlc=codec.dlc, data=bytes(codec.dlc)
    )


class _Heartbeats:
    """The heartbeat frames of a set of nodes on one bus, due every `period_ns`."""

    def __init__(self, protocol: Protocol, nodes: tuple[NodeInfo, ...], period_ns: int) -> None:
        self._codecs = [protocol.node_message(n, "HB") for n in nodes]
        self._msgs = [_message(c) for c in self._codecs]  # reused: the bus copies what it keeps
        self._payload = [c.encode((NMT_OPERATIONAL,)) for c in self._codecs]
        self.period_ns = period_ns
        self.due_ns = 0

    def send_due(self, bus: can.BusABC, timeline: BusTimeline, now_ns: int) -> None:
        if now_ns < self.due_ns:
            return
        # a late call sends one heartbeat per node, at its due time, and skips the periods missed
        due = self.due_ns
        self.due_ns += ((now_ns - due) // self.period_ns + 1) * self.period_ns
        msgs = self._msgs
        for m, data in zip(msgs, self._payload, strict=True):
            m.data = data  # immutable bytes, always the same (no counter in a heartbeat)
        timeline.stamp_and_send(bus, msgs, due)


def _drainer(bus: can.BusABC) -> Callable[[], Iterable[can.Message | Frame]]:
    """What returns every frame pending on `bus` now: the lockstep bus's `drain_frames` (plain
    data frames as `(timestamp_s, arbitration_id, data)` tuples), else `recv(0)` in a loop."""
    drain = getattr(bus, "drain_frames", None)
    return drain if drain is not None else lambda: iter(partial(bus.recv, 0), None)


class _LegDevices:
    """The six cylinder drives on one leg bus."""

    def __init__(self, leg: int, protocol: Protocol, config: HalConfig, name: str) -> None:
        self.leg = leg
        self.protocol = protocol
        self.nodes = protocol.cylinders
        self.health = {n.node_id: NodeHealth(n.name, n.node_id) for n in self.nodes}
        self.bus_health = BusHealth(name)
        self._tpdo = [protocol.node_message(n, "TPDO") for n in self.nodes]
        self._tpdo_msgs = [_message(c) for c in self._tpdo]
        self._tpdo_batch = BatchEncoder(self._tpdo)  # rows: length, velocity, force
        if self._tpdo[0].payload_names != ("strut_length", "strut_velocity", "strut_force"):
            raise BusError(f"TPDO payload must be (strut_length, strut_velocity, strut_force), "
                           f"got {self._tpdo[0].payload_names}")
        self._sync_id = protocol.sync.frame_id
        # commands: RxStream does the drive's checks; a command is never "late" for a drive
        self._rpdo: dict[int, tuple[int, RxStream]] = {}
        for n in self.nodes:
            c = protocol.node_message(n, "RPDO")
            s = RxStream(
                c,
                self.health[n.node_id],
                timeout_cycles=config.missed_command_syncs,
                late_ns=1 << 62,
                max_counter_delta=config.max_counter_delta,
            )
            self._rpdo[c.frame_id] = (n.strut, s)
        self._rpdo_by_node = [s for _, s in self._rpdo.values()]  # in node order, as self.nodes
        self._known = {c.frame_id for c in protocol.bus_messages("leg")}
        # a plain RPDO frame's whole path in one lookup: (strut, its stream's accept_frame, stream)
        self._plain = {fid: (strut, s.accept_frame, s) for fid, (strut, s) in self._rpdo.items()
                       if fid in self._known}
        self.syncs_since_cmd = [0] * len(self.nodes)
        self.missed_command_syncs = config.missed_command_syncs
        self.braked_on_timeout = [False] * len(self.nodes)
        self.heartbeats = _Heartbeats(protocol, self.nodes, config.heartbeat_period_ns)

    def on_frames(
        self, plant: Any, bus: can.BusABC, timeline: BusTimeline, frames: Iterable[can.Message]
    ) -> bool:
        """Act on the frames received, in order; True if one was a SYNC (answered)."""
        answered = False
        bh, known, sync_id, plain_rpdo = self.bus_health, self._known, self._sync_id, self._plain
        since, braked, leg = self.syncs_since_cmd, self.braked_on_timeout, self.leg
        command = plant.command_strut
        for msg in frames:
            if msg.__class__ is tuple:  # a plain data frame (hal.lockstep_bus): the cycle's case
                ts, fid, data = msg
                entry = plain_rpdo.get(fid)
                if entry is not None:
                    strut, accept, stream = entry
                    t = round(ts * 1e9)  # = hal.bus.timestamp_ns
                    if accept(ts, data, t) and not stream.bad:
                        mode, force = stream.values
                        since[strut] = 0
                        braked[strut] = False
                        command(leg, strut, float(force), int(mode), t)
                    continue  # else a bad frame or an out-of-range mode or force: counted, ignored
                plain = True
            else:
                fid = msg.arbitration_id
                if msg.is_error_frame:
                    bh.error_frames += 1
                    continue
                if msg.is_remote_frame or msg.is_extended_id:
                    bh.unknown_id += 1
                    continue
                ts, data, plain = msg.timestamp, msg.data, False
            if fid not in known:
                bh.unknown_id += 1
                continue
            entry = self._rpdo.get(fid)
            if entry is None:
                if fid == sync_id:
                    self._answer_sync(plant, bus, timeline, round(ts * 1e9))
                    answered = True
                else:
                    bh.not_for_us += 1
                continue
            strut, stream = entry
            t = round(ts * 1e9)
            ok = stream.accept_frame(ts, data, t) if plain else stream.accept(msg, t)
            if not ok or stream.bad:
                continue
            mode, force = stream.values
            since[strut] = 0
            braked[strut] = False
            command(leg, strut, float(force), int(mode), t)
        return answered

    def _answer_sync(self, plant: Any, bus: can.BusABC, timeline: BusTimeline, t_sync: int) -> None:
        lengths, velocities, forces = plant.sample_struts(self.leg)
        batch, msgs = self._tpdo_batch, self._tpdo_msgs
        vals = batch.values
        vals[0] = lengths
        vals[1] = velocities
        vals[2] = forces
        for msg, data in zip(msgs, batch.encode(), strict=True):
            msg.data = data
        timeline.stamp_and_send(bus, msgs, t_sync)
        since = self.syncs_since_cmd
        since[:] = [n + 1 for n in since]
        if max(since) < self.missed_command_syncs:
            return  # the cycle's case: every drive was commanded within its window
        braked, limit = self.braked_on_timeout, self.missed_command_syncs
        for i in range(len(since)):
            if since[i] >= limit and not braked[i]:
                braked[i] = True
                self.health[self.nodes[i].node_id].timeouts += 1
                self._rpdo_by_node[i].check.reset()
                plant.command_strut(self.leg, i, 0.0, 0, t_sync)


class _ImuDevice:
    """The body IMU: gyro and accel frames every `period_ns`, plus its heartbeat."""

    def __init__(self, protocol: Protocol, config: HalConfig, period_ns: int) -> None:
        node = protocol.imu
        self._gyro = protocol.node_message(node, "GYRO")
        self._accel = protocol.node_message(node, "ACCEL")
        self._msgs = [_message(self._gyro), _message(self._accel)]
        self._counter = [0, 0]
        self.period_ns = int(period_ns)
        if self.period_ns <= 0:
            raise BusError(f"plant.imu_period_ns must be positive (got {period_ns})")
        self.due_ns = 0
        self.overruns = 0  # due samples not sent because service() was called too rarely
        self.bus_health = BusHealth("body")
        self._known = {c.frame_id for c in protocol.bus_messages("body")}
        self.heartbeats = _Heartbeats(protocol, (node,), config.heartbeat_period_ns)

    def on_frame(self, msg: can.Message | Frame) -> None:
        if msg.__class__ is tuple:  # a plain data frame (hal.lockstep_bus)
            if msg[1] in self._known:
                self.bus_health.not_for_us += 1  # SYNC: the IMU is free-running
            else:
                self.bus_health.unknown_id += 1
        elif msg.is_error_frame:
            self.bus_health.error_frames += 1
        elif msg.is_remote_frame or msg.is_extended_id or msg.arbitration_id not in self._known:
            self.bus_health.unknown_id += 1
        else:
            self.bus_health.not_for_us += 1  # SYNC: the IMU is free-running

    def send_due(self, plant: Any, bus: can.BusABC, timeline: BusTimeline, now_ns: int) -> None:
        if now_ns < self.due_ns:
            return
        # the plant can only be sampled now: send the newest due sample, count the others
        n_due = (now_ns - self.due_ns) // self.period_ns + 1
        due = self.due_ns + (n_due - 1) * self.period_ns
        self.overruns += n_due - 1
        self.due_ns = due + self.period_ns
        gyro, accel = plant.sample_imu()
        for k, (c, v) in enumerate(((self._gyro, gyro), (self._accel, accel))):
            x, y, z = v.tolist() if isinstance(v, np.ndarray) else map(float, v)
            self._msgs[k].data = c.encode((x, y, z), self._counter[k])
            self._counter[k] = next_counter(self._counter[k])
        timeline.stamp_and_send(bus, self._msgs, due)


class PlantGateway:
    """All plant-side CAN devices, one `service(now_ns)` per lockstep step.

    `buses` maps leg0..leg{n-1} (and `body` when the plant has an IMU) to the plant's bus
    endpoints; `timelines` (same keys) should be the very objects the firmware stamps with, so
    both sides share each bus's busy-until; missing ones are created at the configured bitrate.
    """

    def __init__(
        self,
        plant: Any,
        buses: Mapping[str, can.BusABC],
        protocol: Protocol,
        config: HalConfig,
        timelines: Mapping[str, BusTimeline] | None = None,
    ) -> None:
        self.plant = plant
        self.has_imu = plant.sample_imu() is not None
        names = [f"leg{i}" for i in range(plant.n_legs)] + (["body"] if self.has_imu else [])
        missing = [n for n in names if n not in buses]
        if missing:
            raise BusError(
                f"plant gateway: no bus for {', '.join(missing)} (have {', '.join(buses)})"
            )
        self.buses = {n: buses[n] for n in names}
        tl = dict(timelines or {})
        self.timelines = {n: tl.get(n) or BusTimeline(config.bitrate_bps) for n in names}
        self.legs = [_LegDevices(i, protocol, config, f"leg{i}") for i in range(plant.n_legs)]
        self.imu = _ImuDevice(protocol, config, plant.imu_period_ns) if self.has_imu else None
        self._leg_ends = [
            (d, self.buses[f"leg{i}"], self.timelines[f"leg{i}"], _drainer(self.buses[f"leg{i}"]))
            for i, d in enumerate(self.legs)
        ]
        self._body_drain = _drainer(self.buses["body"]) if self.has_imu else None

    def service(self, now_ns: int) -> None:
        """Drain every bus and act on its frames, then send the heartbeats and IMU frames due."""
        plant = self.plant
        for dev, bus, tl, drain in self._leg_ends:
            frames = drain()
            if not (frames and dev.on_frames(plant, bus, tl, frames)):
                # see the module doc: heartbeats wait for the cycle's commands, which outrank them
                dev.heartbeats.send_due(bus, tl, now_ns)
        if self.imu is not None:
            bus, tl = self.buses["body"], self.timelines["body"]
            for msg in self._body_drain():
                self.imu.on_frame(msg)
            self.imu.send_due(self.plant, bus, tl, now_ns)
            self.imu.heartbeats.send_due(bus, tl, now_ns)

    def health(self) -> dict:
        """Drive-side counters: per leg bus, per node (rejected commands, command timeouts)."""
        out = {}
        for i, dev in enumerate(self.legs):
            out[f"leg{i}"] = {
                "bus": dev.bus_health.as_dict(),
                "nodes": {k: v.as_dict() for k, v in dev.health.items()},
            }
        if self.imu is not None:
            out["body"] = {"bus": self.imu.bus_health.as_dict(), "imu_overruns": self.imu.overruns}
        return out
