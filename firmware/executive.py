"""The cyclic executive: a static schedule table run tick by tick, with execution-time accounting.

One base period T (integer ns: 3 ms in the `hardware` profile, 0.5 ms in `paper-sim`). Tick k
starts at t_k = t_0 + k·T. Every tick has three phases, always in this order:

1. ``"sync"``    at t_k: the tasks of this phase run (send SYNC on every bus).
2. ``"compute"`` after the sensor window (sim: the harness sets the clock to t_k + window; real:
   the runner waits until every expected frame is in or the window ends): HAL receive →
   estimate → control (ros2_control's read → update).
3. ``"write"``   commands are sent (sim: at t_k + window + modelled compute latency; real: at once)
   (ros2_control's write).

then ``end_tick()`` closes the tick: cycle accounting, telemetry, tick += 1.

The executive never waits or sleeps: whoever drives it (the lockstep harness in sim, the real-time
runner on a bus) sets or waits for the clock and calls ``run_phase("sync")``,
``run_phase("compute")``, ``run_phase("write")``, ``end_tick()``. Calling them out of order is a
programming error and raises `PhaseOrderError`.

Within a phase, the due tasks run in table order. A task is due at tick k when
``(k - offset) % divider == 0``; it is called as ``fn(tick, now_ns)`` where `now_ns` is the clock's
time base read once at the start of the phase (so every task of a phase sees the same instant).

Accounting (measured with ``clock.perf_ns()``, never with ``now_ns()``):

- per task: count, last, max, mean and p99 execution time (p99 over a preallocated ring buffer of
  the last `ring` runs); an *overrun* is a run longer than the task's budget and is counted against
  that task;
- per tick: the cycle time is the sum of the three phases' execution times (the firmware's own
  compute, not the harness's time between phases); a *cycle overrun* is a cycle time > T;
- a *deadline miss* is ``end_tick()`` being reached after t_{k+1} on the firmware clock (on a real
  bus: the tick ran into the next one; in sim it only happens if the harness is misconfigured).

Failure policy (an exception escaping a task): the exception is never swallowed silently. It is
counted against the task, kept in `last_exception`, and `on_fault("task 'NAME' raised Type: msg")`
is called once; the task is then disabled for the rest of the run (its state is unknown, and a task
that fails every tick would flood the fault path). The remaining tasks of the phase still run, so
the write-phase task that puts the actuators in their safe state does run. The intended wiring is
``on_fault=modes.fault``: the mode machine goes to FAULT and the write task commands the safe state.
With ``reraise=True`` (tests, debugging) the exception propagates after `on_fault` is called.
Only `Exception` is caught: KeyboardInterrupt and SystemExit stop the run.

Boot checks (`validate_schedule`): dividers are integers ≥ 1, 0 ≤ offset < divider, names unique,
phases known, budgets positive integers, and at every tick of the hyperperiod (lcm of the dividers)
the budgets of the due tasks sum to ≤ T × utilisation.
"""

from __future__ import annotations

import math
from array import array
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from firmware.clock import Clock
from firmware.errors import FirmwareError
from firmware.telemetry import Telemetry, array_of, integer, obj, string

PHASES: tuple[str, ...] = ("sync", "compute", "write")
_PHASE_INDEX = {p: i for i, p in enumerate(PHASES)}
_END = len(PHASES)  # "all phases done, end_tick() next"

TOPIC = "/fw/executive"
MAX_HYPERPERIOD = 10_000
"""Largest hyperperiod (ticks) a schedule may have: keeps the boot check and the due tables small
(10 000 ticks is 30 s at 3 ms); coprime dividers that exceed it are almost always a mistake."""


class ScheduleError(FirmwareError, ValueError):
    """The schedule table breaks a boot rule; the message names the task and the rule."""


class PhaseOrderError(FirmwareError, RuntimeError):
    """`run_phase`/`end_tick` were called out of the sync → compute → write → end order."""


@dataclass(frozen=True)
class Task:
    """One row of the static schedule table.

    Attributes
    ----------
    name : unique task name (used in telemetry and error messages)
    phase : "sync", "compute" or "write"
    divider : runs every `divider` base periods (integer ≥ 1)
    offset : runs at ticks k with (k - offset) % divider == 0 (0 ≤ offset < divider)
    budget_ns : allowed execution time per run, ns
    fn : called as fn(tick, now_ns)
    """

    name: str
    phase: str
    divider: int
    offset: int
    budget_ns: int
    fn: Callable[[int, int], None]

    def due(self, tick: int) -> bool:
        """Whether the task runs at `tick`."""
        return (tick - self.offset) % self.divider == 0


