"""The real-time runner: the firmware's executive paced on the monotonic clock, on real CAN buses.

The firmware (firmware/app.py) is the same object as in lockstep; only its clock differs (a
`firmware.clock.MonotonicClock`) and its buses are `RtBus` wrappers around python-can buses.

One cycle k (deadline due_k on the firmware clock, due_{k+1} = due_k + T):

1. sleep until due_k (`MonotonicClock.sleep_until`: OS sleep, then spin the last 0.2 ms); the
   lateness wake - due_k is the cycle's *jitter* sample;
2. drain what arrived since the last cycle (frames that missed their window: `late_frames`), then
   phase "sync" (SYNC on every bus);
3. wait for the sensor frames: until every leg bus has all six TPDOs of this cycle, or the sensor
   window (profile `sensor_window_us`) has elapsed since due_k (counted in `window_timeouts`);
4. phases "compute" and "write" at once, then `end_tick()`;
5. supervision by the runner: mode transitions (printed), bus errors, the stop sequence;
6. slack work, only if the next deadline is far enough away: write the buffered log records to
   the MCAP file (`log_slack_ns`), a young-generation garbage collection (`gc_slack_ns`).

Received frames are stamped with the firmware clock when the runner reads them off the
interface (host receive time; the interface's own stamps are in its own clock, see hal/bus.py),
and handed to the firmware's HAL by `RtBus.recv`. `RtBus.send` never raises into the firmware: a
failed send is counted and reported here (the executive would disable a task that raised, and the
safe-state commands could then never be sent).

Overrun policy: a cycle that ends after its deadline due_{k+1} is an *overrun* (counted). If
due_{k+1} has already passed, the runner skips to the first future deadline and counts the
deadlines skipped (`skipped`); it never runs two cycles back to back to catch up.

Stop sequence (SIGINT, SIGTERM, the mission's duration, a bus error, or a firmware FAULT such as
a node timeout): the firmware is asked to stop (`Firmware.request_stop`; FAULT goes to SAFE by
itself), and cycles continue, commanding BRAKE, until every leg bus has had `safe_cycles`
consecutive cycles in which all six RPDOs were sent without error with drive mode BRAKE (decoded
back from the frames sent), or `4 * safe_cycles` cycles have passed (safe state *not* confirmed).

Garbage collection: everything allocated at start-up is frozen (`gc.freeze()`), automatic
collection is off for the run, and generation 0 is collected only in slack.
"""

from __future__ import annotations

import contextlib
import gc
import os
import signal
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import can
import numpy as np

from firmware.clock import DEFAULT_SPIN_NS, MonotonicClock
from firmware.telemetry import integer, obj, string
from hal.codec import Protocol
from hal.errors import WheellegError
from tools.recorder import Recorder, encode_message

JITTER_TOPIC = "/rt/jitter"
SUMMARY_TOPIC = "/run/summary"
CAN_ERR_BUSOFF = 0x40
"""SocketCAN error class bit for bus-off in an error frame's identifier."""


class RealtimeError(WheellegError, RuntimeError):
    """The real-time run cannot proceed as configured."""


# -- buses -----------------------------------------------------------------------------------
class RtBus(can.BusABC):
    """A real python-can bus as the firmware sees it: frames stamped on receipt, sends checked.

    `expected_ids`: identifiers that must arrive after every SYNC (the six TPDOs of a leg bus).
    `rpdo`: frame id -> codec of the commands whose drive mode the stop sequence confirms.
    `log(bus, t_ns, id, data, direction)` is told of every frame (firmware clock, ns).
    """

    def __init__(
        self,
        name: str,
        raw: can.BusABC,
        clock: MonotonicClock,
        expected_ids: Sequence[int] = (),
        rpdo: Mapping[int, Any] | None = None,
        log: Callable[[str, int, int, bytes, str], None] | None = None,
    ) -> None:
        self.name = name
        self.raw = raw
        self._clock = clock
        self._expected = frozenset(expected_ids)
        self._rpdo = dict(rpdo or {})
        self._log = log
        self._queue: deque[can.Message] = deque()
        self._seen: set[int] = set()
        self.confirming = False
        self.brake_ok = 0  # RPDOs sent this cycle with drive mode BRAKE (while confirming)
        self.errors = 0
        self.cycle_errors = 0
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
        return len(self._seen) == len(self._expected)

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
                elif fid in self._expected and not msg.is_extended_id:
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
        self.brake_ok = 0

    def end_cycle(self) -> None:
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
        if self._log is not None:
            self._log(self.name, self._clock.now_ns(), msg.arbitration_id, bytes(msg.data), "tx")
        if self.confirming:
            codec = self._rpdo.get(msg.arbitration_id)
            if codec is not None and codec.crc_ok(msg.data):
                (mode, _), _bad = codec.decode_payload(msg.data)
                if int(mode) == 0:
                    self.brake_ok += 1

    def shutdown(self) -> None:
        super().shutdown()
        self.raw.shutdown()


