"""The lockstep harness: plant + in-process CAN buses + firmware, deterministic.

The firmware and the plant meet only through CAN frames on in-process python-can buses (one
channel per bus name and run, so parallel runs never cross-talk): `lockstep` (hal/lockstep_bus.py)
or python-can's `virtual`, chosen by hal.toml `[bus] interface`; both give the same message
stream. Both ends of a bus stamp their frames through one shared `hal.timeline.BusTimeline`
(`BusNetwork.timelines`), whose `tap_frames` is the recorder's view of the wire: every batch
either side sends, its frames with their bus timestamps (a third bus endpoint would cost one more
copy of every frame).

Between a bus and its ends sits the `bus_wrapper` hook of `BusNetwork.open` (fault injection):

    net = BusNetwork.open(names, bitrate, interface, bus_wrapper=lambda name, end, bus, tl: ...)
    Firmware(..., net.firmware, ..., net.tx_queues); PlantGateway(plant, net.plant, ...)

One tick k (t_k = k·T, integer ns), in this order:

1. clock := t_k; firmware phase "sync": SYNC on every bus. The firmware's sends only enqueue
   (`BusNetwork.tx_queues`, as a send on the MCU is a driver enqueue); after each phase the
   harness puts them on the wire (stamps, delivery, the recorder's tap), outside the phase's time.
2. plant devices service the buses at t_k: each cylinder node samples the true state and answers
   SYNC; frames are stamped in arbitration order with their serialisation time.
3. clock := t_k + sensor window; firmware phase "compute": HAL receive, estimate, control.
4. clock := t_k + sensor window + compute latency; firmware phase "write": commands on the bus;
   the plant devices take them (each applies at its frame's timestamp).
5. the plant integrates to t_{k+1} in fixed substeps, stopping at every device event (command
   frame timestamps take effect at the first substep at or after them; IMU samples at its rate).
6. `on_tick` (the recorder) writes the plant ground truth; frames and firmware telemetry were
   recorded as they happened.

Nothing here reads the wall clock except the progress bar and the real-time-factor figure.
"""

from __future__ import annotations

import itertools
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import can

from firmware.clock import SimClock
from hal.bus import open_sim_pair
from hal.hal_config import load_hal_config
from hal.timeline import BusTimeline, TxQueue
from plant.devices import PlantGateway
from tools.profiles import Profile

_RUN_IDS = itertools.count()


@dataclass
class RunTiming:
    """Wall-clock figures of one run (not part of the deterministic log)."""

    sim_s: float = 0.0
    wall_s: float = 0.0
    ticks: int = 0

    @property
    def real_time_factor(self) -> float:
        return self.sim_s / self.wall_s if self.wall_s > 0 else float("inf")


BusWrapper = Callable[[str, str, can.BusABC, BusTimeline], can.BusABC]
"""`bus_wrapper(bus_name, end, bus, timeline) -> bus`: `end` is "firmware" or "plant"; returns the
object that end will use instead of `bus` (any `can.BusABC`, e.g. a fault-injecting proxy that
forwards `send`/`recv` to `bus`)."""

FIRMWARE_END = "firmware"
PLANT_END = "plant"


