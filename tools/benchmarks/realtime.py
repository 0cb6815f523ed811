"""`wheelleg bench realtime`: the real-time runner at the 3 ms period, measured on this machine.

Two cases:

- ``deploy_1leg_socketcand``: the deployment path end to end: `wheelleg plant-serve` (the rig, in
  its own process, pinned to CPU 0) and the runner in this process (SCHED_FIFO and pinned to the
  highest CPU where permitted) on python-can's socketcand interface over loopback, running the
  `hold` mission (PI) for 10 000 cycles (30 s; 1 000 with --quick). Reports wake-up lateness
  (jitter) p50/p99/max, overruns per 10 000 cycles and the firmware's compute per cycle.
- ``fake_4legs_compute``: the firmware with four legs (hold, PI) against four buses of
  in-process *fake* cylinder nodes (`StaticPlant` behind the real `PlantGateway` devices on
  python-can virtual buses, answering each SYNC at once from a plate held at neutral), paced by
  the same runner: the firmware's compute per cycle with four legs. The whole-robot plant cannot
  run in real time beside the firmware on a shared 2-core machine (≈1 s of compute per
  simulated second), hence the fake nodes.

"compute" = the firmware's own phases (sync + compute + write + end_tick), not the wait for the
sensor frames. Figures are µs; the median is reported as `median_us` for `wheelleg bench`.
"""

from __future__ import annotations

import subprocess
import sys
from typing import Any

import numpy as np

from hal.codec import load_protocol
from hal.tx import MODE_FORCE

NAME = "realtime"
HELP = "real-time runner at 3 ms: jitter, overruns per 10k cycles, firmware compute (1 and 4 legs)"


