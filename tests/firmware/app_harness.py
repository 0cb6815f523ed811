"""A firmware with fake buses and no plant: the test drives every frame it reads.

`FakeLeg` answers each SYNC with six TPDOs built from the lengths, velocities and forces the test
sets (valid E2E, its own alive counters, stamped inside the sensor window), so a test can hold a
pose, starve a node for a cycle or feed an unreachable pose, and read back the six force commands
and drive modes the firmware sent.
"""

from __future__ import annotations

from collections import deque

import can
import numpy as np

from firmware.app import Firmware, FirmwareConfig, LegMission
from firmware.clock import SimClock
from firmware.kinematics import inverse_kinematics
from firmware.params import load_params
from firmware.references import Hold
from firmware.telemetry import NullTelemetry
from hal.codec import load_protocol
from hal.hal_config import load_hal_config

PERIOD_NS = 3_000_000
SENSOR_WINDOW_NS = 1_000_000
COMPUTE_NS = 500_000
PROTOCOL = load_protocol()


class FakeBus(can.BusABC):
    """A bus end whose received frames the test queues and whose sent frames it reads."""

    def __init__(self) -> None:
        self.rx: deque[can.Message] = deque()
        self.sent: list[can.Message] = []
        super().__init__(channel="fake")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent.append(can.Message(arbitration_id=msg.arbitration_id, data=bytes(msg.data),
                                     is_extended_id=False, timestamp=msg.timestamp))

    def _recv_internal(self, timeout):
        return (self.rx.popleft() if self.rx else None), False


class FakeLeg:
    """Six cylinder nodes on one fake bus: their TPDO answers come from `lengths/forces`."""

    def __init__(self, bus: FakeBus) -> None:
        self.bus = bus
        self.codecs = [PROTOCOL.node_message(n, "TPDO") for n in PROTOCOL.cylinders]
        self.counters = [0] * 6
        self.lengths = np.zeros(6)
        self.velocities = np.zeros(6)
        self.forces = np.zeros(6)
        self.skip: set[int] = set()  # struts whose next TPDO is lost (one cycle)
        self.bad_crc: set[int] = set()
        self.heartbeat = [PROTOCOL.node_message(n, "HB") for n in PROTOCOL.cylinders]
        hb = self.heartbeat[0]
        self.nmt_state = hb.spec.signal(hb.payload_names[0]).choice("operational")  # all nodes'
        # a live load cell's noise: one DBC quantum, alternating
        self.dither_n = self.codecs[0].spec.signal("strut_force").scale
        self._k = 0

    def answer(self, t_sync_ns: int) -> None:
        self._k += 1
        dither = self.dither_n * (self._k % 2)
        for i, c in enumerate(self.codecs):
            data = bytearray(c.encode((float(self.lengths[i]), float(self.velocities[i]),
                                       float(self.forces[i]) + dither), self.counters[i]))
            self.counters[i] = (self.counters[i] + 1) % 15
            if i in self.skip:
                continue
            if i in self.bad_crc:
                data[c.crc_byte] ^= 0xFF
            self.bus.rx.append(can.Message(arbitration_id=c.frame_id, data=bytes(data),
                                           is_extended_id=False,
                                           timestamp=(t_sync_ns + 200_000 + 10_000 * i) / 1e9))
        self.skip.clear()
        self.bad_crc.clear()
        for i, c in enumerate(self.heartbeat):  # every cycle: well inside the consumer timeout
            self.bus.rx.append(can.Message(arbitration_id=c.frame_id,
                                           data=bytes(c.encode((self.nmt_state,))),
                                           is_extended_id=False,
                                           timestamp=(t_sync_ns + 300_000 + 10_000 * i) / 1e9))


OPEN: list = []
"""Every `Harness` built and not yet closed (`close_all`, the conftest's fixture)."""


def close_all() -> None:
    """Shut every open harness's bus (after each test)."""
    while OPEN:
        OPEN.pop().bus.shutdown()


