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
then send what is due up to `now_ns`. The drives' command checks of a pass run in one compiled
call over every leg bus (`check_commands`, docs/protocol.md "Receive checks"); with
`compiled=False` each drive checks its frames with an `RxStream`, the reference. The plant
interface used (and nothing else):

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

from hal import batch_codec
from hal.batch_codec import BatchEncoder
from hal.codec import MessageCodec, NodeInfo, Protocol, load_protocol
from hal.e2e import COUNTER_MODULO, CRC8_TABLE, next_counter
from hal.errors import BusError
from hal.hal_config import HalConfig, load_hal_config
from hal.health import BusHealth, NodeHealth, NodeHealthRow, RxStream
from hal.jit import kernel, registries_without_scipy
from hal.lockstep_bus import Frame
from hal.rx_kernels import (
    C_FRAMES_OK,
    C_LAST_REJECT,
    COL_NAMES,
    P_CRC_BYTE,
    P_CTR_SHIFT,
    P_DLC,
    P_LATE_NS,
    P_MAX_DELTA,
    P_MODULO,
    P_N,
    P_TIMEOUT,
    R_PAR,
    ST_LAST,
    ST_N,
    ST_T,
    accept_rows,
    pack_constants,
    signal_layout,
)
from hal.timeline import BusTimeline

NMT_OPERATIONAL = 5
# a drive checks a command when it arrives (its own stamp is "now"): never early, never late;
# `accept_rows` gets a "now" after every stamp and a late window longer than any age
_NOW_ANY_NS = 1 << 62
_NEVER_LATE_NS = (1 << 63) - 1
_MODE, _FORCE = 0, 1  # the RPDO payload's signals, in DBC order (checked at construction)


@kernel
def check_commands(ts, meta, data, per_leg, st, hst, vals, ic, sigf, cmd, force):
    """A drive's checks of the RPDO frames k = 0..n-1 in arrival order (n = len(ts)), each by
    `hal.rx_kernels.accept_rows` on its state row (what `hal.health.RxStream.accept_frame` does
    with the frame's own stamp as now: length, CRC, counter, sequence, DBC range; no rate or
    age limit). Frame k: stamp `ts[k]` (s), `meta[k]` = state row << 8 | length (255: not the
    DLC), payload at the next `length` bytes of `data` (uint8, only frames of the DLC's length
    have one there). Row r is strut r % `per_leg` of leg r // `per_leg`. Accepted frame j ->
    column j of `cmd` = (leg, strut, int(mode), stamp ns) and `force[j]` (N). Returns the
    number accepted. The RxStream path of `_LegDevices` (no command batch) is the reference."""
    n = ts.shape[0]
    dlc = ic[R_PAR, P_DLC]
    fr = np.zeros((2, 1), dtype=np.int64)
    one = np.zeros(1)
    off = 0
    m = 0
    for k in range(n):
        row = meta[k] >> 8
        v = np.uint64(0)
        if (meta[k] & 255) == dlc:
            for b in range(dlc):
                v |= np.uint64(data[off + b]) << np.uint64(8 * b)
            off += dlc
        fr[0, 0] = np.int64(v)
        fr[1, 0] = meta[k]
        one[0] = ts[k]
        before = hst[row, C_FRAMES_OK]
        accept_rows(1, one, fr, _NOW_ANY_NS, 0, st, hst, vals, ic, sigf)
        if hst[row, C_FRAMES_OK] != before:
            cmd[0, m] = row // per_leg
            cmd[1, m] = row % per_leg
            cmd[2, m] = np.int64(vals[row, _MODE])
            cmd[3, m] = st[row, ST_T]
            force[m] = vals[row, _FORCE]
            m += 1
    return m


