"""A python-can bus as the real-time firmware sees it: frames stamped on receipt, sends checked.

Received frames are stamped with the firmware clock when the runner reads them off the interface
(host receive time; the interface's own stamps are in its own clock, see hal/bus.py) and handed
to the firmware's HAL by `recv`. `send` never raises into the firmware: a failed send is counted
and reported by the runner (the executive would disable a task that raised, and the safe-state
commands could then never be sent).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Mapping, Sequence

import can

from firmware.clock import MonotonicClock
from hal.codec import Protocol

CAN_ERR_BUSOFF = 0x40
"""SocketCAN error class bit for bus-off in an error frame's identifier."""

FrameSink = Callable[[str, int, int, bytes, str], None]


class RtBus(can.BusABC):
    """One bus of the real-time run.

    `expected_ids`: identifiers that must arrive after every SYNC (the TPDOs of a leg bus's
    nodes). `log(bus, t_ns, id, data, direction)` is told of every frame (firmware clock, ns).
    """

    def __init__(
        self,
        name: str,
        raw: can.BusABC,
        clock: MonotonicClock,
        expected_ids: Sequence[int] = (),
        log: FrameSink | None = None,
    ) -> None:
        self.name = name
        self.raw = raw
        self._clock = clock
        self.expected = frozenset(expected_ids)
        self._log = log
        self._queue: deque[can.Message] = deque()
        self._seen: set[int] = set()
        self.errors = 0
        self.cycle_errors = 0
        self.cycle_tx = 0  # frames sent without error in this cycle
        self.cycle_ok = False  # the last cycle sent every expected command without error
        self.error_cycles = 0  # consecutive cycles with an error
        self.first_error: str | None = None
        self.error_frames = 0
        self.bus_off = False
        self.late_frames = 0
        self.rx = 0
        self.tx = 0
        super().__init__(channel=name)

    @property
    def all_in(self) -> bool:
        return len(self._seen) == len(self.expected)

    def _error(self, op: str, e: Exception) -> None:
        self.errors += 1
        self.cycle_errors += 1
        if self.first_error is None:
            text = str(e).splitlines()[0] if str(e) else type(e).__name__
            self.first_error = f"{op} failed: {text}"

    def pump(self, timeout_s: float = 0.0) -> int:
        """Read what the interface has (waiting up to `timeout_s` for the first frame)."""
        raw, clock, n = self.raw, self._clock, 0
        try:
            msg = raw.recv(timeout_s)
            while msg is not None:
                t = clock.now_ns()
                msg.timestamp = t / 1e9
                fid = msg.arbitration_id
                if msg.is_error_frame:
                    self.error_frames += 1
                    if fid & CAN_ERR_BUSOFF:
                        self.bus_off = True
                elif fid in self.expected and not msg.is_extended_id:
                    self._seen.add(fid)
                self._queue.append(msg)
                if self._log is not None:
                    self._log(self.name, t, fid, bytes(msg.data), "rx")
                n += 1
                msg = raw.recv(0)
        except (can.CanError, OSError) as e:
            self._error("receive", e)
        self.rx += n
        return n

    def begin_cycle(self) -> None:
        """Before SYNC: take in the frames that missed the last window, forget what was seen."""
        self._seen.clear()
        self.pump(0.0)
        self.late_frames += len(self._seen)
        self._seen.clear()
        self.cycle_tx = 0

    def end_cycle(self) -> None:
        self.cycle_ok = self.cycle_errors == 0 and self.cycle_tx >= len(self.expected)
        self.error_cycles = self.error_cycles + 1 if self.cycle_errors else 0
        self.cycle_errors = 0

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """The next frame already read by `pump` (never blocks: the runner does the waiting)."""
        return self._queue.popleft() if self._queue else None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.recv(), False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        try:
            self.raw.send(msg)
        except (can.CanError, OSError) as e:
            self._error("send", e)
            return
        self.tx += 1
        self.cycle_tx += 1
        if self._log is not None:
            self._log(self.name, self._clock.now_ns(), msg.arbitration_id, bytes(msg.data), "tx")

    def shutdown(self) -> None:
        super().shutdown()
        self.raw.shutdown()

    def figures(self) -> dict:
        return {"rx": self.rx, "tx": self.tx, "errors": self.errors,
                "first_error": self.first_error, "error_frames": self.error_frames,
                "bus_off": self.bus_off, "late_frames": self.late_frames}


def expected_tpdo_ids(
    protocol: Protocol, nodes: Mapping[str, Sequence[int]]
) -> dict[str, list[int]]:
    """Bus name -> the TPDO ids its cylinder nodes send after each SYNC (from the DBC).

    `nodes` is the firmware's `expected_nodes`; a bus without cylinder nodes (the body bus, whose
    IMU sends at its own rate) is waited for by no one.
    """
    by_id = {n.node_id: protocol.node_message(n, "TPDO").frame_id for n in protocol.cylinders}
    return {bus: [by_id[i] for i in ids if i in by_id] for bus, ids in nodes.items()}