Schedule = tuple[Task, ...]
"""A validated, immutable schedule table (what `validate_schedule` returns)."""


def _is_int(v: object) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _ms(ns: float) -> str:
    return f"{ns / 1e6:g} ms"


def divider_for(rate_period_ns: int, base_period_ns: int) -> int:
    """The divider that runs a task every `rate_period_ns` on a `base_period_ns` executive (ns).

    Refuses a period that is not an integer multiple of the base period.
    """
    for label, v in (("rate period", rate_period_ns), ("base period", base_period_ns)):
        if not _is_int(v) or v <= 0:
            raise ScheduleError(f"{label} must be a positive integer number of ns, got {v!r}")
    if rate_period_ns % base_period_ns:
        raise ScheduleError(
            f"rate period {_ms(rate_period_ns)} is not an integer multiple of the base period "
            f"{_ms(base_period_ns)}"
        )
    return rate_period_ns // base_period_ns


def _check_task(t: object) -> None:
    if not isinstance(t, Task):
        raise ScheduleError(f"schedule entry {t!r} is not a Task")
    if not isinstance(t.name, str) or not t.name:
        raise ScheduleError(f"task {t.name!r}: name must be a non-empty string")
    who = f"task '{t.name}'"
    if t.phase not in _PHASE_INDEX:
        raise ScheduleError(f"{who}: unknown phase {t.phase!r} (known: {', '.join(PHASES)})")
    if not _is_int(t.divider) or t.divider < 1:
        raise ScheduleError(f"{who}: divider {t.divider!r} is not an integer >= 1")
    if not _is_int(t.offset) or not 0 <= t.offset < t.divider:
        raise ScheduleError(f"{who}: offset {t.offset!r} is not an integer in [0, {t.divider})")
    if not _is_int(t.budget_ns) or t.budget_ns <= 0:
        raise ScheduleError(f"{who}: budget {t.budget_ns!r} is not a positive integer of ns")
    if not callable(t.fn):
        raise ScheduleError(f"{who}: fn is not callable")


def validate_schedule(
    tasks: Sequence[Task],
    period_ns: int,
    *,
    utilisation: float = 1.0,
    max_hyperperiod: int = MAX_HYPERPERIOD,
) -> Schedule:
    """Check the schedule table at boot; return it as an immutable `Schedule`.

    Parameters
    ----------
    tasks : the table, in run order within each phase
    period_ns : base period T, ns
    utilisation : the budgets due at any tick must sum to ≤ T × utilisation (0 < u ≤ 1)
    max_hyperperiod : largest allowed lcm of the dividers, ticks

    Raises `ScheduleError` naming the task and the violated condition.
    """
    if not _is_int(period_ns) or period_ns <= 0:
        raise ScheduleError(f"base period must be a positive integer of ns, got {period_ns!r}")
    if not 0.0 < utilisation <= 1.0:
        raise ScheduleError(f"utilisation bound must be in (0, 1], got {utilisation!r}")
    table = tuple(tasks)
    if not table:
        raise ScheduleError("schedule is empty")
    seen: set[str] = set()
    for t in table:
        _check_task(t)
        if t.name in seen:
            raise ScheduleError(f"task '{t.name}': duplicate name")
        seen.add(t.name)
    hyper = math.lcm(*(t.divider for t in table))
    if hyper > max_hyperperiod:
        raise ScheduleError(
            f"hyperperiod (lcm of the dividers) is {hyper} ticks, more than {max_hyperperiod}"
        )
    limit = period_ns * utilisation
    bound = f"the {_ms(period_ns)}"
    if utilisation != 1.0:
        bound = f"{utilisation:.0%} of {bound}"
    for k in range(hyper):
        due = [t for t in table if t.due(k)]
        total = sum(t.budget_ns for t in due)
        if total > limit:
            worst = max(due, key=lambda t: t.budget_ns)  # first of the largest: the likely culprit
            others = total - worst.budget_ns
            raise ScheduleError(
                f"task '{worst.name}': budget {_ms(worst.budget_ns)} + others {_ms(others)} "
                f"exceed {bound} period at tick {k}"
            )
    return table


