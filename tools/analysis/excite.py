"""A lockstep run with a known excitation added to the firmware's strut-force commands.

`LoopExcitation` sits where the fault injector sits: it is the injector object of a
`tools.faults.inject.FaultyBus` on the plant end of every leg bus, so each RPDO frame from the
firmware passes its `on_tx` on the way to the drives. There the force command u is decoded with the
DBC codec, recorded, the excitation d added (only in FORCE mode, from the excitation's start), the
frame re-encoded with its own alive counter, and e = u + d recorded. The excitation of leg l is a
wrench-space multisine mapped to the struts with the leg's Jacobian at its pose when the
excitation starts (paper Eq. 10: d_u = J_p⁻¹ d_w). Nothing in firmware/ or plant/ changes.

`excite_run` assembles the run like `tools.lockstep_runner.run_scenario` (same plan, plant,
buses, firmware, lockstep order), without the MCAP log: it returns the records.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass

import can
import numpy as np

from firmware.app import Firmware
from firmware.clock import SimClock
from firmware.kinematics import jacobian
from firmware.modes import Mode
from hal.codec import Protocol
from plant.devices import PlantGateway
from tools.analysis.loop_margin import DIRECTIONS, MODE_FORCE, Multisine
from tools.assembly import RunPlan
from tools.errors import UsageError
from tools.faults.inject import FaultyBus
from tools.harness import PLANT_END, BusNetwork, Lockstep
from tools.lockstep_runner import make_plant


class NullTelemetry:
    """The firmware's telemetry sink when nothing is logged."""

    def declare(self, topic: str, schema: dict,
                nondeterministic_fields: Sequence[str] = ()) -> None:
        pass

    def publish(self, topic: str, t_ns: int, msg: dict) -> None:
        pass


@dataclass(frozen=True)
class Channel:
    """One excited loop: leg index and wrench direction (index into DIRECTIONS)."""

    leg: int
    direction: int

    @property
    def name(self) -> str:
        return f"leg{self.leg}.{DIRECTIONS[self.direction]}"


class LoopExcitation:
    """The injector object of the plant-end `FaultyBus`es (see module doc)."""

    def __init__(self, protocol: Protocol, n_legs: int, n_ticks: int, period_ns: int,
                 channels: Sequence[Channel], signal: Multisine, start_tick: int) -> None:
        self._rpdo = {}
        for n in protocol.cylinders:
            c = protocol.node_message(n, "RPDO")
            self._rpdo[c.frame_id] = (n.strut, c)
        self.period_ns = period_ns
        self.channels = tuple(channels)
        self.signal = signal
        self.start_tick = start_tick
        self.u = np.full((n_legs, n_ticks, 6), np.nan)
        self.e = np.full((n_legs, n_ticks, 6), np.nan)
        self.J = np.zeros((n_legs, 6, 6))
        self._d = np.zeros((n_legs, n_ticks, 6))

    def arm(self, plate_poses: np.ndarray, geom) -> None:
        """Jacobians at the plates' poses now; the strut-space excitation from them on."""
        n_legs, n_ticks = self.u.shape[:2]
        k = np.arange(n_ticks - self.start_tick)
        for leg in range(n_legs):
            self.J[leg] = jacobian(geom, np.asarray(plate_poses[leg], dtype=float))
        for c, ch in enumerate(self.channels):
            a = np.array([self.signal.value(c, int(i)) for i in k[: self.signal.n_period]])
            a = np.resize(a, len(k))
            col = np.linalg.solve(self.J[ch.leg], np.eye(6)[ch.direction])
            self._d[ch.leg, self.start_tick:] += a[:, None] * col[None, :]

    def on_tx(self, bus: str, msg: can.Message) -> can.Message | None:
        got = self._rpdo.get(msg.arbitration_id) if bus.startswith("leg") else None
        if got is None:
            return msg
        strut, codec = got
        leg = int(bus[3:])
        k = round(msg.timestamp * 1e9) // self.period_ns
        if not 0 <= k < self.u.shape[1]:
            return msg
        (mode, force), _bad = codec.decode_payload(msg.data)
        self.u[leg, k, strut] = force
        if int(mode) == MODE_FORCE and k >= self.start_tick:
            force = force + self._d[leg, k, strut]
            msg.data = bytearray(codec.encode((mode, force), codec.counter(msg.data)))
        self.e[leg, k, strut] = force
        return msg

    @staticmethod
    def to_plant(bus: str, queue: deque) -> can.Message | None:
        """The drives read the commands in wire order (no flood on these buses)."""
        return queue.popleft() if queue else None

    def wrench(self, leg: int, direction: int, start: int) -> tuple[np.ndarray, np.ndarray]:
        """(u_w, e_w): the command and the drives' input in wrench direction `direction`, from
        tick `start` (N or N m)."""
        row = self.J[leg, direction]
        return self.u[leg, start:] @ row, self.e[leg, start:] @ row


