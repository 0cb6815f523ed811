"""Firmware-side receive drivers: strut encoders and force sensors (leg buses), the IMU (body bus).

Use, once per control cycle, after the plant has answered the SYNC:

    rx.poll(bus, now_ns)          # drain every pending frame, check, count (hal.health)
    enc = rx.encoder.read(now_ns) # lengths_m, velocities_mps, t_ns, age_ns, valid  (6,)
    frc = rx.force_sensor.read(now_ns)
    imu = body_rx.imu.read(now_ns)  # gyro_radps, accel_mps2, t_ns, age_ns, valid

A reading's `t_ns` is the time stamp of the frame that carried it (end of frame on the bus; the
sample itself was taken at the SYNC that triggered it); `age_ns = now_ns - t_ns`. `valid[i]` is
True only if strut i's latest frame passed every check of `hal.health.RxStream` (length, CRC,
counter, freshness, DBC range, rate of change), its node is not timed out and the value is not
older than the late window (hal.toml `late_age_cycles`). The values are always those of the last
accepted frame (zeros before the first): a rejected frame's payload is never stored, so an
invalid reading is stale at worst, never garbage. Readings are preallocated and updated in
place by `read()`: copy them to keep a value across cycles.

Health, for the firmware to act on (read-only; updated by `poll`):

    rx.healthy -> bool                 # no fault below
    rx.faults() -> tuple[str, ...]     # one line per problem now, e.g.
        # "leg0: bus-off"
        # "leg0 CYL3 (node 3): timed out (3 cycles without a valid frame, last rejected: crc)"
        # "leg0 CYL2 (node 2): NMT stopped" / "heartbeat lost" / "EMCY 0x8611 (...)"
    rx.nodes_ok -> tuple[bool, ...]    # per node, in `rx.node_ids` order: NodeHealth.ok
    rx.health[node_id] -> NodeHealth   # counters and state (timed_out, nmt_state, hb_lost,
                                       # emcy_active, last_emcy_code, last_reject, ...)
    rx.bus_health -> BusHealth         # bus_off, error_passive, error_frames, unknown ids
    rx.served_invalid -> int           # readings handed out as valid that an independent
                                       # re-check (DBC range, age) finds invalid: must stay 0

A node is ok when it has delivered an accepted frame and is not timed out, its last heartbeat
(within hal.toml `consumer_timeout_ms`) says NMT operational, and it has no active EMCY. The bus
state comes from the bus object's `state` (python-can `BusState`: `ERROR` = bus-off, `PASSIVE`)
and from SocketCAN error frames, the same in lockstep (`hal.lockstep_bus`) and on a real bus.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import partial

import can
import numpy as np

from hal.codec import MessageCodec, NodeInfo, Protocol
from hal.e2e import COUNTER_MODULO, CRC8_TABLE
from hal.error_frames import controller_state
from hal.errors import ConfigError, ProtocolError
from hal.hal_config import HalConfig
from hal.health import EMCY_NO_ERROR, BusHealth, NodeHealth, NodeHealthRow, RxStream
from hal.lockstep_bus import frame_message
from hal.rx_kernels import (
    COL_NAMES,
    P_CRC_BYTE,
    P_CTR_SHIFT,
    P_DLC,
    P_HB_TIMEOUT,
    P_LATE_NS,
    P_MAX_DELTA,
    P_MODULO,
    P_N,
    P_TIMEOUT,
    ST_LAST,
    ST_N,
    accept_rows,
    pack_constants,
    read_legs,
    read_rows,
    signal_layout,
)

_ERROR = can.BusState.ERROR
_PASSIVE = can.BusState.PASSIVE


@dataclass
class EncoderReading:
    """Strut lengths [m] and elongation rates [m/s] (paper Eq. 10: L_dot = J_p^T nu), per strut."""

    lengths_m: np.ndarray
    velocities_mps: np.ndarray
    t_ns: np.ndarray
    age_ns: np.ndarray
    valid: np.ndarray


@dataclass
class ForceReading:
    """Axial strut forces f_i [N] (positive pushes; paper Eq. 10: w = J_p f), per strut."""

    forces_n: np.ndarray
    t_ns: np.ndarray
    age_ns: np.ndarray
    valid: np.ndarray


@dataclass
class ImuReading:
    """Body angular rate [rad/s] and specific force [m/s^2] in frame R; t_ns of the older frame."""

    gyro_radps: np.ndarray
    accel_mps2: np.ndarray
    t_ns: int
    age_ns: int
    valid: bool


def _rate_limits(config: HalConfig, codec: MessageCodec) -> list[float | None]:
    return [config.rate_limit(n) for n in codec.payload_names]


class _BusRx:
    """Drains a bus and routes each frame by identifier; owns the per-node and per-bus health."""

    def __init__(
        self, protocol: Protocol, config: HalConfig, period_ns: int, bus_name: str
    ) -> None:
        if period_ns <= 0:
            raise ValueError(f"period_ns must be positive (got {period_ns})")
        self.protocol = protocol
        self.config = config
        self.period_ns = period_ns
        self.name = bus_name
        self.late_ns = config.late_age_cycles * period_ns
        self.bus_health = BusHealth(bus_name)
        self.health: dict[int, NodeHealth] = {}
        self.served_invalid = 0
        self._streams: list[RxStream] = []
        self._node_streams: list[tuple[NodeHealth, list[RxStream]]] = []
        self._routes: dict[int, object] = {}
        self._frame_routes: dict[int, object] = {}  # the streams' accept_frame, by identifier
        self._hb_timeout_ns = config.heartbeat_timeout_ns
        self._frame_state = can.BusState.ACTIVE  # as the last error frame announced it
        self._healthy = False
        self._nmt_names: dict[int, str] = {}

    @property
    def node_ids(self) -> tuple[int, ...]:
        return tuple(self.health)

    def _add_node(self, node: NodeInfo, row: np.ndarray | None = None) -> NodeHealth:
        hb = self.protocol.node_message(node, "HB")
        nmt = hb.spec.signal(hb.payload_names[0])
        op = nmt.choice("operational")
        h = (NodeHealth(node.name, node.node_id, nmt_operational=op) if row is None
             else NodeHealthRow(row, node.name, node.node_id, nmt_operational=op))
        self._nmt_names = dict(nmt.choices)
        self.health[node.node_id] = h
        emcy = self.protocol.node_message(node, "EMCY")
        self._routes[hb.frame_id] = lambda msg, now, h=h, c=hb: self._on_heartbeat(h, c, msg)
        self._routes[emcy.frame_id] = lambda msg, now, h=h, c=emcy: self._on_emcy(h, c, msg)
        self._node_streams.append((h, []))
        return h

    def _add_stream(
        self, h: NodeHealth, kind: str, node: NodeInfo, timeout_cycles: int
    ) -> RxStream:
        codec = self.protocol.node_message(node, kind)
        s = RxStream(
            codec,
            h,
            timeout_cycles=timeout_cycles,
            late_ns=self.late_ns,
            max_counter_delta=self.config.max_counter_delta,
            rate_limits=_rate_limits(self.config, codec),
        )
        self._streams.append(s)
        for hh, lst in self._node_streams:
            if hh is h:
                lst.append(s)
        self._routes[codec.frame_id] = s.accept
        self._frame_routes[codec.frame_id] = s.accept_frame
        return s

    def _finish(self, kind: str) -> None:
        """Frames of the protocol on this bus that this receiver does not consume; config check."""
        for c in self.protocol.bus_messages(kind):
            if c.frame_id not in self._routes:
                self._routes[c.frame_id] = self._not_for_us
        received = {
            n for c in self.protocol.messages.values() if c.spec.sender != "FW"
            for n in c.payload_names
        }  # fmt: skip
        unknown = sorted(n for n, _ in self.config.rate_limits if n not in received)
        if unknown:
            raise ConfigError(
                f"{self.config.source}: 'plausibility' names no received signal: "
                + ", ".join(unknown)
            )

    def _not_for_us(self, msg: can.Message, now_ns: int) -> None:
        self.bus_health.not_for_us += 1

    @staticmethod
    def _on_heartbeat(h: NodeHealth, codec: MessageCodec, msg: can.Message) -> None:
        if msg.dlc != codec.dlc or len(msg.data) != codec.dlc:
            h.length += 1
            return
        (state,), bad = codec.decode_payload(msg.data)
        if bad:
            h.out_of_range += 1
            return
        h.heartbeats += 1
        h.nmt_state = int(state)
        h.hb_t_ns = round(msg.timestamp * 1e9)
        h.hb_lost = False

    @staticmethod
    def _on_emcy(h: NodeHealth, codec: MessageCodec, msg: can.Message) -> None:
        if msg.dlc != codec.dlc or len(msg.data) != codec.dlc:
            h.length += 1
            return
        (code, register, _vendor), _bad = codec.decode_payload(msg.data)
        h.emcy += 1
        h.last_emcy_code = int(code)
        h.last_emcy_register = int(register)
        h.last_emcy_t_ns = round(msg.timestamp * 1e9)
        h.emcy_active = h.last_emcy_code != EMCY_NO_ERROR

    def _on_error_frame(self, msg: can.Message) -> None:
        self.bus_health.error_frames += 1
        state = controller_state(msg)
        if state is not None:
            self._frame_state = state

    def _route_plain(self, frame: tuple, bus: can.BusABC, now_ns: int) -> None:
        """A plain (ts, id, data) frame no fast path takes: routed as a `can.Message`, or counted
        as an unknown identifier."""
        route = self._routes.get(frame[1])
        if route is None:
            self.bus_health.unknown_id += 1
        else:
            route(frame_message(frame, bus.channel_id), now_ns)

    def poll(self, bus: can.BusABC, now_ns: int) -> int:
        """Drain every pending frame (`recv(timeout=0)`, or the lockstep bus's `drain_frames()`),
        check and count; returns frames read.

        Call exactly once per control cycle: each call is one cycle for the timeouts.
        """
        routes = self._routes
        bh = self.bus_health
        # a lockstep bus hands over the cycle in one call, plain frames as (ts, id, data) tuples
        drain = getattr(bus, "drain_frames", None)
        frames = drain() if drain is not None else iter(partial(bus.recv, 0), None)
        fast = self._frame_routes
        n = 0
        for msg in frames:
            n += 1
            if msg.__class__ is tuple:
                ts, fid, data = msg
                accept = fast.get(fid)
                if accept is not None:
                    accept(ts, data, now_ns)
                    continue
                self._route_plain(msg, bus, now_ns)
                continue
            if msg.is_error_frame:
                self._on_error_frame(msg)
                continue
            route = (
                None
                if (msg.is_remote_frame or msg.is_extended_id)
                else routes.get(msg.arbitration_id)
            )
            if route is None:
                bh.unknown_id += 1
                continue
            route(msg, now_ns)
        self._end_cycle(bus.state, now_ns)
        return n

    def _bus_state(self, state: can.BusState) -> bool:
        """Update the bus's controller state; True when neither bus-off nor error-passive."""
        bh = self.bus_health
        off = state is _ERROR or self._frame_state is _ERROR
        if off and not bh.bus_off:
            bh.bus_off_events += 1
        bh.bus_off = off
        bh.error_passive = not off and (state is _PASSIVE or self._frame_state is _PASSIVE)
        return not (off or bh.error_passive)

    def _end_cycle(self, state: can.BusState, now_ns: int) -> None:
        healthy = self._bus_state(state)
        hb_timeout = self._hb_timeout_ns
        for h, streams in self._node_streams:
            if len(streams) == 1:
                s = streams[0]
                if s.fresh:  # RxStream.end_cycle's common case, inlined
                    s.fresh = False
                    s.missed = h.missed_cycles = 0
                    s.timed_out = h.timed_out = False
                else:
                    s.end_cycle()
                    h.timed_out = s.timed_out
                    h.missed_cycles = s.missed
            else:
                timed_out, missed = False, 0
                for s in streams:
                    s.end_cycle()
                    timed_out = timed_out or s.timed_out
                    missed = s.missed if s.missed > missed else missed
                h.timed_out = timed_out
                h.missed_cycles = missed
            if h.hb_t_ns >= 0 and not h.hb_lost and now_ns - h.hb_t_ns > hb_timeout:
                h.hb_lost = True
                h.hb_timeouts += 1
            if healthy and not (
                h.frames_ok
                and not h.timed_out
                and h.nmt_state == h.nmt_operational
                and not h.hb_lost
                and not h.emcy_active
            ):
                healthy = False
        self._healthy = healthy

    @property
    def healthy(self) -> bool:
        """No fault on this bus or any of its nodes (as of the last poll)."""
        return self._healthy

    @property
    def nodes_ok(self) -> tuple[bool, ...]:
        return tuple(h.ok for h in self.health.values())

    def faults(self) -> tuple[str, ...]:
        """One line per problem on this bus now (as of the last poll); () when healthy."""
        if self._healthy:
            return ()
        out = []
        if self.bus_health.bus_off or self.bus_health.error_passive:
            out.append(f"{self.name}: {self.bus_health.state}")
        for h in self.health.values():
            p = h.problems(self._nmt_names)
            if p:
                out.append(f"{self.name} {h.name} (node {h.node_id}): {'; '.join(p)}")
        return tuple(out)

    def as_dict(self) -> dict:
        """All counters: {'bus': {...}, 'nodes': {node_id: {...}}}."""
        return {
            "bus": self.bus_health.as_dict(),
            "nodes": {k: v.as_dict() for k, v in self.health.items()},
        }


class _Audit:
    """Independent re-check of what a driver hands out as valid: inside the DBC's physical
    range and not older than the late window (counts into the receiver's `served_invalid`)."""

    def __init__(self, rx: _BusRx, codec: MessageCodec, indices: tuple[int, ...]) -> None:
        self._rx = rx
        sig = [codec.spec.signal(codec.payload_names[i]) for i in indices]
        self._limits = [(s.minimum, s.maximum) for s in sig]
        self._late_ns = rx.late_ns

    def count(self, cols: list[list[float]], ts: list[int], valid: list[bool], now: int) -> None:
        """cols: k signals' values, each a list over n struts; ts, valid: per strut."""
        late = self._late_ns
        if now - min(ts) <= late and max(ts) <= now:
            for c, (lo, hi) in zip(cols, self._limits, strict=True):
                if lo > min(c) or max(c) > hi:
                    break
            else:
                return  # the common case: everything in range and fresh, valid or not
        for i, ok in enumerate(valid):
            if ok and not (
                0 <= now - ts[i] <= late
                and all(lo <= c[i] <= hi for c, (lo, hi) in zip(cols, self._limits, strict=True))
            ):
                self._rx.served_invalid += 1

    def count_one(self, values: list[float], t_ns: int, now: int) -> None:
        """`count` of one reading handed out as valid: its k values and its stamp."""
        if 0 <= now - t_ns <= self._late_ns:
            for x, (lo, hi) in zip(values, self._limits, strict=True):
                if lo > x or x > hi:  # as `count`'s first test: a NaN passes it
                    break
            else:
                return
        self._rx.served_invalid += 1


class _RowReader:
    """Signals `idx` of a compiled leg receiver's rows, read in one call (`read_rows`)."""

    def __init__(self, rx: LegBusRx, idx: tuple[int, ...], out: np.ndarray,
                 times: np.ndarray, valid: np.ndarray) -> None:
        self._rx = rx
        codec = rx.tpdo_codec
        sig = [codec.spec.signal(codec.payload_names[i]) for i in idx]
        self._idx = np.array(idx, dtype=np.int64)
        self._limits = np.array([(x.minimum, x.maximum) for x in sig], dtype=np.float64)
        self._args = (rx.late_ns, rx.rows, rx.values, self._idx, self._limits, out, times, valid)

    def read(self, now_ns: int) -> None:
        self._rx.served_invalid += read_rows(now_ns, *self._args)


class StrutEncoder:
    """Strut length and velocity of the six cylinder nodes of one leg bus."""

    def __init__(self, rx: _BusRx, streams: list[RxStream] | None, li: int, vi: int,
                 lv: np.ndarray | None = None) -> None:
        self._streams = streams
        self._li, self._vi = li, vi
        self._late_ns = rx.late_ns
        n = len(rx.health)
        # rows of two blocks (lengths, velocities; t_ns, age_ns): one store each per read
        self._lv = np.zeros((2, n)) if lv is None else lv
        self._times = np.zeros((2, n), dtype=np.int64)
        self.reading = EncoderReading(self._lv[0], self._lv[1], self._times[0], self._times[1],
                                      np.zeros(n, dtype=bool))
        if streams is None:  # a compiled receiver: its rows hold the streams
            self._rows = _RowReader(rx, (li, vi), self._lv, self._times, self.reading.valid)
        else:
            self._rows = None
            self._audit = _Audit(rx, streams[0].codec, (li, vi))

    def read(self, now_ns: int) -> EncoderReading:
        r = self.reading
        if self._rows is not None:
            self._rows.read(now_ns)
            return r
        li, vi = self._li, self._vi
        streams = self._streams
        vals = [s.values for s in streams]
        ls = [v[li] for v in vals]
        vs = [v[vi] for v in vals]
        ts = [s.t_ns for s in streams]
        ages = [now_ns - t for t in ts]
        late = self._late_ns  # valid: the last frame was accepted (not timed out), not stale
        valid = [s.ok and a <= late for s, a in zip(streams, ages, strict=True)]
        # one store per row (a list into a row is cheaper than a tuple of lists into the block)
        r.lengths_m[:] = ls
        r.velocities_mps[:] = vs
        r.t_ns[:] = ts
        r.age_ns[:] = ages
        r.valid[:] = valid
        self._audit.count([ls, vs], ts, valid, now_ns)
        return r


class StrutForceSensor:
    """Axial force of the six cylinder nodes of one leg bus (the load cell in each strut)."""

    def __init__(self, rx: _BusRx, streams: list[RxStream] | None, fi: int,
                 f: np.ndarray | None = None) -> None:
        self._streams = streams
        self._fi = fi
        self._late_ns = rx.late_ns
        n = len(rx.health)
        self._f = np.zeros((1, n)) if f is None else f
        self._times = np.zeros((2, n), dtype=np.int64)  # rows t_ns, age_ns: one store per read
        self.reading = ForceReading(self._f[0], self._times[0], self._times[1],
                                    np.zeros(n, dtype=bool))
        if streams is None:  # a compiled receiver: its rows hold the streams
            self._rows = _RowReader(rx, (fi,), self._f, self._times, self.reading.valid)
        else:
            self._rows = None
            self._audit = _Audit(rx, streams[0].codec, (fi,))

    def read(self, now_ns: int) -> ForceReading:
        r = self.reading
        if self._rows is not None:
            self._rows.read(now_ns)
            return r
        fi = self._fi
        streams = self._streams
        fs = [s.values[fi] for s in streams]
        ts = [s.t_ns for s in streams]
        ages = [now_ns - t for t in ts]
        late = self._late_ns  # valid: as StrutEncoder.read
        valid = [s.ok and a <= late for s, a in zip(streams, ages, strict=True)]
        r.forces_n[:] = fs
        r.t_ns[:] = ts
        r.age_ns[:] = ages
        r.valid[:] = valid
        self._audit.count([fs], ts, valid, now_ns)
        return r


_BUFFER_FRAMES = 32  # TPDOs a compiled poll checks per kernel call (more in a poll: more calls)


class LegBusRx(_BusRx):
    """Receiver of one leg bus (leg0..leg3): six cylinder nodes, their TPDOs, heartbeats, EMCYs.

    `compiled` (default): the TPDOs' checks, the end-of-poll accounting and the readings run as
    compiled kernels over per-node state rows (hal/rx_kernels.py; the nodes' health is a
    `NodeHealthRow` on them). `compiled=False`: the `RxStream` path, their reference.
    `readings`: a C-contiguous float64 (3, n nodes) array the readings live in (rows: lengths m,
    velocities m/s, forces N), e.g. a row of the caller's stacked per-leg buffer; default own.
    """

    def __init__(
        self, protocol: Protocol, config: HalConfig, period_ns: int, bus_name: str = "leg0",
        *, compiled: bool = True, readings: np.ndarray | None = None,
    ) -> None:
        super().__init__(protocol, config, period_ns, bus_name)
        self.compiled = compiled
        nodes = protocol.cylinders
        codecs = [protocol.node_message(n, "TPDO") for n in nodes]
        self.tpdo_codec = c0 = codecs[0]
        names = c0.payload_names
        li, vi = names.index("strut_length"), names.index("strut_velocity")
        fi = names.index("strut_force")
        n_nodes = len(nodes)
        if readings is not None and (readings.shape != (3, n_nodes)
                                     or readings.dtype != np.float64
                                     or not readings.flags.c_contiguous):
            raise ValueError(f"readings must be C-contiguous float64 (3, {n_nodes}), got "
                             f"{readings.dtype} {readings.shape}")
        lv, f = (None, None) if readings is None else (readings[0:2], readings[2:3])
        if not compiled:
            streams = []
            for node in nodes:
                h = self._add_node(node)
                streams.append(self._add_stream(h, "TPDO", node, config.timeout_cycles))
            self._finish("leg")
            self.encoder = StrutEncoder(self, streams, li, vi, lv)
            self.force_sensor = StrutForceSensor(self, streams, fi, f)
            return
        self._check_layout(codecs)
        n, pay = len(nodes), c0.payload_specs
        self.rows = np.zeros((n, ST_N), dtype=np.int64)  # the streams (hal/rx_kernels.py)
        self.rows[:, ST_LAST] = -1  # waiting for first data
        self.values = np.zeros((n, len(pay)))  # the last accepted payload per node
        self._hst = np.zeros((n, len(COL_NAMES)), dtype=np.int64)
        self._tpdo_rows: dict[int, int] = {}
        for i, (node, c) in enumerate(zip(nodes, codecs, strict=True)):
            self._add_node(node, self._hst[i])
            self._hst[i, COL_NAMES.index("last_reject")] = -1
            self._tpdo_rows[c.frame_id] = i
            self._routes[c.frame_id] = self._tpdo_message
        self._finish("leg")
        sigi, sigf = signal_layout(pay, [config.rate_limit(x) for x in names])
        par = np.zeros(P_N, dtype=np.int64)
        par[P_DLC], par[P_CRC_BYTE], par[P_CTR_SHIFT] = c0.dlc, c0.crc_byte, c0.counter_shift
        par[P_MAX_DELTA], par[P_LATE_NS] = config.max_counter_delta, self.late_ns
        par[P_TIMEOUT], par[P_HB_TIMEOUT] = config.timeout_cycles, self._hb_timeout_ns
        par[P_MODULO] = COUNTER_MODULO
        seeds = np.array([c.seed for c in codecs], dtype=np.int64)
        self._ts = np.zeros(_BUFFER_FRAMES)  # the buffered frames: stamps (s)
        self._fr = np.zeros((2, _BUFFER_FRAMES), dtype=np.int64)  # payload, row << 8 | length
        self._raw, self._meta = self._fr
        self._state = (self.rows, self._hst, self.values,
                       pack_constants(par, seeds, sigi, CRC8_TABLE), sigf)
        self.encoder = StrutEncoder(self, None, li, vi, lv)
        self.force_sensor = StrutForceSensor(self, None, fi, f)
        _warm_up(self)

    def _adopt_rows(self, rows: np.ndarray, values: np.ndarray) -> None:
        """Its stream rows and payloads move into `rows`, `values` (a caller's stacked
        buffers, `LegReadings`; the values already copied there)."""
        self.rows, self.values = rows, values
        self._state = (rows, self._hst, values, *self._state[3:])

    @staticmethod
    def _check_layout(codecs: list[MessageCodec]) -> None:
        c0 = codecs[0]
        layout = [(s.start, s.length, s.signed, s.scale, s.offset, s.raw_min, s.raw_max)
                  for s in c0.payload_specs]
        for c in codecs:
            same = [(s.start, s.length, s.signed, s.scale, s.offset, s.raw_min, s.raw_max)
                    for s in c.payload_specs]
            if not c.e2e or (c.dlc, c.crc_byte, c.counter_shift, same) != (
                    c0.dlc, c0.crc_byte, c0.counter_shift, layout):
                raise ProtocolError(f"compiled leg receiver: {c.name} is not an E2E TPDO laid "
                                    f"out as {c0.name}")
            if any(s.length > 62 for s in c.payload_specs):
                raise ProtocolError(f"compiled leg receiver: {c.name} has a signal over 62 bits")

    def _tpdo_message(self, msg: can.Message, now_ns: int) -> None:
        """A TPDO as a `can.Message` (a non-lockstep bus, or a lockstep bus's odd frame):
        checked alone (the frames before it in the poll are checked first)."""
        self._flush(now_ns)
        data = msg.data
        n = len(data) if msg.dlc == len(data) else 255  # a DLC that disagrees: a length error
        self._buffer(msg.timestamp, data, self._tpdo_rows[msg.arbitration_id], n)

    def _buffer(self, ts: float, data: bytes, row: int, n: int) -> None:
        k = self._k
        self._ts[k] = ts
        ok = n == self.tpdo_codec.dlc
        self._raw[k] = int.from_bytes(data, "little", signed=True) if ok else 0
        self._meta[k] = row << 8 | n
        self._k = k + 1

    def _flush(self, now_ns: int) -> None:
        if self._k:
            accept_rows(self._k, self._ts, self._fr, now_ns, 0, *self._state)
            self._k = 0

    _k = 0  # frames buffered and not yet checked

    def poll(self, bus: can.BusABC, now_ns: int) -> int:
        if not self.compiled:
            return super().poll(bus, now_ns)
        drain = getattr(bus, "drain_frames", None)
        if drain is None:  # python-can frames: each routed (TPDOs buffered by _tpdo_message)
            n = self._poll_messages(bus, now_ns)
        else:
            rows = self._tpdo_rows
            ts_b, raw_b, meta_b = self._ts, self._raw, self._meta
            dlc = self.tpdo_codec.dlc
            n = 0
            for msg in drain():
                n += 1
                if msg.__class__ is tuple:
                    ts, fid, data = msg
                    row = rows.get(fid)
                    if row is not None:  # _buffer, inlined: the frame a cycle is made of
                        k = self._k
                        ts_b[k] = ts
                        ln = len(data)
                        raw_b[k] = int.from_bytes(data, "little", signed=True) if ln == dlc else 0
                        meta_b[k] = row << 8 | ln
                        self._k = k = k + 1
                        if k == _BUFFER_FRAMES:
                            self._flush(now_ns)
                        continue
                    self._route_plain(msg, bus, now_ns)
                    continue
                self._route_message(msg, now_ns)
        bus_ok = self._bus_state(bus.state)
        self._healthy = bool(accept_rows(self._k, self._ts, self._fr, now_ns, 3 if bus_ok else 1,
                                         *self._state))
        self._k = 0
        return n

    def _poll_messages(self, bus: can.BusABC, now_ns: int) -> int:
        n = 0
        for msg in iter(partial(bus.recv, 0), None):
            n += 1
            self._route_message(msg, now_ns)
        return n

    def _route_message(self, msg: can.Message, now_ns: int) -> None:
        if msg.is_error_frame:
            self._on_error_frame(msg)
            return
        route = (
            None if (msg.is_remote_frame or msg.is_extended_id)
            else self._routes.get(msg.arbitration_id)
        )
        if route is None:
            self.bus_health.unknown_id += 1
            return
        route(msg, now_ns)


class LegReadings:
    """Every leg receiver's encoder and load-cell readings in one compiled call (`read_legs`).

    `read(now_ns)` is `rx.encoder.read(now_ns)` and `rx.force_sensor.read(now_ns)` of every
    receiver (the same readings, flags and audit counts), then `both[i]` (nodes,) bool: strut
    j's encoder and load cell both valid, and `ok[i]`: all of them. The receivers' state rows
    and the readings' stamps and flags become rows of stacked arrays allocated here (values
    kept); the readings' values must already be rows of one stacked buffer `readings`
    (legs, 3, nodes) (`LegBusRx(readings=...)`). `ok`: the caller's (legs,) bool array to
    write into (default own).
    """

    def __init__(self, receivers: Sequence[LegBusRx], readings: np.ndarray,
                 ok: np.ndarray | None = None) -> None:
        rxs = tuple(receivers)
        n = len(rxs)
        if not all(rx.compiled for rx in rxs) or len({rx.late_ns for rx in rxs}) > 1:
            raise ValueError("leg readings: every receiver compiled, with one late window")
        for i, rx in enumerate(rxs):
            if not (_same_memory(rx.encoder._lv, readings[i, 0:2])
                    and _same_memory(rx.force_sensor._f, readings[i, 2:3])):
                raise ValueError(f"leg readings: {rx.name}'s readings are not row {i} of "
                                 "`readings`")
        self.receivers = rxs
        nodes = rxs[0].rows.shape[0]
        self.readings = readings
        self.ok = np.zeros(n, dtype=bool) if ok is None else ok
        if self.ok.shape != (n,) or self.ok.dtype != np.bool_:
            raise ValueError(f"leg readings: ok must be bool ({n},)")
        self.both = np.zeros((n, nodes), dtype=bool)
        self.both_rows = tuple(self.both[i] for i in range(n))
        self._served = np.zeros(n, dtype=np.int64)
        st = np.stack([rx.rows for rx in rxs])
        vals = np.stack([rx.values for rx in rxs])
        times = np.zeros((n, 2, 2, nodes), dtype=np.int64)
        valid = np.zeros((n, 2, nodes), dtype=bool)
        e0, f0 = rxs[0].encoder._rows, rxs[0].force_sensor._rows
        idx = np.zeros((2, 2), dtype=np.int64)
        limits = np.zeros((2, 2, 2))
        idx[0], limits[0] = e0._idx, e0._limits
        idx[1, :1], limits[1, :1] = f0._idx, f0._limits
        for i, rx in enumerate(rxs):
            enc, frc = rx.encoder, rx.force_sensor
            if not (np.array_equal(enc._rows._idx, idx[0])
                    and np.array_equal(frc._rows._idx, idx[1, :1])
                    and np.array_equal(enc._rows._limits, limits[0])
                    and np.array_equal(frc._rows._limits, limits[1, :1])):
                raise ValueError(f"leg readings: {rx.name} reads another layout")
            times[i, 0], times[i, 1] = enc._times, frc._times
            valid[i, 0], valid[i, 1] = enc.reading.valid, frc.reading.valid
            rx._adopt_rows(st[i], vals[i])
            enc._times = times[i, 0]
            enc.reading.t_ns, enc.reading.age_ns = times[i, 0, 0], times[i, 0, 1]
            enc.reading.valid = valid[i, 0]
            frc._times = times[i, 1]
            frc.reading.t_ns, frc.reading.age_ns = times[i, 1, 0], times[i, 1, 1]
            frc.reading.valid = valid[i, 1]
            enc._rows = _RowReader(rx, tuple(enc._rows._idx.tolist()), enc._lv, enc._times,
                                   enc.reading.valid)
            frc._rows = _RowReader(rx, tuple(frc._rows._idx.tolist()), frc._f, frc._times,
                                   frc.reading.valid)
        self._args = (rxs[0].late_ns, st, vals, idx, limits, readings, times, valid, self.both,
                      self.ok, self._served)

        _warm_up_legs(self._args)

    def read(self, now_ns: int) -> None:
        """Every receiver's encoder and load-cell readings at `now_ns`; `both`, `ok`."""
        if read_legs(now_ns, *self._args):  # the audit found some: must stay 0
            for rx, k in zip(self.receivers, self._served.tolist(), strict=True):
                rx.served_invalid += k


def _same_memory(a: np.ndarray, b: np.ndarray) -> bool:
    """`a` is the array `b` views (same first byte, shape and strides)."""
    return (a.shape == b.shape and a.strides == b.strides
            and a.__array_interface__["data"][0] == b.__array_interface__["data"][0])


_warm_legs = False


def _warm_up_legs(args: tuple) -> None:
    """Load (or compile) `read_legs` at construction with the types `read` passes (on scratch
    copies; once a process)."""
    global _warm_legs
    if not _warm_legs:
        read_legs(0, args[0], *(a.copy() for a in args[1:]))
        _warm_legs = True


_warm = False


def _warm_up(rx: LegBusRx) -> None:
    """Load (or compile) the kernels at construction, not in the first poll (once a process;
    the argument types a poll passes, on scratch copies of the state)."""
    global _warm
    if not _warm:
        state = tuple(a.copy() for a in rx._state)
        accept_rows(0, rx._ts, rx._fr, 0, 3, *state)
        rx.encoder._rows.read(0)
        rx.force_sensor._rows.read(0)
        rx.served_invalid = 0
        _warm = True


class Imu:
    """The body IMU: its gyro and accelerometer frames, each checked on its own."""

    def __init__(self, rx: _BusRx, gyro: RxStream, accel: RxStream) -> None:
        self._gyro, self._accel = gyro, accel
        self._late_ns = rx.late_ns
        self.reading = ImuReading(np.zeros(3), np.zeros(3), 0, 0, False)
        self._audit_g = _Audit(rx, gyro.codec, (0, 1, 2))
        self._audit_a = _Audit(rx, accel.codec, (0, 1, 2))

    def read(self, now_ns: int) -> ImuReading:
        r = self.reading
        g, a = self._gyro, self._accel
        gv, av = g.values, a.values
        r.gyro_radps[:] = gv
        r.accel_mps2[:] = av
        r.t_ns = min(g.t_ns, a.t_ns)
        r.age_ns = now_ns - r.t_ns
        r.valid = g.ok and a.ok and r.age_ns <= self._late_ns
        if r.valid:
            self._audit_g.count_one(gv, g.t_ns, now_ns)
            self._audit_a.count_one(av, a.t_ns, now_ns)
        return r


class BodyBusRx(_BusRx):
    """Receiver of the body bus: the IMU node."""

    def __init__(
        self, protocol: Protocol, config: HalConfig, period_ns: int, bus_name: str = "body"
    ) -> None:
        super().__init__(protocol, config, period_ns, bus_name)
        node = protocol.imu
        h = self._add_node(node)
        gyro = self._add_stream(h, "GYRO", node, config.imu_timeout_cycles)
        accel = self._add_stream(h, "ACCEL", node, config.imu_timeout_cycles)
        self._finish("body")
        self.imu = Imu(self, gyro, accel)