def executive_schema() -> dict:
    """JSON Schema of the "/fw/executive" telemetry message (per-task figures as arrays of
    objects, in schedule order: viewers parse these, not maps)."""
    return obj(
        "executive timing of one tick",
        tick=integer("tick counter k (t_k = t_0 + k·T)"),
        tasks=array_of(obj(
            "one task's timing",
            task=string("task name"),
            exec_ns=integer("ns; execution time in this tick, 0 if not run"),
            overruns=integer("count; runs over budget so far"),
        ), description="per task, in schedule order"),
        faults=array_of(obj(
            "one task's escaped exceptions",
            task=string("task name"),
            count=integer("count; exceptions escaped so far"),
        ), description="per task, in schedule order"),
        cycle_ns=integer("ns; sum of the three phases' execution times in this tick"),
        cycle_overruns=integer("count; ticks whose cycle time exceeded the base period"),
        deadline_misses=integer("count; ticks that ended after the next tick was due"),
    )


NONDETERMINISTIC = ("tasks", "cycle_ns", "cycle_overruns")


@dataclass(frozen=True)
class TaskStats:
    """Execution statistics of one task (ns; counts)."""

    name: str
    count: int
    last_ns: int
    max_ns: int
    mean_ns: float
    p99_ns: float
    budget_ns: int
    overruns: int
    faults: int
    enabled: bool


@dataclass(frozen=True)
class CycleStats:
    """Statistics of the whole cycle (the three phases' execution time; ns, counts)."""

    count: int
    last_ns: int
    max_ns: int
    mean_ns: float
    p99_ns: float
    overruns: int
    deadline_misses: int


@dataclass(frozen=True)
class ExecutiveStats:
    """A snapshot of everything the executive has measured (`Executive.snapshot`)."""

    tick: int
    period_ns: int
    cycle: CycleStats
    tasks: tuple[TaskStats, ...]

    def task(self, name: str) -> TaskStats:
        """The statistics of task `name`."""
        for t in self.tasks:
            if t.name == name:
                return t
        raise ScheduleError(f"no task named '{name}'")