class _CommandBatch:
    """The RPDO frames one `service` pass receives on every leg bus, checked in one compiled
    call (`check_commands`) and then applied in arrival order.

    Row `leg * 6 + strut` of the stream state `st`, the health `hst` and the last command
    `vals` is one drive; `hal.rx_kernels` gives the layouts. A leg's drives append a frame's
    stamp, `meta` and payload to `ts`, `meta`, `data` and call `flush` before anything that
    must come after the commands (a SYNC answer); the gateway flushes at the end of its pass."""

    def __init__(self, protocol: Protocol, config: HalConfig, n_legs: int) -> None:
        codecs = [protocol.node_message(n, "RPDO") for n in protocol.cylinders]
        c0 = codecs[0]
        same = [(s.start, s.length, s.signed, s.scale, s.offset, s.raw_min, s.raw_max)
                for s in c0.payload_specs]
        for c in codecs:
            if not c.e2e or (c.dlc, c.crc_byte, c.counter_shift) != (
                    c0.dlc, c0.crc_byte, c0.counter_shift) or same != [
                    (s.start, s.length, s.signed, s.scale, s.offset, s.raw_min, s.raw_max)
                    for s in c.payload_specs]:
                raise BusError(f"drive commands: {c.name} is not an E2E RPDO laid out as "
                               f"{c0.name}")
        if c0.payload_names[_MODE] != "drive_mode" or len(c0.payload_names) != 2:
            raise BusError(f"RPDO payload must be (drive_mode, force), got {c0.payload_names}")
        self.dlc = c0.dlc
        self.per_leg = len(codecs)
        rows = n_legs * len(codecs)
        self.st = np.zeros((rows, ST_N), dtype=np.int64)
        self.st[:, ST_LAST] = -1  # waiting for the first command
        self.hst = np.zeros((rows, len(COL_NAMES)), dtype=np.int64)
        self.hst[:, C_LAST_REJECT] = -1
        self.vals = np.zeros((rows, len(c0.payload_names)))
        par = np.zeros(P_N, dtype=np.int64)
        par[P_DLC], par[P_CRC_BYTE], par[P_CTR_SHIFT] = c0.dlc, c0.crc_byte, c0.counter_shift
        par[P_MAX_DELTA], par[P_LATE_NS] = config.max_counter_delta, _NEVER_LATE_NS
        par[P_TIMEOUT], par[P_MODULO] = config.missed_command_syncs, COUNTER_MODULO
        seeds = np.array([c.seed for c in codecs] * n_legs, dtype=np.int64)
        sigi, sigf = signal_layout(c0.payload_specs, [None] * len(c0.payload_specs))
        self._state = (self.st, self.hst, self.vals,
                       pack_constants(par, seeds, sigi, CRC8_TABLE), sigf)
        self.ts: list[float] = []
        self.meta: list[int] = []
        self.data: list[bytes] = []
        self._grow(64)
        # by leg, each leg's `syncs_since_cmd` and `braked_on_timeout` (set by the gateway)
        self.since: list[list[int]] = []
        self.braked: list[list[bool]] = []
        with registries_without_scipy():  # load (or compile) it now, not in the first tick
            self._check(np.zeros(0), np.zeros(0, dtype=np.int64), np.frombuffer(b"", np.uint8))

    def _grow(self, n: int) -> None:
        self._cmd = np.zeros((4, n), dtype=np.int64)
        self._force = np.zeros(n)

    def _check(self, ts: np.ndarray, meta: np.ndarray, data: np.ndarray) -> int:
        return check_commands(ts, meta, data, self.per_leg, *self._state, self._cmd,
                              self._force)

    def flush(self, plant: Any) -> None:
        """Check the frames put in since the last flush and apply the accepted commands."""
        n = len(self.ts)
        if not n:
            return
        if n > self._force.shape[0]:
            self._grow(n)
        m = self._check(np.array(self.ts), np.array(self.meta, dtype=np.int64),
                        np.frombuffer(b"".join(self.data), np.uint8))
        self.ts.clear()
        self.meta.clear()
        self.data.clear()
        if not m:
            return
        command, since, braked = plant.command_strut, self.since, self.braked
        legs, struts, modes, stamps = self._cmd[:, :m].tolist()
        for leg, strut, mode, t, force in zip(legs, struts, modes, stamps,
                                              self._force[:m].tolist(), strict=True):
            since[leg][strut] = 0
            braked[leg][strut] = False
            command(leg, strut, force, mode, t)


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
    """The six cylinder drives on one leg bus; their command checks run in `batch` (compiled,
    shared by every leg bus) or, without one, in an `RxStream` per drive (the reference)."""

    def __init__(self, leg: int, protocol: Protocol, config: HalConfig, name: str,
                 batch: _CommandBatch | None = None) -> None:
        self.leg = leg
        self.protocol = protocol
        self.nodes = protocol.cylinders
        self.bus_health = BusHealth(name)
        self._tpdo = [protocol.node_message(n, "TPDO") for n in self.nodes]
        self._tpdo_msgs = [_message(c) for c in self._tpdo]
        self._tpdo_batch = BatchEncoder(self._tpdo)  # rows: length, velocity, force
        batch_codec.warm_up_from(3, len(self._tpdo))
        if self._tpdo[0].payload_names != ("strut_length", "strut_velocity", "strut_force"):
            raise BusError(f"TPDO payload must be (strut_length, strut_velocity, strut_force), "
                           f"got {self._tpdo[0].payload_names}")
        self._sync_id = protocol.sync.frame_id
        self._known = {c.frame_id for c in protocol.bus_messages("leg")}
        self.batch = batch
        rpdo: list[MessageCodec] = [protocol.node_message(n, "RPDO") for n in self.nodes]
        if batch is not None:
            base = leg * batch.per_leg
            self.health = {n.node_id: NodeHealthRow(batch.hst[base + i], n.name, n.node_id)
                           for i, n in enumerate(self.nodes)}
            # a command frame's batch entry: its drive's state row, shifted for `meta`
            self._rows = {c.frame_id: (base + i) << 8 for i, c in enumerate(rpdo)
                          if c.frame_id in self._known}
            self._st = batch.st[base:base + len(self.nodes)]
            self.on_frames = self._on_frames_batched  # type: ignore[method-assign]
        else:
            self.health = {n.node_id: NodeHealth(n.name, n.node_id) for n in self.nodes}
            # commands: RxStream does the drive's checks; a command is never "late" for a drive
            self._rpdo: dict[int, tuple[int, RxStream]] = {}
            for n, c in zip(self.nodes, rpdo, strict=True):
                s = RxStream(
                    c,
                    self.health[n.node_id],
                    timeout_cycles=config.missed_command_syncs,
                    late_ns=1 << 62,
                    max_counter_delta=config.max_counter_delta,
                )
                self._rpdo[c.frame_id] = (n.strut, s)
            self._rpdo_by_node = [s for _, s in self._rpdo.values()]  # in node order
            # a plain RPDO frame's whole path in one lookup: (strut, its accept_frame, stream)
            self._plain = {fid: (strut, s.accept_frame, s) for fid, (strut, s) in
                           self._rpdo.items() if fid in self._known}
        self.syncs_since_cmd = [0] * len(self.nodes)
        self.missed_command_syncs = config.missed_command_syncs
        self.braked_on_timeout = [False] * len(self.nodes)
        self.heartbeats = _Heartbeats(protocol, self.nodes, config.heartbeat_period_ns)

    def _on_frames_batched(
        self, plant: Any, bus: can.BusABC, timeline: BusTimeline, frames: Iterable[can.Message]
    ) -> bool:
        """`on_frames` with the commands put in the shared batch (applied at its flush, which
        comes before a SYNC is answered, so in the same order as the reference)."""
        answered = False
        bh, known, sync_id, rows, batch = (self.bus_health, self._known, self._sync_id,
                                           self._rows, self.batch)
        put_ts, put_meta, put_data, dlc = (batch.ts.append, batch.meta.append,
                                           batch.data.append, batch.dlc)
        for msg in frames:
            if msg.__class__ is tuple:  # a plain data frame (hal.lockstep_bus): the cycle's case
                ts, fid, data = msg
                row = rows.get(fid)
                if row is not None:
                    put_ts(ts)
                    if len(data) == dlc:
                        put_meta(row | dlc)
                        put_data(data)
                    else:
                        put_meta(row | 255)  # a length error
                    continue
            else:
                fid = msg.arbitration_id
                if msg.is_error_frame:
                    bh.error_frames += 1
                    continue
                if msg.is_remote_frame or msg.is_extended_id:
                    bh.unknown_id += 1
                    continue
                ts = msg.timestamp
                row = rows.get(fid)
                if row is not None:
                    put_ts(ts)
                    data = msg.data
                    if msg.dlc == dlc and len(data) == dlc:
                        put_meta(row | dlc)
                        put_data(data)
                    else:
                        put_meta(row | 255)
                    continue
            if fid not in known:
                bh.unknown_id += 1
            elif fid == sync_id:
                batch.flush(plant)
                self._answer_sync(plant, bus, timeline, round(ts * 1e9))
                answered = True
            else:
                bh.not_for_us += 1
        return answered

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
        msgs = self._tpdo_msgs
        for msg, data in zip(msgs, self._tpdo_batch.encode_from((lengths, velocities, forces)),
                             strict=True):
            msg.data = data
        timeline.stamp_and_send(bus, msgs, t_sync)
        since = self.syncs_since_cmd
        since[:] = [n + 1 for n in since]
        limit = self.missed_command_syncs
        if max(since) < limit:
            return  # the cycle's case: every drive was commanded within its window
        braked = self.braked_on_timeout
        for i in range(len(since)):
            if since[i] >= limit and not braked[i]:
                braked[i] = True
                self.health[self.nodes[i].node_id].timeouts += 1
                if self.batch is not None:
                    self._st[i, ST_LAST] = -1  # the next command resynchronises
                else:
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
        m_gyro, m_accel = msgs = self._msgs
        k_gyro, k_accel = self._counter
        # the codecs take any sequence of three floats (and reject another length)
        m_gyro.data = self._gyro.encode(
            gyro.tolist() if isinstance(gyro, np.ndarray) else [float(x) for x in gyro], k_gyro)
        m_accel.data = self._accel.encode(
            accel.tolist() if isinstance(accel, np.ndarray) else [float(x) for x in accel],
            k_accel)
        self._counter = [next_counter(k_gyro), next_counter(k_accel)]
        timeline.stamp_and_send(bus, msgs, due)


