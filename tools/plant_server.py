"""The plant in real time, its CAN buses served over loopback TCP in the socketcand protocol.

`wheelleg plant-serve` runs the simulated plant (the single-leg rig, or the whole robot) as a
separate process and exposes each of its buses (leg0..leg3, body) to other processes through
python-can's stock `socketcand` interface (the server: tools/socketcand_server.py), so that
`wheelleg deploy` (or any python-can program) talks to it exactly as it would talk to a real
socketcand daemon in front of a real bus:

    wheelleg deploy --bus leg0=socketcand:127.0.0.1:PORT      # channel "leg0" on that server

Frame time stamps are plant time (s since start).

Real-time pacing: plant time is the monotonic time since start. Each pass of the loop advances
the plant to the last substep boundary not after now (`advance_to`), lets the `PlantGateway`
act on the frames received (SYNC answered by sampling the plant now, commands applied from their
receive time) and send what is due, then waits on the sockets until the next substep boundary.
A received SYNC therefore is answered within one substep's compute. If the plant computes
slower than real time it falls behind; `lag_max_ms` in the status says by how much, and beyond
`MAX_LAG_NS` the plant's time base slips (`slips`, `slipped_s`): a starved plant runs slower than
real time rather than in bursts. Received frames are stamped with plant time, so a command takes
effect at the plant's next substep whatever the lag. Clients cannot slow the loop beyond one
bounded read each (tools/socketcand_server.py).
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import can

from hal.codec import Protocol
from hal.errors import BusError
from tools.assembly import bus_names
from tools.drive_monitor import DriveMonitor
from tools.socketcand_server import LOOPBACK, SocketcandServer
from tools.status_file import StatusFile, write_json_atomically

MAX_LAG_NS = 20_000_000
"""A plant this far behind real time slips its time base (counted) instead of catching up."""
MAX_CATCHUP_SUBSTEPS = 4
"""Substeps a plant that fell behind real time integrates before it looks at its sockets again."""
STATUS_PERIOD_NS = 100_000_000
"""How often the status file is refreshed (10 Hz)."""


class PlantServer:
    """Plant + its CAN devices (`PlantGateway`) + the socketcand server, on the monotonic clock.

    `make_gateway(buses)` builds the `PlantGateway` on the server's buses (so this module needs
    no plant construction details). `run(duration_ns, should_stop)` serves until either.
    """

    def __init__(
        self,
        plant: Any,
        protocol: Protocol,
        make_gateway: Callable[[Mapping[str, can.BusABC]], Any],
        *,
        host: str = LOOPBACK,
        port: int = 0,
        status_path: Path | None = None,
        status_period_ns: int = STATUS_PERIOD_NS,
        label: str = "rig",
    ) -> None:
        self.plant = plant
        self.label = label
        names = bus_names(plant.n_legs, plant.sample_imu() is not None)
        self._t0 = time.monotonic_ns()
        self.monitor = DriveMonitor(protocol, plant.n_legs)
        self.server = SocketcandServer(names, lambda: self.plant.t_ns, host, port,
                                       self.monitor.on_frame)
        try:
            self.gateway = make_gateway(self.server.buses)
        except Exception:
            self.server.close()
            raise
        self.status_path = status_path
        self._status_file: StatusFile | None = None  # the writer thread, while `run` runs
        self._status_period = status_period_ns
        self.lag_max_ns = 0
        self.slips = 0
        self.slipped_ns = 0
        self.stop_reason = ""

    def now_ns(self) -> int:
        """Plant time: monotonic ns since the server started."""
        return time.monotonic_ns() - self._t0

    def mapping(self) -> dict[str, str]:
        """Bus name → the `--bus` value that reaches it."""
        return {n: f"socketcand:{self.server.address()}" for n in self.server.names}

    def step(self, max_wait_ns: int) -> None:
        """One pass: advance the plant towards now, service the devices, flush, wait for sockets.

        A pass advances at most `MAX_CATCHUP_SUBSTEPS`, so that a plant running behind (the
        machine was busy) still answers a SYNC within about a millisecond, from its state then.
        """
        plant, sub = self.plant, self.plant.substep_ns
        now = self.now_ns()
        lag = now - plant.t_ns
        if lag > MAX_LAG_NS:
            # starved (a busy machine): slip the time base rather than rush the physics through
            # a burst; the protocol never sees it (frames carry plant time)
            self._t0 += lag - sub
            self.slips += 1
            self.slipped_ns += lag - sub
            now = self.now_ns()
        target = min(now - now % sub, plant.t_ns + MAX_CATCHUP_SUBSTEPS * sub)
        if target > plant.t_ns:
            plant.advance_to(target)
        self.lag_max_ns = max(self.lag_max_ns, self.now_ns() - plant.t_ns - sub)
        self.gateway.service(plant.t_ns)
        self.server.flush()
        wait = min(max_wait_ns, plant.t_ns + sub - self.now_ns())
        self.server.poll(max(0, wait) * 1e-9)
        # answer what just arrived (a SYNC) at once, at the plant's current state
        self.gateway.service(plant.t_ns)
        self.server.flush()

    def run(self, duration_ns: int | None, should_stop: Callable[[], str | None]) -> str:
        """Serve until `duration_ns` of plant time or `should_stop()` gives a reason; return it."""
        self._t0 = time.monotonic_ns() - self.plant.t_ns  # plant time starts now
        next_status = 0
        reason = None
        if self.status_path is not None and self._status_file is None:
            self._status_file = StatusFile(self.status_path)
        while reason is None:
            self.step(self._status_period)
            now = self.now_ns()
            if self._status_file is not None and now >= next_status:
                self._status_file.submit(self.status())
                next_status = now + self._status_period
            reason = should_stop()
            if reason is None and duration_ns is not None and self.plant.t_ns >= duration_ns:
                reason = "duration elapsed"
        self.stop_reason = reason
        return reason

    def status(self) -> dict[str, Any]:
        s = self.server
        return {
            "plant": self.label,
            "address": s.address(),
            "t_s": self.plant.t_ns * 1e-9,
            "lag_max_ms": max(0, self.lag_max_ns) * 1e-6,
            "slips": self.slips,
            "slipped_s": self.slipped_ns * 1e-9,
            "connections": s.connections,
            "clients": {n: s.clients_on(n) for n in s.names},
            "frames_from_clients": dict(s.frames_in),
            "frames_to_clients": dict(s.frames_out),
            "protocol_errors": s.protocol_errors,
            "clients_refused": s.refused,
            "clients_dropped": s.dropped,
            "bytes_from_clients": s.bytes_in,
            "drives": self.monitor.as_dict(),
            "stopped": bool(self.stop_reason),
            "stop_reason": self.stop_reason,
        }

    def write_status(self) -> None:
        """Write `status()` to the status file now, after what the writer thread had pending."""
        if self.status_path is None:
            return
        if self._status_file is not None:
            writer, self._status_file = self._status_file, None
            writer.close()
        write_json_atomically(self.status_path, self.status())

    def close(self) -> None:
        if self._status_file is not None:
            with contextlib.suppress(BusError):
                self._status_file.close()
            self._status_file = None
        self.server.close()


def load_kernels(scratch: Any) -> None:
    """Run a scratch plant through a few commanded substeps, so the compiled kernels load (or
    compile, once per installation) before the real-time loop starts, not in its first cycles."""
    for leg in range(scratch.n_legs):
        for strut in range(6):
            scratch.command_strut(leg, strut, 0.0, 1, scratch.substep_ns)
    scratch.advance_to(4 * scratch.substep_ns)