def leg_bus_ids(protocol: Protocol) -> tuple[list[int], dict[int, Any]]:
    """(the six TPDO ids expected after SYNC, RPDO id -> codec) of a leg bus, from the DBC."""
    tpdo = [protocol.node_message(n, "TPDO").frame_id for n in protocol.cylinders]
    rpdo = {protocol.node_message(n, "RPDO").frame_id: protocol.node_message(n, "RPDO")
            for n in protocol.cylinders}
    return tpdo, rpdo


# -- telemetry and log -----------------------------------------------------------------------
class DeferredLog:
    """The firmware's telemetry sink on a real bus: encode now, write to the MCAP file in slack.

    Log time = firmware clock (monotonic ns since boot) + `epoch_offset_ns` (the wall clock at
    boot), so the log carries wall-clock time on one monotonic base. Mode transitions are kept
    for the runner to print. Without a recorder nothing is encoded (dry runs, benchmarks).
    """

    def __init__(self, recorder: Recorder | None, epoch_offset_ns: int) -> None:
        self.recorder = recorder
        self.offset = epoch_offset_ns
        self._pending: deque[tuple] = deque()
        self.transitions: list[tuple[int, str | None, str, str]] = []

    def declare(
        self, topic: str, schema: dict, nondeterministic_fields: Sequence[str] = ()
    ) -> None:
        if self.recorder is not None:
            self.recorder.declare(topic, schema, nondeterministic_fields)

    def publish(self, topic: str, t_ns: int, msg: dict) -> None:
        if topic == "/fw/mode":
            self.transitions.append((t_ns, msg["previous"], msg["mode"], msg["reason"]))
        if self.recorder is not None:
            self._pending.append((topic, t_ns, encode_message(msg)))

    def frame(self, bus: str, t_ns: int, can_id: int, data: bytes, direction: str) -> None:
        if self.recorder is not None:
            self._pending.append((bus, t_ns, can_id, data, direction))

    @property
    def pending(self) -> int:
        return len(self._pending)

    def drain(self, limit: int | None = None) -> int:
        """Write up to `limit` buffered records (all by default) to the recorder."""
        rec, q, off = self.recorder, self._pending, self.offset
        n = len(q) if limit is None else min(limit, len(q))
        for _ in range(n):
            item = q.popleft()
            if len(item) == 3:
                topic, t, data = item
                rec.write_encoded(rec.channel_id(topic), t + off, data)  # encoded in publish
            else:
                bus, t, can_id, data, d = item
                rec.frame(bus, t + off, can_id, data, d)
        return n


def jitter_schema() -> dict:
    return obj(
        "real-time cycle timing over the last window of cycles (wall-clock: nondeterministic)",
        cycles=integer("cycles run so far"),
        window=integer("cycles in this window"),
        lateness_p50_ns=integer("ns; wake-up after the deadline, median over the window"),
        lateness_p99_ns=integer("ns; 99th percentile over the window"),
        lateness_max_ns=integer("ns; worst over the window"),
        compute_p50_ns=integer("ns; firmware phases (sync + compute + write), median"),
        compute_p99_ns=integer("ns; firmware phases, 99th percentile"),
        overruns=integer("cycles so far that ended after their deadline"),
        skipped=integer("deadlines skipped so far (overrun policy)"),
        window_timeouts=integer("cycles so far whose sensor frames were not all in by the window"),
        late_frames={"type": "object", "additionalProperties": integer("count"),
                     "description": "frames so far that missed their window, per bus"},
        gc_collections=integer("young-generation collections run in slack so far"),
        mode=string("firmware mode at the end of the window"),
    )


