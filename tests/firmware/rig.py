"""A minimal lockstep rig for firmware tests: the real plant and its CAN devices on python-can
virtual buses, the firmware driven phase by phase (the order of DESIGN.md "One control cycle").

Only the firmware's public runtime interface is used (`run_phase`, `end_tick`, ...).
"""

from __future__ import annotations

import itertools

from firmware.app import Firmware, FirmwareConfig, LegMission
from firmware.clock import SimClock
from firmware.params import load_params
from firmware.references import Hold
from firmware.telemetry import NullTelemetry, Telemetry
from hal.bus import open_sim_pair
from hal.codec import load_protocol
from hal.hal_config import load_hal_config
from hal.timeline import BusTimeline
from plant.devices import PlantGateway
from plant.params import load_robot
from plant.robot import make_rig, make_robot
from plant.terrain import load_terrain

PERIOD_NS = 3_000_000
WINDOW_NS = 1_000_000
LATENCY_NS = 500_000
_IDS = itertools.count()


class Rig:
    """`robot=True`: the whole robot on flat ground (left legs track force, right legs hold);
    else the single-leg rig (MPC holding the neutral pose)."""

    def __init__(self, robot: bool = True, telemetry: Telemetry | None = None,
                 enable_at_ns: int = 30_000_000, seed: int = 1, perf=None,
                 overrides: tuple[str, ...] = ()) -> None:
        rp = load_robot()
        self.plant = make_robot(rp, load_terrain("flat"), seed) if robot else make_rig(rp, seed)
        n = self.plant.n_legs
        has_imu = self.plant.sample_imu() is not None
        names = [f"leg{i}" for i in range(n)] + (["body"] if has_imu else [])
        hal = load_hal_config()
        protocol = load_protocol()
        run = f"fwtest-{next(_IDS)}"
        pairs = {b: open_sim_pair(run, b) for b in names}
        self.fw_buses = {b: p[0] for b, p in pairs.items()}
        self.plant_buses = {b: p[1] for b, p in pairs.items()}
        timelines = {b: BusTimeline(hal.bitrate_bps) for b in names}
        self.gateway = PlantGateway(self.plant, self.plant_buses, protocol, hal,
                                    timelines=timelines)
        outer = ("adaptive", "adaptive", "off", "off") if robot else ("off",)
        missions = tuple(LegMission("mpc", o, Hold()) for o in outer[:n])
        cfg = FirmwareConfig(PERIOD_NS, WINDOW_NS + LATENCY_NS, missions, has_imu, enable_at_ns)
        self.clock = SimClock(0, perf=perf)
        self.fw = Firmware(load_params(None, list(overrides)), protocol, hal, self.fw_buses,
                           self.clock, telemetry or NullTelemetry(), cfg, timelines)
        self.tick = 0

    def step(self) -> None:
        t_k = self.tick * PERIOD_NS
        fw, gw = self.fw, self.gateway
        self.clock.set(t_k)
        fw.run_phase("sync")
        gw.service(t_k)
        self.clock.set(t_k + WINDOW_NS)
        fw.run_phase("compute")
        self.clock.set(t_k + WINDOW_NS + LATENCY_NS)
        fw.run_phase("write")
        fw.end_tick()
        gw.service(t_k + WINDOW_NS + LATENCY_NS)
        t_next = t_k + PERIOD_NS
        ev = self.plant.imu_period_ns or PERIOD_NS
        t = self.plant.t_ns
        while t < t_next:
            t = min(t_next, (t // ev + 1) * ev)
            self.plant.advance_to(t)
            if t < t_next:
                gw.service(t)
        self.tick += 1

    def run(self, n: int) -> None:
        for _ in range(n):
            self.step()

    def close(self) -> None:
        for b in (*self.fw_buses.values(), *self.plant_buses.values()):
            b.shutdown()
