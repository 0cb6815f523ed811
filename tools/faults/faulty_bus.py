"""One end of a lockstep bus with the fault injector between it and the wire."""

from __future__ import annotations

from collections import deque
from typing import TYPE_CHECKING

import can

if TYPE_CHECKING:
    from tools.faults.inject import FaultInjector


class FaultyBus(can.BusABC):
    """One end ("fw" | "plant") of a lockstep bus: the plant end's `recv` applies the faults on
    the firmware's commands (`FaultInjector.on_tx`) and hands them over as the bus delivers them
    (`FaultInjector.to_plant`: a flood holds frames back); the firmware end's `recv` publishes
    the fault events the sim time has passed and hands over, per poll, the injected frames and
    what the rx faults leave of the frames on the wire (`FaultInjector.injected`, `on_rx`)."""

    def __init__(self, raw: can.BusABC, injector: FaultInjector, name: str, end: str) -> None:
        self.raw = raw
        self._inj = injector
        self.name = name
        self._end = end
        self._out: deque[can.Message] = deque()
        super().__init__(channel=getattr(raw, "channel_info", name))

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.raw.send(msg, timeout)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if self._end == "plant":
            while (msg := self.raw.recv(0)) is not None:
                msg = self._inj.on_tx(self.name, msg)
                if msg is not None:
                    self._out.append(msg)
            return self._inj.to_plant(self.name, self._out)
        if not self._out:
            inj = self._inj
            now = inj.now()
            inj.poll_events(now)
            got: list[can.Message] = inj.injected(self.name, now)
            while (msg := self.raw.recv(0)) is not None:
                inj.on_rx(self.name, msg, got, now)
            self._out.extend(got)
        return self._out.popleft() if self._out else None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.recv(timeout), False

    def shutdown(self) -> None:
        self.raw.shutdown()
        super().shutdown()