@dataclass
class ExciteRecord:
    """What one excited run returns: the excitation (records inside) and ground-truth figures."""

    excitation: LoopExcitation
    plate_lateral_std_mps: list[float]
    body_rate_std_radps: list[float]  # roll, pitch, yaw rate std over the excited window
    final_mode: str
    lateral_peak_hz: float  # dominant frequency of the plates' lateral velocity (all legs)


def excite_run(plan: RunPlan, seed: int, channels: Sequence[Channel], signal: Multisine,
               start_s: float, n_periods: int) -> ExciteRecord:
    """Run `plan` with the excitation from `start_s` for `n_periods` periods (see module doc)."""
    period_ns = plan.profile.period_ns
    start_tick = round(start_s * 1e9) // period_ns
    n_ticks = start_tick + n_periods * signal.n_period
    plant = make_plant(plan, seed)
    names = plan.buses
    exc = LoopExcitation(plan.protocol, plant.n_legs, n_ticks, period_ns, channels, signal,
                         start_tick)

    def wrap(name: str, end: str, bus, _timeline):
        return FaultyBus(bus, exc, name, "plant") if end == PLANT_END and name.startswith("leg") \
            else bus

    net = BusNetwork.open(names, plan.hal.bitrate_bps, plan.hal.interface, bus_wrapper=wrap)
    timelines = net.timelines
    gateway = PlantGateway(plant, net.plant, plan.protocol, plan.hal, timelines=timelines)
    lat, rates = [], []
    setup = plan.setup
    drive_at = [round(setup.drive_start_s * 1e9) if setup.drive_speed_mps else None]

    def on_tick(tick: int, t_ns: int) -> None:
        if drive_at[0] is not None and t_ns >= drive_at[0]:
            plant.set_drive_speed(setup.drive_speed_mps)
            drive_at[0] = None
        if tick > start_tick:
            gt = plant.ground_truth()
            lat.append(np.asarray(gt.plate_twists)[:, 1].copy())
            rates.append(np.asarray(gt.body_twist)[3:].copy())

    try:
        clock = SimClock(0)
        fw = Firmware(plan.params, plan.protocol, plan.hal, net.firmware, clock, NullTelemetry(),
                      plan.firmware_config(), net.tx_queues)
        lock = Lockstep(plant=plant, network=net, gateway=gateway, firmware=fw, clock=clock,
                        profile=plan.profile, on_tick=on_tick)
        lock.run(start_tick)
        if fw.mode is not Mode.ACTIVE:
            raise UsageError(f"excitation start {start_s} s: the firmware is {fw.mode.value}, "
                             f"not ACTIVE (start later than the scenario's enable)")
        exc.arm(np.asarray(plant.ground_truth().plate_poses), plan.params.geometry)
        lock.run(n_ticks - start_tick)
    finally:
        net.shutdown()
    lat_a, rate_a = np.asarray(lat), np.asarray(rates)
    # the world-frame body rates, roll/pitch/yaw about W's axes (the body stays near level)
    spec = np.abs(np.fft.rfft(lat_a - lat_a.mean(axis=0), axis=0)).sum(axis=1)
    peak_hz = float(np.argmax(spec[1:]) + 1) / (len(lat_a) * period_ns * 1e-9)
    return ExciteRecord(exc, [float(s) for s in lat_a.std(axis=0)],
                        [float(s) for s in rate_a.std(axis=0)], fw.mode.value, peak_hz)