@dataclass
class BusNetwork:
    """The run's buses: per bus name one in-process channel, its firmware and plant ends, and the
    `BusTimeline` both ends stamp with (a frame cannot start while another is on the wire).

    `raw` keeps the endpoints as opened (what `shutdown` closes); `firmware` / `plant` are what
    each end is handed, i.e. the endpoints after `bus_wrapper`. `tx_queues` are the firmware's
    transmit queues (`hal.timeline.TxQueue`, what the firmware is given as its timelines): its
    sends are put on the wire by `flush_tx`, which `Lockstep.step` calls after each phase.
    """

    names: tuple[str, ...]
    interface: str
    timelines: dict[str, BusTimeline] = field(default_factory=dict)
    firmware: dict[str, can.BusABC] = field(default_factory=dict)
    plant: dict[str, can.BusABC] = field(default_factory=dict)
    raw: list[can.BusABC] = field(default_factory=list)
    tx_queues: dict[str, TxQueue] = field(default_factory=dict)

    @classmethod
    def open(
        cls,
        names: tuple[str, ...],
        bitrate: int,
        interface: str | None = None,
        bus_wrapper: BusWrapper | None = None,
    ) -> BusNetwork:
        """Open every bus of `names` on `interface` (default: hal.toml `[bus] interface`).

        `bus_wrapper` is the hook for anything that sits between a bus and its ends (fault
        injection): it is called once per (bus, end), firmware end first, with the bus timeline.
        """
        interface = interface or load_hal_config().interface
        run = f"wheelleg-{id(object())}-{next(_RUN_IDS)}"
        net = cls(tuple(names), interface)
        try:
            for name in names:
                tl = net.timelines[name] = BusTimeline(bitrate)
                fw_end, plant_end = open_sim_pair(run, name, interface)
                net.raw += [fw_end, plant_end]
                if bus_wrapper is not None:
                    fw_end = bus_wrapper(name, FIRMWARE_END, fw_end, tl)
                    plant_end = bus_wrapper(name, PLANT_END, plant_end, tl)
                net.firmware[name], net.plant[name] = fw_end, plant_end
                net.tx_queues[name] = TxQueue(net.timelines, name)
        except BaseException:
            net.shutdown()
            raise
        return net

    def flush_tx(self) -> None:
        """Put the firmware's queued frames on the wire (stamped, delivered, tapped)."""
        for q in self.tx_queues.values():
            q.flush()

    def shutdown(self) -> None:
        """Shut down the wrapped ends, then the endpoints as opened (each safe twice)."""
        for bus in (*self.firmware.values(), *self.plant.values(), *self.raw):
            bus.shutdown()


"""The former name (the network was python-can `virtual` only)."""


class Lockstep:
    """Drive firmware and plant tick by tick; see the module docstring for the step order."""

    def __init__(
        self,
        *,
        plant: Any,
        network: BusNetwork,
        gateway: PlantGateway,
        firmware: Any,
        clock: SimClock,
        profile: Profile,
        on_tick: Callable[[int, int], None] | None = None,
    ) -> None:
        self.plant = plant
        self.net = network
        self.gateway = gateway
        self.fw = firmware
        self.clock = clock
        self.profile = profile
        self._on_tick = on_tick
        self.tick = 0
        self.timing = RunTiming()
        event_period = getattr(plant, "imu_period_ns", 0) or profile.period_ns
        self._event_period_ns = event_period
        self._queues = tuple(network.tx_queues.values())

    def _flush_tx(self) -> None:
        for q in self._queues:
            q.flush()

    @property
    def t_ns(self) -> int:
        return self.tick * self.profile.period_ns

    def step(self) -> None:
        """One tick (steps 1-6 of the module docstring)."""
        p = self.profile
        t_k = self.t_ns
        self.clock.set(t_k)
        flush = self._flush_tx
        self.fw.run_phase("sync")
        flush()
        self.gateway.service(t_k)
        self.clock.set(t_k + p.sensor_window_ns)
        self.fw.run_phase("compute")
        flush()
        self.clock.set(t_k + p.sensor_window_ns + p.compute_latency_ns)
        self.fw.run_phase("write")
        flush()
        self.fw.end_tick()
        self.gateway.service(t_k + p.sensor_window_ns + p.compute_latency_ns)
        t_next = t_k + p.period_ns
        t = self.plant.t_ns
        ev = self._event_period_ns
        while t < t_next:
            t = min(t_next, (t // ev + 1) * ev)
            self.plant.advance_to(t)
            if t < t_next:
                self.gateway.service(t)
        self.tick += 1
        if self._on_tick is not None:
            self._on_tick(self.tick, t_next)

    def run(self, n_ticks: int, progress: Callable[[int], None] | None = None) -> RunTiming:
        """Run `n_ticks` ticks; `progress(k)` is called every 100 ticks."""
        wall0 = time.perf_counter()
        for i in range(n_ticks):
            self.step()
            if progress is not None and (i + 1) % 100 == 0:
                progress(100)
        self.timing.wall_s += time.perf_counter() - wall0
        self.timing.ticks += n_ticks
        self.timing.sim_s = self.t_ns * 1e-9
        return self.timing