# -- the runner ------------------------------------------------------------------------------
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
    """Paces `firmware` on `clock` over `buses` (name -> `RtBus`); see the module docstring.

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
    ) -> None:
        self.fw = firmware
        self.buses = dict(buses)
        self.legs = [b for b in self.buses.values() if b._expected]
        self.clock = clock
        self.log = log
        self.opts = opts
        self._on_sync = on_sync
        self._say = say
        self._lines: list[str] = []
        self._signal: int | None = None
        n = opts.ring
        self.lateness = np.zeros(n, dtype=np.int64)
        self.compute = np.zeros(n, dtype=np.int64)
        self.cycles = 0
        self.overruns = 0
        self.skipped = 0
        self.window_timeouts = 0
        self.gc_collections = 0
        self.lateness_max = 0
        self.fault_reason: str | None = None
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

    # -- the loop -----------------------------------------------------------------------------
    def run(self) -> RtOutcome:
        fw, clock, o = self.fw, self.clock, self.opts
        T, ring = o.period_ns, o.ring
        lat, comp = self.lateness, self.compute
        perf = clock.perf_ns
        stop: tuple[str, str] | None = None
        confirmed = stop_cycles = 0
        # first calls cost milliseconds (numpy's percentile imports on first use: 7.6 ms here):
        # make them before the first deadline, not in a cycle's slack
        _pct(self.lateness[:2], 50)
        gc.collect()
        gc.freeze()
        gc_was = gc.isenabled()
        gc.disable()
        handlers = {s: signal.signal(s, self.on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        due = clock.now_ns() + T
        try:
            while True:
                wake = clock.sleep_until(due, o.spin_ns)
                k = self.cycles
                late = wake - due
                lat[k % ring] = late
                if late > self.lateness_max:
                    self.lateness_max = late
                if stop is None:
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
                if stop is not None:
                    self._fallback_brake()
                fw.end_tick()
                c1 = perf()
                comp[k % ring] = (b1 - b0) + (c1 - c0)
                self.cycles = k + 1
                stop = self._supervise(stop)
                if stop is not None:
                    stop_cycles += 1
                    # BRAKE sent on every drive, and the firmware no longer ACTIVE (a stop asked
                    # for in BOOT is refused by the mode machine, yet BOOT commands BRAKE too)
                    ok = fw.mode.value != "ACTIVE" and all(
                        b.brake_ok >= len(b._expected) for b in self.legs
                    )
                    confirmed = confirmed + 1 if ok else 0
                    if confirmed >= o.safe_cycles or stop_cycles >= 4 * o.safe_cycles:
                        break
                end = clock.now_ns()
                nxt = due + T
                if end > nxt:
                    self.overruns += 1
                    n_skip = (end - nxt) // T + 1
                    self.skipped += n_skip
                    nxt += n_skip * T
                    ex = getattr(fw, "executive", None)
                    if ex is not None:
                        ex.skip(n_skip)  # keep the executive's tick grid on the real deadlines
                due = nxt
                self._slack(due)
        finally:
            for s, h in handlers.items():
                signal.signal(s, h)
            if gc_was:
                gc.enable()
            gc.unfreeze()
            self._flush_lines()
        return self._outcome(stop, confirmed >= o.safe_cycles)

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
            missing.pump(min(100_000, until_ns - now) * 1e-9)

    def _begin_stop(self, stop: tuple[str, str]) -> None:
        reason = stop[1]
        self._lines.append(f"deploy: stopping: {reason}")
        self.fw.request_stop(reason)
        for b in self.legs:
            b.confirming = True

    def _supervise(self, stop: tuple[str, str] | None) -> tuple[str, str] | None:
        for t_ns, prev, mode, reason in self.log.transitions:
            self._lines.append(f"deploy: mode {prev} -> {mode} ({reason}) at {t_ns / 1e9:.3f} s")
            if mode == "FAULT" and self.fault_reason is None:
                self.fault_reason = reason
                if stop is None:
                    stop = ("fault", reason)
                    self._begin_stop(stop)
        self.log.transitions.clear()
        for b in self.buses.values():
            b.end_cycle()
            if stop is None and (b.bus_off or b.error_cycles >= self.opts.bus_error_cycles):
                what = "bus-off" if b.bus_off else f"bus error ({b.first_error})"
                stop = ("bus_error", f"{what} on {b.name}")
                self._begin_stop(stop)
        return stop

    def _fallback_brake(self) -> None:
        """If the firmware's hal_tx task was disabled (it raised), command BRAKE from here."""
        ex = getattr(self.fw, "executive", None)
        if ex is None or ex.task_stats("hal_tx")["enabled"]:
            return
        from hal.tx import MODE_BRAKE

        now = self.clock.now_ns()
        for act, name in zip(self.fw.actuators, self.fw.leg_names, strict=True):
            act.write(self.buses[name], np.zeros(6), MODE_BRAKE, now)

    def _slack(self, due: int) -> None:
        clock, o = self.clock, self.opts
        if self.cycles % o.jitter_every == 0:
            self._publish_jitter()
        log = self.log
        if log.pending:
            while log.pending and due - clock.now_ns() > o.log_slack_ns:
                log.drain(64)
        if due - clock.now_ns() > o.gc_slack_ns and gc.get_count()[0] > 700:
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
            "late_frames": {b.name: b.late_frames for b in self.buses.values()},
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
            "buses": {
                b.name: {"rx": b.rx, "tx": b.tx, "errors": b.errors, "first_error": b.first_error,
                         "error_frames": b.error_frames, "bus_off": b.bus_off,
                         "late_frames": b.late_frames}
                for b in self.buses.values()
            },
        }

    def _outcome(self, stop: tuple[str, str] | None, confirmed: bool) -> RtOutcome:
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