class Harness:
    """One-leg firmware on a fake bus, stepped as tools/harness.py steps it."""

    def __init__(self, overrides=(), outer: str = "off", controller: str = "mpc",
                 enable_at_ns: int = 5 * PERIOD_NS, pose=None, hal_overrides=()) -> None:
        self.params = load_params(None, list(overrides), period_s=PERIOD_NS * 1e-9)
        geom = self.params.geometry
        self.pose = np.array(pose if pose is not None else [0, 0, -geom.neutral_height_m, 0, 0, 0],
                             dtype=float)
        self.bus = FakeBus()
        OPEN.append(self)
        self.leg = FakeLeg(self.bus)
        self.clock = SimClock(0)
        cfg = FirmwareConfig(
            period_ns=PERIOD_NS, actuation_delay_ns=SENSOR_WINDOW_NS + COMPUTE_NS,
            missions=(LegMission(controller, outer, Hold(self.pose)),), use_imu=False,
            enable_at_ns=enable_at_ns)
        hal = load_hal_config(None, list(hal_overrides))
        self.fw = Firmware(self.params, PROTOCOL, hal, {"leg0": self.bus}, self.clock,
                           NullTelemetry(), cfg)
        self.set_pose(self.pose)
        self.leg.forces[:] = self.hanging_forces()
        self.k = 0
        self.follow = False  # True: the drives apply the last FORCE command (a healthy drive)
        self.bias = np.zeros(6)  # ... and the load cells read this much more, N
        self.rpdo = {PROTOCOL.node_message(n, "RPDO").frame_id: PROTOCOL.node_message(n, "RPDO")
                     for n in PROTOCOL.cylinders}

    def set_pose(self, pose) -> None:
        self.leg.lengths[:] = inverse_kinematics(self.params.geometry, np.asarray(pose, float))[0]

    def hanging_forces(self) -> np.ndarray:
        """Strut forces holding the plate's weight at the current pose (w = J_p f, Eq. 10)."""
        from firmware.kinematics import jacobian
        from firmware.rotation import rotation_matrix

        p = self.pose
        J = jacobian(self.params.geometry, p, rotation_matrix(p[3], p[4], p[5]))
        w = np.zeros(6)
        w[2] = self.params.plate.mass_kg * 9.81
        return np.linalg.solve(J, w)

    def tick(self) -> tuple[np.ndarray, np.ndarray]:
        """One control cycle; returns the (modes, forces) the firmware commanded."""
        t = self.k * PERIOD_NS
        self.clock.set(t)
        self.fw.run_phase("sync")
        self.bus.sent.clear()
        self.leg.answer(t)
        self.clock.set(t + SENSOR_WINDOW_NS)
        self.fw.run_phase("compute")
        self.clock.set(t + SENSOR_WINDOW_NS + COMPUTE_NS)
        self.fw.run_phase("write")
        self.fw.end_tick()
        self.k += 1
        modes, forces = np.zeros(6, int), np.zeros(6)
        cmds = [m for m in self.bus.sent if m.arbitration_id in self.rpdo]
        assert len(cmds) == 6
        for i, m in enumerate(sorted(cmds, key=lambda m: m.arbitration_id)):
            mode, f = self.rpdo[m.arbitration_id].decode_payload(m.data)[0]
            modes[i], forces[i] = int(mode), f
        if self.follow and (modes == 1).all():
            self.leg.forces[:] = forces + self.bias
        return modes, forces

    def run_until_active(self, limit: int = 20) -> tuple[np.ndarray, np.ndarray]:
        """Tick until ACTIVE; returns the activation cycle's (modes, forces)."""
        from firmware.modes import Mode

        for _ in range(limit):
            out = self.tick()
            if self.fw.mode is Mode.ACTIVE:
                return out
        raise AssertionError(f"not ACTIVE after {limit} cycles: {self.fw.mode}")
