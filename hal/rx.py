"""Firmware-side receive drivers: strut encoders and force sensors (leg buses), the IMU (body bus).

Use, once per control cycle, after the plant has answered the SYNC:

    rx.poll(bus, now_ns)          # drain every pending frame, check, count (hal.health)
    enc = rx.encoder.read(now_ns) # lengths_m, velocities_mps, t_ns, age_ns, valid  (6,)
    frc = rx.force_sensor.read(now_ns)

A reading's `t_ns` is the time stamp of the frame that carried it (end of frame on the bus; the
sample itself was taken at the SYNC that triggered it); `age_ns = now_ns - t_ns`; `valid[i]` is
False whenever strut i's latest frame was rejected, its node is timed out, it never sent, or the
value is outside the DBC range: an invalid value is never flagged valid. Readings are
preallocated and updated in place by `read()`: copy them to keep a value across cycles.
"""

from __future__ import annotations

from dataclasses import dataclass

import can
import numpy as np

from hal.codec import NodeInfo, Protocol
from hal.hal_config import HalConfig
from hal.health import BusHealth, NodeHealth, RxStream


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


def _empty_strut_arrays(n: int) -> tuple[np.ndarray, ...]:
    return (
        np.zeros(n),
        np.zeros(n, dtype=np.int64),
        np.zeros(n, dtype=np.int64),
        np.zeros(n, dtype=bool),
    )


class _BusRx:
    """Drains a bus and routes each frame by identifier; owns the per-node and per-bus counters."""

    def __init__(
        self, protocol: Protocol, config: HalConfig, period_ns: int, bus_name: str
    ) -> None:
        if period_ns <= 0:
            raise ValueError(f"period_ns must be positive (got {period_ns})")
        self.protocol = protocol
        self.config = config
        self.period_ns = period_ns
        self.bus_health = BusHealth(bus_name)
        self.health: dict[int, NodeHealth] = {}
        self._streams: list[RxStream] = []
        self._node_streams: list[tuple[NodeHealth, list[RxStream]]] = []
        self._routes: dict[int, object] = {}

    def _add_node(self, node: NodeInfo) -> NodeHealth:
        h = NodeHealth(node.name, node.node_id)
        self.health[node.node_id] = h
        hb = self.protocol.node_message(node, "HB")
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
            late_ns=self.config.late_age_cycles * self.period_ns,
            max_counter_delta=self.config.max_counter_delta,
        )
        self._streams.append(s)
        for hh, lst in self._node_streams:
            if hh is h:
                lst.append(s)
        self._routes[codec.frame_id] = s.accept
        return s

    def _ignore(self, kind: str) -> None:
        """Frames of the protocol on this bus that this receiver does not consume."""
        for c in self.protocol.bus_messages(kind):
            if c.frame_id not in self._routes:
                self._routes[c.frame_id] = self._not_for_us

    def _not_for_us(self, msg: can.Message, now_ns: int) -> None:
        self.bus_health.not_for_us += 1

    @staticmethod
    def _on_heartbeat(h: NodeHealth, codec, msg: can.Message) -> None:
        if msg.dlc != codec.dlc or len(msg.data) != codec.dlc:
            h.length += 1
            return
        (state,), bad = codec.decode_payload(msg.data)
        if bad:
            h.out_of_range += 1
            return
        h.heartbeats += 1
        h.nmt_state = int(state)

    @staticmethod
    def _on_emcy(h: NodeHealth, codec, msg: can.Message) -> None:
        if msg.dlc != codec.dlc or len(msg.data) != codec.dlc:
            h.length += 1
            return
        h.emcy += 1
        h.last_emcy_code = int(codec.decode_payload(msg.data)[0][0])

    def poll(self, bus: can.BusABC, now_ns: int) -> int:
        """Drain every pending frame (recv(timeout=0)), check and count; returns frames read.

        Call exactly once per control cycle: each call is one cycle for the timeouts.
        """
        routes = self._routes
        bh = self.bus_health
        n = 0
        while True:
            msg = bus.recv(timeout=0)
            if msg is None:
                break
            n += 1
            if msg.is_error_frame:
                bh.error_frames += 1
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
        for s in self._streams:
            s.end_cycle()
        for h, streams in self._node_streams:
            if streams:
                h.timed_out = any(s.timed_out for s in streams)
                h.missed_cycles = max(s.missed for s in streams)
        return n

    def as_dict(self) -> dict:
        """All counters: {'bus': {...}, 'nodes': {node_id: {...}}}."""
        return {
            "bus": self.bus_health.as_dict(),
            "nodes": {k: v.as_dict() for k, v in self.health.items()},
        }


