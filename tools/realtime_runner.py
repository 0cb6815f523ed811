"""The real-time runtime: the firmware's executive paced on the monotonic clock, on real CAN buses.

The firmware (firmware/app.py) is the same object as in lockstep, seen through its runtime
interface only (firmware/app.py); its clock is a `firmware.clock.MonotonicClock` and its buses
are `RtBus` wrappers (tools/realtime_bus.py) around python-can buses.

One cycle k (deadline due_k on the firmware clock, due_{k+1} = due_k + T):

1. sleep until due_k (`MonotonicClock.sleep_until`: OS sleep, then spin the last 0.2 ms); the
   lateness wake - due_k is the cycle's *jitter* sample;
2. drain what arrived since the last cycle (frames that missed their window: `late_frames`), then
   phase "sync" (SYNC on every bus);
3. wait for the sensor frames: until every leg bus has all its TPDOs of this cycle, or the sensor
   window (profile `sensor_window_us`) has elapsed since due_k (counted in `window_timeouts`);
4. phases "compute" and "write" at once, then `end_tick()`;
5. supervision: mode transitions (told by the firmware, printed), bus errors, the stop sequence;
6. slack work, only if the next deadline is far enough away: write the buffered log records to
   the MCAP file (`log_slack_ns`), a young-generation garbage collection (`gc_slack_ns`).

Overrun policy: a cycle that ends after its deadline due_{k+1} is an *overrun* (counted). If
due_{k+1} has already passed, the runner skips to the first future deadline and counts the
deadlines skipped (`skipped`); it never runs two cycles back to back to catch up.

Stop sequence (SIGINT, SIGTERM, the mission's duration, a bus error, or a firmware FAULT such as
a node timeout): the firmware is asked for its safe stop (`request_safe_stop`; FAULT goes to SAFE
by itself), and cycles continue until the firmware reports its safe state reached and every leg
bus sent all its commands without error for `safe_cycles` consecutive cycles, or `4 *
safe_cycles` cycles have passed (safe state *not* confirmed).

Garbage collection: everything allocated at start-up is frozen (`gc.freeze()`), automatic
collection is off for the run, and generation 0 is collected only in slack.
"""

from __future__ import annotations

import gc
import signal
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from firmware.clock import DEFAULT_SPIN_NS, MonotonicClock
from firmware.modes import Mode
from firmware.telemetry import BufferedTelemetry
from tools.realtime_bus import RtBus
from tools.realtime_log import JITTER_TOPIC, DeferredLog, jitter_schema

SENSOR_POLL_NS = 100_000
"""Longest single wait on a bus for the sensor frames: the others are looked at this often."""
GC_YOUNG_THRESHOLD = 700
"""Young-generation objects beyond which slack runs a collection (CPython's default threshold)."""
STOP_TIMEOUT_FACTOR = 4
"""The stop sequence gives up confirming after this many times `safe_cycles` cycles."""


@dataclass
class RtOptions:
    """Timing of the real-time run (ns unless noted)."""

    period_ns: int
    sensor_window_ns: int
    duration_ns: int | None = None  # mission end on the firmware clock; None = until stopped
    safe_cycles: int = 5
    bus_error_cycles: int = 3
    jitter_every: int = 333
    log_slack_ns: int = 700_000
    gc_slack_ns: int = 1_000_000
    spin_ns: int = DEFAULT_SPIN_NS
    ring: int = 1 << 16  # cycles kept for the percentiles (the last ~3 min at 3 ms)


@dataclass
class RtOutcome:
    """How a real-time run ended, and its timing figures."""

    kind: str  # complete | signal | fault | bus_error
    reason: str
    exit_status: int
    cycles: int
    safe_confirmed: bool
    figures: dict[str, Any] = field(default_factory=dict)


def _pct(a: np.ndarray, q: float) -> int:
    return int(np.percentile(a, q)) if a.size else 0