# -- scheduling ------------------------------------------------------------------------------
class RtScheduling:
    """SCHED_FIFO at `priority` and pinning to `cpu`, where permitted; restored on exit.

    `notes` says, one line each, what was applied and what the system did not permit.
    """

    def __init__(self, priority: int | None, cpu: int | None) -> None:
        self.priority = priority
        self.cpu = cpu
        self.notes: list[str] = []
        self._old_policy: tuple[int, int] | None = None
        self._old_affinity: set[int] | None = None

    def __enter__(self) -> RtScheduling:
        if self.priority is not None:
            try:
                self._old_policy = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.priority))
                self.notes.append(f"SCHED_FIFO priority {self.priority}")
            except (OSError, AttributeError) as e:
                self._old_policy = None
                self.notes.append(f"SCHED_FIFO not permitted ({_why(e)}): normal scheduling")
        if self.cpu is not None:
            try:
                self._old_affinity = os.sched_getaffinity(0)
                os.sched_setaffinity(0, {self.cpu})
                self.notes.append(f"pinned to CPU {self.cpu}")
            except (OSError, AttributeError, ValueError) as e:
                self._old_affinity = None
                self.notes.append(f"CPU pinning to {self.cpu} not permitted ({_why(e)})")
        return self

    def __exit__(self, *exc: object) -> None:
        if self._old_policy is not None:
            with contextlib.suppress(OSError):
                os.sched_setscheduler(0, self._old_policy[0], os.sched_param(self._old_policy[1]))
        if self._old_affinity is not None:
            with contextlib.suppress(OSError):
                os.sched_setaffinity(0, self._old_affinity)


def _why(e: Exception) -> str:
    return getattr(e, "strerror", None) or str(e) or type(e).__name__


def default_cpu() -> int | None:
    """The highest CPU this process may run on (None where affinity is not supported)."""
    try:
        return max(os.sched_getaffinity(0))
    except (AttributeError, OSError, ValueError):
        return None