def warm_up() -> None:
    """Load (or, on a fresh installation, compile) the devices' kernels with the run's types: a
    command batch on the packaged protocol (its construction dispatches `check_commands`) and a
    leg's TPDO batch encoder, from arrays (`encode_from_rows`)."""
    protocol, config = load_protocol(), load_hal_config()
    _CommandBatch(protocol, config, 1)
    BatchEncoder([protocol.node_message(n, "TPDO") for n in protocol.cylinders])
    batch_codec.warm_up_from(3, len(protocol.cylinders))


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
        compiled: bool = True,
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
        # compiled: every leg's command frames checked in one call per pass (`_CommandBatch`);
        # off: an RxStream per drive, the reference
        self._batch = _CommandBatch(protocol, config, plant.n_legs) if compiled else None
        self.legs = [_LegDevices(i, protocol, config, f"leg{i}", self._batch)
                     for i in range(plant.n_legs)]
        if self._batch is not None:
            self._batch.since = [d.syncs_since_cmd for d in self.legs]
            self._batch.braked = [d.braked_on_timeout for d in self.legs]
        self.imu = _ImuDevice(protocol, config, plant.imu_period_ns) if self.has_imu else None
        self._leg_ends = [
            (d, self.buses[f"leg{i}"], self.timelines[f"leg{i}"], _drainer(self.buses[f"leg{i}"]),
             d.heartbeats)
            for i, d in enumerate(self.legs)
        ]
        self._body = (
            (self.imu, self.buses["body"], self.timelines["body"], _drainer(self.buses["body"]),
             self.imu.heartbeats) if self.imu is not None else None)

    def service(self, now_ns: int) -> None:
        """Drain every bus and act on its frames, then send the heartbeats and IMU frames due."""
        plant = self.plant
        for dev, bus, tl, drain, hb in self._leg_ends:
            frames = drain()
            if frames and dev.on_frames(plant, bus, tl, frames):
                continue
            # see the module doc: heartbeats wait for the cycle's commands, which outrank them
            if now_ns >= hb.due_ns:
                hb.send_due(bus, tl, now_ns)
        if self._batch is not None and self._batch.ts:
            self._batch.flush(plant)
        if self._body is not None:
            imu, bus, tl, drain, hb = self._body
            for msg in drain():
                imu.on_frame(msg)
            if now_ns >= imu.due_ns:
                imu.send_due(plant, bus, tl, now_ns)
            if now_ns >= hb.due_ns:
                hb.send_due(bus, tl, now_ns)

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