class StaticPlant:
    """A plant that never moves: every leg's plate at the neutral pose, struts carrying `force_n`
    until a FORCE command sets their force (a drive that does what it is told), load cells with a
    one-quantum dither (a live cell's noise: the firmware faults a frozen one).

    Just enough of the plant interface (docs/plant.md) for `PlantGateway`'s cylinder devices to
    answer SYNC: fake nodes for benchmarks and runner tests.
    """

    def __init__(self, n_legs: int, lengths_m: np.ndarray, force_n: float = -100.0) -> None:
        self.n_legs = n_legs
        self.t_ns = 0
        self.substep_ns = 250_000
        self.imu_period_ns = 0
        self._lengths = np.asarray(lengths_m, float)
        self._velocities = np.zeros(6)
        self._forces = np.full((n_legs, 6), force_n)
        self._read = np.zeros((n_legs, 6))
        self._dither = np.zeros(n_legs)  # per leg: a shared one would repeat for an even count
        protocol = load_protocol()
        tpdo = protocol.node_message(protocol.cylinders[0], "TPDO").spec
        self._quantum_n = tpdo.signal("strut_force").scale  # the dither: one DBC quantum
        self.modes = np.full((n_legs, 6), -1)

    def sample_struts(self, leg: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        self._dither[leg] = self._quantum_n - self._dither[leg]
        np.add(self._forces[leg], self._dither[leg], out=self._read[leg])
        return self._lengths, self._velocities, self._read[leg]

    def sample_imu(self) -> None:
        return None

    def command_strut(self, leg: int, strut: int, force_n: float, mode: int, t_ns: int) -> None:
        self.modes[leg, strut] = mode
        if mode == MODE_FORCE:
            self._forces[leg, strut] = force_n

    def advance_to(self, t_ns: int) -> None:
        self.t_ns = t_ns


def neutral_lengths() -> np.ndarray:
    """Strut lengths of the firmware's nominal leg at the neutral pose (m)."""
    from firmware.kinematics import inverse_kinematics
    from firmware.params import load_params
    from firmware.references import NEUTRAL_POSE

    lengths, _ = inverse_kinematics(load_params().geometry, np.array(NEUTRAL_POSE))
    return lengths


class FakeNodes:
    """`StaticPlant` + `PlantGateway` on python-can virtual buses: (firmware side raw buses, nodes).

    Call `service(now_ns)` right after the firmware's SYNC (the runner's `on_sync` hook).
    """

    def __init__(self, n_legs: int) -> None:
        import itertools

        from hal.bus import open_bus
        from hal.codec import load_protocol
        from hal.hal_config import load_hal_config
        from plant.devices import PlantGateway

        run = f"fake-nodes-{id(self)}-{next(itertools.count())}"
        self.names = tuple(f"leg{i}" for i in range(n_legs))
        self.firmware_side = {n: open_bus(n, "virtual", f"{run}:{n}") for n in self.names}
        self.node_side = {n: open_bus(n, "virtual", f"{run}:{n}") for n in self.names}
        self.plant = StaticPlant(n_legs, neutral_lengths())
        self.gateway = PlantGateway(self.plant, self.node_side, load_protocol(),
                                    load_hal_config(None, []))

    def service(self, now_ns: int) -> None:
        self.gateway.service(now_ns)  # the SYNC burst: TPDOs
        self.gateway.service(now_ns)  # a quiet bus: the heartbeats due (they wait for a quiet bus)

    def shutdown(self) -> None:
        wrappers = getattr(self, "wrappers", {})
        for b in (*wrappers.values(), *self.firmware_side.values(), *self.node_side.values()):
            b.shutdown()


def run_fake(n_legs: int, cycles: int, *, controller: str = "pi", rt: bool = True
             ) -> dict[str, Any]:
    """The runner + the real firmware (hold) on `n_legs` fake-node buses for `cycles` cycles."""
    from dataclasses import replace

    from firmware.app import Firmware
    from firmware.clock import MonotonicClock
    from tools.assembly import plan_run
    from tools.realtime_bus import RtBus, expected_tpdo_ids
    from tools.realtime_log import DeferredLog
    from tools.realtime_runner import RealtimeRunner, RtOptions
    from tools.realtime_sched import RtScheduling, default_cpu

    plan = plan_run("hold", controller, verb="bench")
    mission = plan.setup.missions[0]
    setup = replace(plan.setup, missions=(mission,) * n_legs)  # the hold mission on every leg
    plan = replace(plan, setup=setup)
    profile = plan.profile
    nodes = FakeNodes(n_legs)
    clock = MonotonicClock()
    log = DeferredLog(None, 0)
    buses = {n: RtBus(n, b, clock) for n, b in nodes.firmware_side.items()}
    try:
        fw = Firmware(plan.params, plan.protocol, plan.hal, buses, clock, log,
                                        plan.firmware_config())
        for name, ids in expected_tpdo_ids(plan.protocol, fw.expected_nodes).items():
            buses[name].expected = frozenset(ids)
        opts = RtOptions(period_ns=profile.period_ns, sensor_window_ns=profile.sensor_window_ns,
                         duration_ns=clock.now_ns() + cycles * profile.period_ns)
        runner = RealtimeRunner(fw, buses, clock, log, opts, on_sync=nodes.service,
                                say=lambda line: None)
        with RtScheduling(50 if rt else None, default_cpu() if rt else None) as sched:
            outcome = runner.run()
        fig = outcome.figures
        fig["scheduling"] = sched.notes
        fig["outcome"] = outcome.reason
        fig["safe_state_confirmed"] = outcome.safe_confirmed
        return fig
    finally:
        for b in buses.values():
            b.shutdown()
        nodes.shutdown()


def run_socketcand(cycles: int) -> dict[str, Any]:
    """plant-serve (rig) in a subprocess + `wheelleg deploy --scenario hold` for `cycles` cycles."""
    import json
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as tmp:
        serve = subprocess.Popen(
            [sys.executable, "-m", "tools.cli", "plant-serve", "--port", "0", "--cpu", "0",
             "--priority", "40"],
            stdout=subprocess.PIPE, text=True,
        )
        try:
            spec = _ready_spec(serve)
            out = Path(tmp) / "bench.mcap"
            res = subprocess.run(
                [sys.executable, "-m", "tools.cli", "deploy", "--scenario", "hold", "--controller",
                 "pi", "--bus", f"leg0={spec}", "--duration", repr(cycles * 0.003 + 0.1),
                 "--out", str(out), "--json"],
                capture_output=True, text=True, timeout=cycles * 0.003 + 60,
            )
        finally:
            serve.terminate()
            serve.wait(timeout=10)
        lines = res.stdout.strip().splitlines()
        if res.returncode != 0 or not lines:
            return {"error": (res.stderr.strip().splitlines() or ["no output"])[-1]}
        return json.loads(lines[-1])


def _ready_spec(proc: subprocess.Popen) -> str:
    for line in proc.stdout:
        if line.strip().startswith("leg0"):
            return line.split("--bus leg0=", 1)[1].strip()
    raise RuntimeError("plant-serve did not start")


def _case(fig: dict[str, Any]) -> dict[str, Any]:
    if "error" in fig:
        return fig
    return {
        "median_us": fig["lateness_p50_us"],
        "p99_us": fig["lateness_p99_us"],
        "lateness_max_us": fig["lateness_max_us"],
        "overruns_per_10k": fig["overruns_per_10k_cycles"],
        "skipped": fig["skipped_cycles"],
        "compute_p50_us": fig["compute_p50_us"],
        "compute_p99_us": fig["compute_p99_us"],
        "cycles": fig["cycles"],
        "n": fig["cycles"],
    }


def run(quick: bool = False) -> dict[str, Any]:
    cycles = 1_000 if quick else 10_000
    one = _case(run_socketcand(cycles))
    four = _case(run_fake(4, cycles))
    one_fake = _case(run_fake(1, cycles))
    return {
        "deploy_1leg_socketcand (lateness)": one,
        "fake_1leg (lateness)": one_fake,
        "fake_4legs (lateness)": four,
    }