class RealtimeRunner:
    """Paces `firmware` (its runtime interface) on `clock` over `buses` (name -> `RtBus`).

    `on_sync(now_ns)` (optional) is called right after the sync phase: the benchmark's in-process
    fake nodes answer there. `say(line)` prints a status line (between cycles, in slack).
    """

    def __init__(
        self,
        firmware: Any,
        buses: Mapping[str, RtBus],
        clock: MonotonicClock,
        log: DeferredLog,
        opts: RtOptions,
        *,
        on_sync: Callable[[int], None] | None = None,
        say: Callable[[str], None] = print,
        telemetry: BufferedTelemetry | None = None,
    ) -> None:
        self.fw = firmware
        self._held = telemetry  # the firmware's telemetry held through its cycle: drained in slack
        self.buses = dict(buses)
        self.legs = [b for b in self.buses.values() if b.expected]
        self.clock = clock
        self.log = log
        self.opts = opts
        self._on_sync = on_sync
        self._say = say
        self._lines: list[str] = []
        self._transitions: list[Any] = []
        firmware.on_transition(self._transitions.append)
        self._signal: int | None = None
        n = opts.ring
        self.lateness = np.zeros(n, dtype=np.int64)
        self.compute = np.zeros(n, dtype=np.int64)
        self.cycles = self.overruns = self.skipped = 0
        self.window_timeouts = self.gc_collections = self.lateness_max = 0
        self.fault_reason: str | None = None
        self._stop: tuple[str, str] | None = None
        if log.recorder is not None:
            log.declare(JITTER_TOPIC, jitter_schema(), ("*",))

    # -- stop requests ------------------------------------------------------------------------
    def on_signal(self, signum: int, frame: object = None) -> None:
        """Signal handler: only records the signal; the cycle loop acts on it."""
        if self._signal is None:
            self._signal = signum

    def _stop_request(self, due: int) -> tuple[str, str] | None:
        if self._signal is not None:
            return "signal", f"{signal.Signals(self._signal).name} received"
        d = self.opts.duration_ns
        if d is not None and due >= d:
            return "complete", f"mission complete ({d / 1e9:g} s)"
        return None

    def _begin_stop(self, stop: tuple[str, str]) -> None:
        if self._stop is not None:
            return
        self._stop = stop
        self._lines.append(f"deploy: stopping: {stop[1]}")
        self.fw.request_safe_stop(stop[1])

    # -- the loop -----------------------------------------------------------------------------
    def run(self) -> RtOutcome:
        clock, o = self.clock, self.opts
        confirmed = stop_cycles = 0
        give_up = STOP_TIMEOUT_FACTOR * o.safe_cycles
        # first calls cost milliseconds (numpy's percentile imports on first use: 7.6 ms here):
        # make them before the first deadline, not in a cycle's slack
        _pct(self.lateness[:2], 50)
        gc.collect()
        gc.freeze()
        gc_was = gc.isenabled()
        gc.disable()
        handlers = {s: signal.signal(s, self.on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        due = clock.now_ns() + o.period_ns
        try:
            while True:
                self._cycle(due)
                if self._stop is not None:
                    stop_cycles += 1
                    confirmed = confirmed + 1 if self._safe_now() else 0
                    if confirmed >= o.safe_cycles or stop_cycles >= give_up:
                        break
                due = self._next_deadline(due)
                self._slack(due)
        finally:
            for s, h in handlers.items():
                signal.signal(s, h)
            if gc_was:
                gc.enable()
            gc.unfreeze()
            if self._held is not None:
                self._held.drain()
            self._flush_lines()
        return self._outcome(confirmed >= o.safe_cycles)

    def _cycle(self, due: int) -> None:
        """One cycle at deadline `due`: wake, sync, wait for the sensors, compute, write."""
        fw, clock, o, ring = self.fw, self.clock, self.opts, self.opts.ring
        perf = clock.perf_ns
        wake = clock.sleep_until(due, o.spin_ns)
        k = self.cycles
        late = wake - due
        self.lateness[k % ring] = late
        self.lateness_max = max(self.lateness_max, late)
        if self._stop is None:
            stop = self._stop_request(due)
            if stop is not None:
                self._begin_stop(stop)
        for b in self.buses.values():
            b.begin_cycle()
        b0 = perf()
        fw.run_phase("sync")
        b1 = perf()
        if self._on_sync is not None:
            self._on_sync(clock.now_ns())
        self._wait_sensors(due + o.sensor_window_ns)
        c0 = perf()
        fw.run_phase("compute")
        fw.run_phase("write")
        fw.end_tick()
        c1 = perf()
        self.compute[k % ring] = (b1 - b0) + (c1 - c0)
        self.cycles = k + 1
        self._supervise()

    def _safe_now(self) -> bool:
        """The firmware's safe state reached and every leg bus sent its commands without error."""
        return self.fw.safe_state_reached and all(b.cycle_ok for b in self.legs)

    def _next_deadline(self, due: int) -> int:
        """due + T, or the first future deadline after an overrun (the skipped ones counted)."""
        T = self.opts.period_ns
        end, nxt = self.clock.now_ns(), due + T
        if end > nxt:
            self.overruns += 1
            n_skip = (end - nxt) // T + 1
            self.skipped += n_skip
            nxt += n_skip * T
            self.fw.skip_ticks(n_skip)  # keep the executive's tick grid on the real deadlines
        return nxt

    def _wait_sensors(self, until_ns: int) -> None:
        clock, buses = self.clock, self.buses.values()
        while True:
            for b in buses:
                b.pump(0.0)
            missing = next((b for b in self.legs if not b.all_in), None)
            if missing is None:
                return
            now = clock.now_ns()
            if now >= until_ns:
                self.window_timeouts += 1
                return
            missing.pump(min(SENSOR_POLL_NS, until_ns - now) * 1e-9)

    def _supervise(self) -> None:
        for t in self._transitions:
            prev = t.previous.value if t.previous is not None else None
            self._lines.append(
                f"deploy: mode {prev} -> {t.mode.value} ({t.reason}) at {t.t_ns / 1e9:.3f} s")
            if t.mode is Mode.FAULT and self.fault_reason is None:
                self.fault_reason = t.reason
                self._begin_stop(("fault", t.reason))
        self._transitions.clear()
        for b in self.buses.values():
            b.end_cycle()
            if b.bus_off or b.error_cycles >= self.opts.bus_error_cycles:
                what = "bus-off" if b.bus_off else f"bus error ({b.first_error})"
                self._begin_stop(("bus_error", f"{what} on {b.name}"))

    def _slack(self, due: int) -> None:
        clock, o = self.clock, self.opts
        if self._held is not None:
            self._held.drain()  # the last cycle's messages, before the next cycle reuses them
        if self.cycles % o.jitter_every == 0:
            self._publish_jitter()
        log = self.log
        while log.pending and due - clock.now_ns() > o.log_slack_ns:
            log.drain(64)
        if due - clock.now_ns() > o.gc_slack_ns and gc.get_count()[0] > GC_YOUNG_THRESHOLD:
            gc.collect(0)
            self.gc_collections += 1
        if self._lines and due - clock.now_ns() > o.log_slack_ns:
            self._flush_lines()

    def _flush_lines(self) -> None:
        for line in self._lines:
            self._say(line)
        self._lines.clear()

    def _window(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        ring, k = self.opts.ring, self.cycles
        n = min(n, k, ring)
        idx = np.arange(k - n, k) % ring
        return self.lateness[idx], self.compute[idx]

    def _publish_jitter(self) -> None:
        if self.log.recorder is None:
            return
        lat, comp = self._window(self.opts.jitter_every)
        self.log.publish(JITTER_TOPIC, self.clock.now_ns(), {
            "cycles": self.cycles, "window": int(lat.size),
            "lateness_p50_ns": _pct(lat, 50), "lateness_p99_ns": _pct(lat, 99),
            "lateness_max_ns": int(lat.max()) if lat.size else 0,
            "compute_p50_ns": _pct(comp, 50), "compute_p99_ns": _pct(comp, 99),
            "overruns": self.overruns, "skipped": self.skipped,
            "window_timeouts": self.window_timeouts,
            "late_frames": [{"bus": b.name, "count": b.late_frames}
                            for b in self.buses.values()],
            "gc_collections": self.gc_collections, "mode": self.fw.mode.value,
        })

    def figures(self) -> dict[str, Any]:
        """Timing and bus figures of the run so far (JSON-ready)."""
        lat, comp = self._window(self.opts.ring)
        per10k = 1e4 * self.overruns / self.cycles if self.cycles else 0.0
        return {
            "cycles": self.cycles,
            "period_us": self.opts.period_ns / 1e3,
            "lateness_p50_us": _pct(lat, 50) / 1e3,
            "lateness_p99_us": _pct(lat, 99) / 1e3,
            "lateness_max_us": self.lateness_max / 1e3,
            "compute_p50_us": _pct(comp, 50) / 1e3,
            "compute_p99_us": _pct(comp, 99) / 1e3,
            "overruns": self.overruns,
            "overruns_per_10k_cycles": per10k,
            "skipped_cycles": self.skipped,
            "window_timeouts": self.window_timeouts,
            "gc_collections": self.gc_collections,
            "buses": {b.name: b.figures() for b in self.buses.values()},
        }

    def _outcome(self, confirmed: bool) -> RtOutcome:
        stop = self._stop
        kind, reason = stop if stop is not None else ("fault", "loop ended without a stop reason")
        if self.fault_reason is not None and kind != "fault":
            reason = f"{reason}; firmware FAULT: {self.fault_reason}"
            kind = "fault"
        if not confirmed:
            status = 1
        elif kind == "complete":
            status = 0
        elif kind == "signal":
            status = 128 + (self._signal or 0)
        else:
            status = 1
        fig = self.figures()
        fig["final_mode"] = self.fw.mode.value
        return RtOutcome(kind, reason, status, self.cycles, confirmed, fig)