class StrutEncoder:
    """Strut length and velocity of the six cylinder nodes of one leg bus."""

    def __init__(self, streams: list[RxStream], length_idx: int, velocity_idx: int) -> None:
        self._streams = streams
        self._li, self._vi = length_idx, velocity_idx
        self._mask = (1 << length_idx) | (1 << velocity_idx)
        n = len(streams)
        lengths, t, age, valid = _empty_strut_arrays(n)
        self.reading = EncoderReading(lengths, np.zeros(n), t, age, valid)

    def read(self, now_ns: int) -> EncoderReading:
        r = self.reading
        for i, s in enumerate(self._streams):
            ok = s.usable(self._mask)
            r.valid[i] = ok
            if s.has_data:
                r.lengths_m[i] = s.values[self._li]
                r.velocities_mps[i] = s.values[self._vi]
                r.t_ns[i] = s.t_ns
        np.subtract(now_ns, r.t_ns, out=r.age_ns)
        return r


class StrutForceSensor:
    """Axial force of the six cylinder nodes of one leg bus (the load cell in each strut)."""

    def __init__(self, streams: list[RxStream], force_idx: int) -> None:
        self._streams = streams
        self._fi = force_idx
        self._mask = 1 << force_idx
        forces, t, age, valid = _empty_strut_arrays(len(streams))
        self.reading = ForceReading(forces, t, age, valid)

    def read(self, now_ns: int) -> ForceReading:
        r = self.reading
        for i, s in enumerate(self._streams):
            r.valid[i] = s.usable(self._mask)
            if s.has_data:
                r.forces_n[i] = s.values[self._fi]
                r.t_ns[i] = s.t_ns
        np.subtract(now_ns, r.t_ns, out=r.age_ns)
        return r


class LegBusRx(_BusRx):
    """Receiver of one leg bus (leg0..leg3): six cylinder nodes, their TPDOs, heartbeats, EMCYs."""

    def __init__(
        self, protocol: Protocol, config: HalConfig, period_ns: int, bus_name: str = "leg0"
    ) -> None:
        super().__init__(protocol, config, period_ns, bus_name)
        streams = []
        for node in protocol.cylinders:
            h = self._add_node(node)
            streams.append(self._add_stream(h, "TPDO", node, config.timeout_cycles))
        self._ignore("leg")
        names = streams[0].codec.payload_names
        self.encoder = StrutEncoder(
            streams, names.index("strut_length"), names.index("strut_velocity")
        )
        self.force_sensor = StrutForceSensor(streams, names.index("strut_force"))


class Imu:
    """The body IMU: its gyro and accelerometer frames, each checked on its own."""

    def __init__(self, gyro: RxStream, accel: RxStream) -> None:
        self._gyro, self._accel = gyro, accel
        self.reading = ImuReading(np.zeros(3), np.zeros(3), 0, 0, False)

    def read(self, now_ns: int) -> ImuReading:
        r = self.reading
        g, a = self._gyro, self._accel
        if g.has_data:
            r.gyro_radps[:] = g.values
        if a.has_data:
            r.accel_mps2[:] = a.values
        r.valid = g.usable(0b111) and a.usable(0b111)
        r.t_ns = min(g.t_ns, a.t_ns)
        r.age_ns = now_ns - r.t_ns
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
        self._ignore("body")
        self.imu = Imu(gyro, accel)
