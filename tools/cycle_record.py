"""The real-time run's cycle record: every clock reading the firmware made, cycle by cycle.

A deployed firmware's inputs are the frames it received (tools/realtime_bus.py logs each one with
the clock reading that stamped it) and its clock: every phase passes one `now_ns()` reading to its
tasks (firmware/executive.py), a mode transition takes another. Those readings are in no frame,
so without them a replay could only guess the times the firmware decided at (freshness, the
mission's enable time, time in a mode, tick 0 of the controller's reference).

`RecordingClock` wraps the clock handed to the firmware and keeps each `now_ns()` reading;
`CycleRecorder` wraps the firmware's runtime interface and, at each `end_tick`, publishes on
`/rt/cycle` the readings since the previous one, in order, with what the runner did to the
firmware between two cycles (deadlines skipped, a safe stop asked for). Published through the
same `DeferredLog` as the frames, a record also marks in file order where one cycle's frames end.
`wheelleg replay` (tools/replay.py) plays a deploy log back from these records exactly.
"""

from __future__ import annotations

import time
from typing import Any

from firmware.telemetry import array_of, integer, obj, string
from tools.realtime_log import DeferredLog

CYCLE_TOPIC = "/rt/cycle"


def cycle_schema() -> dict:
    return obj(
        "one real-time cycle as the firmware saw it (wall-clock readings: nondeterministic)",
        tick=integer("cycle number from 0 (the firmware's tick)"),
        clock_ns=array_of(integer(), description=(
            "ns, firmware clock: every now_ns() reading since the previous record, in order")),
        skipped=integer("deadlines the runner skipped just before this cycle (skip_ticks)"),
        stop=string("safe stop asked for just before this cycle ('' none)"),
    )


class RecordingClock:
    """A clock that keeps every `now_ns()` reading it hands out (in `readings`)."""

    __slots__ = ("_clock", "readings")

    def __init__(self, clock: Any) -> None:
        self._clock = clock
        self.readings: list[int] = []

    def now_ns(self) -> int:
        t = self._clock.now_ns()
        self.readings.append(t)
        return t

    def perf_ns(self) -> int:
        return self._clock.perf_ns()


class CycleRecorder:
    """The firmware's runtime interface, forwarded; one `/rt/cycle` record per `end_tick`."""

    def __init__(self, firmware: Any, clock: RecordingClock, log: DeferredLog) -> None:
        self._fw = firmware
        self._clock = clock
        self._log = log
        self._skipped = 0
        self._stop = ""
        self._tick = 0
        log.declare(CYCLE_TOPIC, cycle_schema(), ("*",))

    def run_phase(self, phase: str) -> None:
        self._fw.run_phase(phase)

    def end_tick(self) -> None:
        self._fw.end_tick()
        readings = self._clock.readings
        self._log.publish(CYCLE_TOPIC, readings[-1], {
            "tick": self._tick, "clock_ns": readings[:], "skipped": self._skipped,
            "stop": self._stop})
        readings.clear()
        self._tick += 1
        self._skipped = 0
        self._stop = ""

    def request_safe_stop(self, reason: str) -> None:
        if not self._stop:
            self._stop = reason
        self._fw.request_safe_stop(reason)

    def skip_ticks(self, n: int) -> None:
        self._skipped += n
        self._fw.skip_ticks(n)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._fw, name)  # mode, safe_state_reached, on_transition, ...


class ReplayClock:
    """The firmware clock of a replay: hands out one cycle's recorded readings in order (`load`);
    past the last one it repeats it (a replayed firmware that reads more has diverged already)."""

    __slots__ = ("_i", "_last", "_readings")

    def __init__(self) -> None:
        self._readings: list[int] = []
        self._i = 0
        self._last = 0

    def load(self, readings: list[int]) -> None:
        self._readings = readings
        self._i = 0

    def now_ns(self) -> int:
        if self._i < len(self._readings):
            self._last = self._readings[self._i]
            self._i += 1
        return self._last

    def perf_ns(self) -> int:
        return time.perf_counter_ns()