class Executive:
    """Runs a validated schedule, phase by phase, and accounts for every task's execution time.

    Parameters
    ----------
    tasks : the schedule table (validated here with `validate_schedule`)
    period_ns : base period T, ns
    clock : the firmware clock (`now_ns` for time, `perf_ns` for measurement)
    telemetry : where "/fw/executive" goes
    on_fault : called with a one-line reason when a task raises (see module docstring)
    publish_every : publish "/fw/executive" every N ticks (at ticks k % N == 0); 0 = never
    ring : samples kept per task for the p99 statistic
    t0_ns : time of tick 0, ns (default: the clock reading at the first sync phase)
    utilisation : budget bound passed to `validate_schedule`
    reraise : re-raise a task's exception after reporting it (tests, debugging)
    """

    def __init__(
        self,
        tasks: Sequence[Task],
        period_ns: int,
        clock: Clock,
        telemetry: Telemetry,
        *,
        on_fault: Callable[[str], object] | None = None,
        publish_every: int = 1,
        ring: int = 1024,
        t0_ns: int | None = None,
        utilisation: float = 1.0,
        reraise: bool = False,
    ) -> None:
        self.schedule: Schedule = validate_schedule(tasks, period_ns, utilisation=utilisation)
        if not _is_int(publish_every) or publish_every < 0:
            raise ScheduleError(f"publish_every must be an integer >= 0, got {publish_every!r}")
        if not _is_int(ring) or ring < 1:
            raise ScheduleError(f"ring must be an integer >= 1, got {ring!r}")
        self.period_ns = period_ns
        self._clock = clock
        self._telemetry = telemetry
        self._on_fault = on_fault
        self._publish_every = publish_every
        self._reraise = reraise
        self._t0_ns = t0_ns

        n = len(self.schedule)
        self._names = tuple(t.name for t in self.schedule)
        self._fns = tuple(t.fn for t in self.schedule)
        self._budgets = tuple(t.budget_ns for t in self.schedule)
        self._hyper = math.lcm(*(t.divider for t in self.schedule))
        # due[phase][tick % hyperperiod] -> task indices, built once so a phase touches only its
        # due tasks
        self._due = tuple(
            tuple(
                tuple(i for i, t in enumerate(self.schedule) if t.phase == p and t.due(k))
                for k in range(self._hyper)
            )
            for p in PHASES
        )

        self._tick = 0
        self._next_phase = 0
        self._cycle_acc = 0
        self._enabled = [True] * n
        self.last_exception: dict[str, BaseException] = {}
        self._count = [0] * n
        self._last = [0] * n
        self._max = [0] * n
        self._sum = [0] * n
        self._overruns = [0] * n
        self._faults = [0] * n
        self._ring_len = ring
        # preallocated int64 buffers (array.array: a store is as cheap as into a list, and the
        # ring holds no Python int objects, so filling it allocates nothing)
        self._ring = [array("q", bytes(8 * ring)) for _ in range(n)]
        self._ring_pos = [0] * n
        self._cycle_ring = array("q", bytes(8 * ring))
        self._cycle_count = 0
        self._cycle_last = 0
        self._cycle_max = 0
        self._cycle_sum = 0
        self.cycle_overruns = 0
        self.deadline_misses = 0

        # one message, its per-task dicts mutated in place every tick (the telemetry contract
        # allows it)
        self._task_msgs = [{"task": name, "exec_ns": 0, "overruns": 0} for name in self._names]
        self._fault_msgs = [{"task": name, "count": 0} for name in self._names]
        # run_phase's accounting state, looked up once a phase
        self._acc = (self._count, self._last, self._sum, self._max, self._budgets, self._ring,
                     self._ring_pos, ring, self._task_msgs)
        self._msg = {
            "tick": 0,
            "tasks": self._task_msgs,
            "faults": self._fault_msgs,
            "cycle_ns": 0,
            "cycle_overruns": 0,
            "deadline_misses": 0,
        }
        telemetry.declare(TOPIC, executive_schema(), NONDETERMINISTIC)

    # --- the cycle -------------------------------------------------------------------------------

    @property
    def tick(self) -> int:
        """The current tick k (incremented by `end_tick`)."""
        return self._tick

    def tick_start_ns(self, tick: int) -> int:
        """t_k = t_0 + k·T, ns (t_0 is fixed at the first sync phase unless given)."""
        t0 = self._t0_ns if self._t0_ns is not None else 0
        return t0 + tick * self.period_ns

    def skip(self, n: int) -> None:
        """The runner skipped `n` deadlines (its overrun policy): tick k+1 now starts n periods
        later than t_0 + (k+1)·T, so later ticks are not all counted as deadline misses."""
        if n < 0:
            raise ValueError(f"cannot skip {n} deadlines")
        if self._t0_ns is not None:
            self._t0_ns += n * self.period_ns

    def run_phase(self, phase: str) -> None:
        """Run the tasks of `phase` due at the current tick, in table order, timing each."""
        p = _PHASE_INDEX.get(phase)
        if p != self._next_phase:
            expected = "end_tick()" if self._next_phase == _END else repr(PHASES[self._next_phase])
            raise PhaseOrderError(
                f"tick {self._tick}: run_phase({phase!r}) called, expected {expected}"
            )
        clock = self._clock
        tick = self._tick
        now = clock.now_ns()
        if p == 0:
            if self._t0_ns is None:
                self._t0_ns = now - tick * self.period_ns
            # a task not run this tick reports 0; reset here, not in end_tick: the last tick's
            # message stays as published until the tick is over (firmware/telemetry.py)
            for m in self._task_msgs:
                m["exec_ns"] = 0
        perf = clock.perf_ns
        fns = self._fns
        enabled = self._enabled
        # `_account`, inlined for the common case (a run within budget): one call less per task
        count, last, total, mx, budgets, rings, ring_pos, ring_len, msgs = self._acc
        phase_start = perf()
        for i in self._due[p][tick % self._hyper]:
            if not enabled[i]:
                continue
            t0 = perf()
            try:
                fns[i](tick, now)
            except Exception as exc:
                self._account(i, perf() - t0)
                self._fail(i, exc)
                if self._reraise:
                    raise
                continue
            dt = perf() - t0
            if dt > budgets[i]:
                self._account(i, dt)
                continue
            count[i] += 1
            last[i] = dt
            total[i] += dt
            if dt > mx[i]:
                mx[i] = dt
            pos = ring_pos[i]
            rings[i][pos] = dt
            ring_pos[i] = pos + 1 if pos + 1 < ring_len else 0
            msgs[i]["exec_ns"] = dt
        self._cycle_acc += perf() - phase_start
        self._next_phase = p + 1

    def end_tick(self) -> None:
        """Close the tick: cycle time and overrun, deadline check, telemetry, then tick += 1."""
        if self._next_phase != _END:
            raise PhaseOrderError(
                f"tick {self._tick}: end_tick() called before phase {PHASES[self._next_phase]!r}"
            )
        tick = self._tick
        cyc = self._cycle_acc
        self._cycle_ring[self._cycle_count % self._ring_len] = cyc
        self._cycle_count += 1
        self._cycle_last = cyc
        self._cycle_sum += cyc
        if cyc > self._cycle_max:
            self._cycle_max = cyc
        if cyc > self.period_ns:
            self.cycle_overruns += 1
        now = self._clock.now_ns()
        if now > self.tick_start_ns(tick + 1):
            self.deadline_misses += 1
        every = self._publish_every
        if every and tick % every == 0:
            msg = self._msg
            msg["tick"] = tick
            msg["cycle_ns"] = cyc
            msg["cycle_overruns"] = self.cycle_overruns
            msg["deadline_misses"] = self.deadline_misses
            self._telemetry.publish(TOPIC, now, msg)
        self._cycle_acc = 0
        self._next_phase = 0
        self._tick = tick + 1

    # --- accounting ------------------------------------------------------------------------------

    def _account(self, i: int, dt: int) -> None:
        self._count[i] += 1
        self._last[i] = dt
        self._sum[i] += dt
        if dt > self._max[i]:
            self._max[i] = dt
        pos = self._ring_pos[i]
        self._ring[i][pos] = dt
        self._ring_pos[i] = pos + 1 if pos + 1 < self._ring_len else 0
        m = self._task_msgs[i]
        m["exec_ns"] = dt
        if dt > self._budgets[i]:
            self._overruns[i] += 1
            m["overruns"] = self._overruns[i]

    def _fail(self, i: int, exc: Exception) -> None:
        name = self._names[i]
        self._faults[i] += 1
        self._fault_msgs[i]["count"] = self._faults[i]
        self._enabled[i] = False
        self.last_exception[name] = exc
        if self._on_fault is not None:
            self._on_fault(f"task '{name}' raised {type(exc).__name__}: {exc}")

    def task_stats(self, name: str) -> dict:
        """Execution statistics of one task: count, last/max/mean/p99 ns, overruns, faults."""
        try:
            i = self._names.index(name)
        except ValueError:
            raise ScheduleError(f"no task named '{name}'") from None
        n = self._count[i]
        return {
            "count": n,
            "last_ns": self._last[i],
            "max_ns": self._max[i],
            "mean_ns": self._sum[i] / n if n else 0.0,
            "p99_ns": _p99(self._ring[i], n),
            "budget_ns": self._budgets[i],
            "overruns": self._overruns[i],
            "faults": self._faults[i],
            "enabled": self._enabled[i],
        }

    def snapshot(self) -> ExecutiveStats:
        """Everything the executive has measured, as a frozen snapshot (not for the hot path)."""
        n = self._cycle_count
        cycle = CycleStats(
            count=n, last_ns=self._cycle_last, max_ns=self._cycle_max,
            mean_ns=self._cycle_sum / n if n else 0.0, p99_ns=_p99(self._cycle_ring, n),
            overruns=self.cycle_overruns, deadline_misses=self.deadline_misses,
        )
        tasks = tuple(TaskStats(name=name, **{k: v for k, v in self.task_stats(name).items()})
                      for name in self._names)
        return ExecutiveStats(self._tick, self.period_ns, cycle, tasks)

    def stats(self) -> dict:
        """Everything the executive has measured, as a JSON-ready dict (not for the hot path)."""
        n = self._cycle_count
        return {
            "tick": self._tick,
            "period_ns": self.period_ns,
            "cycle": {
                "count": n,
                "last_ns": self._cycle_last,
                "max_ns": self._cycle_max,
                "mean_ns": self._cycle_sum / n if n else 0.0,
                "p99_ns": _p99(self._cycle_ring, n),
                "overruns": self.cycle_overruns,
                "deadline_misses": self.deadline_misses,
            },
            "tasks": {name: self.task_stats(name) for name in self._names},
        }


def _p99(ring: array, count: int) -> float:
    n = min(count, len(ring))
    return float(np.percentile(np.frombuffer(ring, dtype=np.int64, count=n), 99)) if n else 0.0
