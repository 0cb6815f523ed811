"""firmware/executive.py: boot checks of the schedule table, tick/phase order, time accounting."""

import jsonschema
import pytest

from firmware.clock import SimClock
from firmware.errors import FirmwareError
from firmware.executive import (
    TOPIC,
    Executive,
    PhaseOrderError,
    ScheduleError,
    Task,
    divider_for,
    executive_schema,
    validate_schedule,
)
from firmware.modes import Mode, ModeMachine
from firmware.telemetry import MemoryTelemetry, NullTelemetry

MS = 1_000_000
T = 3 * MS


def noop(tick, now_ns):
    pass


class FakePerf:
    """A performance counter that moves only when a task says it worked for a while."""

    def __init__(self):
        self.t = 1_000

    def __call__(self):
        return self.t

    def work(self, ns):
        self.t += ns


def task(name, phase="compute", divider=1, offset=0, budget_ns=100_000, fn=noop):
    return Task(name, phase, divider, offset, budget_ns, fn)


def run_tick(ex, clock=None, t_ns=None):
    if clock is not None and t_ns is not None:
        clock.set(t_ns)
    for phase in ("sync", "compute", "write"):
        ex.run_phase(phase)
    ex.end_tick()


# --- boot checks ---------------------------------------------------------------------------------


def test_a_good_table_is_accepted_and_returned_as_a_tuple():
    table = [task("sync", "sync"), task("mpc", budget_ns=2 * MS, divider=2), task("tx", "write")]
    out = validate_schedule(table, T)
    assert out == tuple(table)


@pytest.mark.parametrize(
    ("bad", "match"),
    [
        (task("a", divider=2.0), "task 'a': divider 2.0 is not an integer"),
        (task("a", divider=0), "task 'a': divider 0 is not an integer >= 1"),
        (task("a", divider=3, offset=3), r"task 'a': offset 3 is not an integer in \[0, 3\)"),
        (task("a", offset=-1), "task 'a': offset -1"),
        (task("a", phase="update"), "task 'a': unknown phase 'update'"),
        (task("a", budget_ns=0), "task 'a': budget 0"),
        (task("a", budget_ns=1.5e5), "task 'a': budget"),
        (task("a", fn=None), "task 'a': fn is not callable"),
    ],
)
def test_bad_rows_are_refused_naming_task_and_rule(bad, match):
    with pytest.raises(ScheduleError, match=match):
        validate_schedule([task("ok"), bad], T)


def test_duplicate_names_are_refused():
    with pytest.raises(ScheduleError, match="task 'mpc': duplicate name"):
        validate_schedule([task("mpc"), task("tx", "write"), task("mpc", "write")], T)


def test_budgets_that_do_not_fit_at_some_tick_of_the_hyperperiod_are_refused():
    # alone each fits; mpc0 (divider 2, offset 1) and log (divider 3, offset 0) meet at tick 3
    table = [
        task("fk", budget_ns=1 * MS),
        task("mpc0", divider=2, offset=1, budget_ns=int(1.5 * MS)),
        task("log", "write", divider=3, budget_ns=int(0.6 * MS)),
    ]
    with pytest.raises(ScheduleError) as ei:
        validate_schedule(table, T)
    assert str(ei.value) == (
        "task 'mpc0': budget 1.5 ms + others 1.6 ms exceed the 3 ms period at tick 3"
    )
    # the same table with a smaller log budget fits at every tick
    validate_schedule([*table[:2], task("log", "write", divider=3, budget_ns=int(0.5 * MS))], T)


def test_utilisation_bound_tightens_the_budget_check():
    table = [task("a", budget_ns=int(2.8 * MS))]
    validate_schedule(table, T)
    with pytest.raises(ScheduleError, match=r"exceed 90% of the 3 ms period at tick 0"):
        validate_schedule(table, T, utilisation=0.9)
    with pytest.raises(ScheduleError, match="utilisation"):
        validate_schedule(table, T, utilisation=1.5)


def test_bad_period_empty_table_and_huge_hyperperiod_are_refused():
    with pytest.raises(ScheduleError, match="base period"):
        validate_schedule([task("a")], 3.0e6)
    with pytest.raises(ScheduleError, match="empty"):
        validate_schedule([], T)
    coprime = [task(f"t{p}", divider=p, budget_ns=1) for p in (97, 89, 83)]
    with pytest.raises(ScheduleError, match="hyperperiod"):
        validate_schedule(coprime, T)


def test_divider_for_accepts_integer_ratios_only():
    assert divider_for(6 * MS, 3 * MS) == 2
    assert divider_for(500_000, 500_000) == 1
    with pytest.raises(ScheduleError, match="not an integer multiple of the base period 3 ms"):
        divider_for(4 * MS, 3 * MS)
    with pytest.raises(ScheduleError, match="positive integer"):
        divider_for(0, 3 * MS)


def test_schedule_errors_are_firmware_and_value_errors():
    assert issubclass(ScheduleError, FirmwareError)
    assert issubclass(ScheduleError, ValueError)


# --- running -------------------------------------------------------------------------------------


def test_tasks_run_on_their_ticks_in_phase_order_with_tick_and_now():
    calls = []

    def rec(name):
        return lambda tick, now: calls.append((tick, name, now))

    table = [
        task("tx", "write", fn=rec("tx")),
        task("mpc", divider=3, offset=1, fn=rec("mpc")),
        task("sync", "sync", fn=rec("sync")),
        task("fk", divider=2, fn=rec("fk")),
    ]
    clock = SimClock()
    ex = Executive(table, T, clock, NullTelemetry())
    for k in range(6):
        clock.set(k * T)
        ex.run_phase("sync")
        clock.set(k * T + 1_000)  # sensor window
        ex.run_phase("compute")
        clock.set(k * T + 2_000)  # compute latency
        ex.run_phase("write")
        ex.end_tick()
    assert ex.tick == 6
    expected = []
    for k in range(6):
        expected.append((k, "sync", k * T))
        # within a phase: table order (mpc is listed before fk)
        if k % 3 == 1:
            expected.append((k, "mpc", k * T + 1_000))
        if k % 2 == 0:
            expected.append((k, "fk", k * T + 1_000))
        expected.append((k, "tx", k * T + 2_000))
    assert calls == expected


def test_phases_out_of_order_are_refused():
    ex = Executive([task("a")], T, SimClock(), NullTelemetry())
    with pytest.raises(PhaseOrderError, match="run_phase\\('compute'\\) called, expected 'sync'"):
        ex.run_phase("compute")
    with pytest.raises(PhaseOrderError, match="before phase 'sync'"):
        ex.end_tick()
    ex.run_phase("sync")
    ex.run_phase("compute")
    ex.run_phase("write")
    with pytest.raises(PhaseOrderError, match="expected end_tick"):
        ex.run_phase("sync")
    with pytest.raises(PhaseOrderError):
        ex.run_phase("bogus")
    ex.end_tick()
    assert ex.tick == 1


def test_an_overrun_is_attributed_to_the_task_that_overran():
    perf = FakePerf()
    clock = SimClock(perf=perf)
    table = [
        task("fast", budget_ns=100_000, fn=lambda k, t: perf.work(50_000)),
        task("slow", budget_ns=200_000, fn=lambda k, t: perf.work(300_000 if k == 2 else 10_000)),
        task("tx", "write", budget_ns=100_000, fn=lambda k, t: perf.work(100_000)),  # = budget
    ]
    ex = Executive(table, T, clock, NullTelemetry())
    for k in range(4):
        run_tick(ex, clock, k * T)
    s = ex.stats()["tasks"]
    assert (s["fast"]["overruns"], s["slow"]["overruns"], s["tx"]["overruns"]) == (0, 1, 0)
    assert s["slow"]["count"] == 4
    assert s["slow"]["max_ns"] == 300_000
    assert s["slow"]["last_ns"] == 10_000
    assert s["slow"]["mean_ns"] == pytest.approx((3 * 10_000 + 300_000) / 4)
    assert s["fast"]["p99_ns"] == 50_000
    assert ex.stats()["cycle"]["overruns"] == 0


def test_a_busy_waiting_task_is_attributed_with_the_real_counter():
    clock = SimClock()  # the real performance counter

    def spin(tick, now):
        start = clock.perf_ns()
        while clock.perf_ns() - start < 2_000_000:
            pass

    ex = Executive(
        [task("ok", budget_ns=MS), task("spin", budget_ns=1_000_000, fn=spin)],
        T,
        clock,
        NullTelemetry(),
    )
    run_tick(ex, clock, 0)
    s = ex.stats()["tasks"]
    assert s["spin"]["overruns"] == 1
    assert s["spin"]["last_ns"] >= 2_000_000
    assert s["ok"]["overruns"] == 0


def test_time_between_phases_is_not_the_firmwares_cycle_time():
    perf = FakePerf()
    clock = SimClock(perf=perf)
    table = [
        task(f"t{i}", phase, budget_ns=int(0.7 * MS), fn=lambda k, t: perf.work(int(0.7 * MS)))
        for i, phase in enumerate(("sync", "compute", "compute", "write"))
    ]
    ex = Executive(table, T, clock, NullTelemetry())
    clock.set(0)
    ex.run_phase("sync")
    perf.work(5 * MS)  # the harness steps the plant between phases
    ex.run_phase("compute")
    ex.run_phase("write")
    ex.end_tick()
    st = ex.stats()
    assert st["cycle"]["last_ns"] == 4 * int(0.7 * MS)
    assert st["cycle"]["overruns"] == 0


def test_a_cycle_overrun_is_counted():
    perf = FakePerf()
    clock = SimClock(perf=perf)
    table = [
        task("a", "sync", budget_ns=MS, fn=lambda k, t: perf.work(MS)),
        task("b", budget_ns=MS, fn=lambda k, t: perf.work(int(2.5 * MS) if k == 1 else MS)),
        task("c", "write", budget_ns=MS, fn=lambda k, t: perf.work(int(0.2 * MS))),
    ]
    tm = MemoryTelemetry()
    ex = Executive(table, T, clock, tm)
    for k in range(3):
        run_tick(ex, clock, k * T)
    st = ex.stats()
    assert st["cycle"]["overruns"] == 1
    assert st["cycle"]["max_ns"] == int(3.7 * MS)
    assert {n: t["overruns"] for n, t in st["tasks"].items()} == {"a": 0, "b": 1, "c": 0}
    assert [m["cycle_overruns"] for m in tm.messages(TOPIC)] == [0, 1, 1]
    assert [m["cycle_ns"] for m in tm.messages(TOPIC)] == [
        int(2.2 * MS),
        int(3.7 * MS),
        int(2.2 * MS),
    ]


def test_a_cycle_overrun_is_counted_even_when_no_task_overran():
    class SteppingPerf(FakePerf):
        """Every reading costs 50 µs: overhead inside the phases that no task is charged for."""

        def __call__(self):
            self.t += 50_000
            return self.t

    perf = SteppingPerf()
    clock = SimClock(perf=perf)
    table = [
        task("a", budget_ns=int(1.5 * MS), fn=lambda k, t: perf.work(int(1.4 * MS))),
        task("b", "write", budget_ns=int(1.5 * MS), fn=lambda k, t: perf.work(int(1.4 * MS))),
    ]
    ex = Executive(table, T, clock, NullTelemetry())
    run_tick(ex)
    st = ex.stats()
    assert {n: t["overruns"] for n, t in st["tasks"].items()} == {"a": 0, "b": 0}
    assert st["tasks"]["a"]["last_ns"] == int(1.45 * MS)
    assert st["cycle"]["last_ns"] == int(3.15 * MS)
    assert st["cycle"]["overruns"] == 1


def test_a_cycle_of_exactly_one_period_is_not_an_overrun():
    perf = FakePerf()
    clock = SimClock(perf=perf)
    table = [
        task("a", budget_ns=2 * MS, fn=lambda k, t: perf.work(2 * MS)),
        task("b", "write", budget_ns=MS, fn=lambda k, t: perf.work(MS if k == 0 else MS + 1)),
    ]
    ex = Executive(table, T, clock, NullTelemetry())
    run_tick(ex, clock, 0)
    assert ex.stats()["cycle"]["overruns"] == 0
    run_tick(ex, clock, T)
    assert ex.stats()["cycle"]["overruns"] == 1
    assert ex.task_stats("b")["overruns"] == 1


def test_a_deadline_miss_is_counted_when_the_tick_ends_after_the_next_one_was_due():
    clock = SimClock(10 * T)
    ex = Executive([task("a")], T, clock, NullTelemetry())
    run_tick(ex)  # tick 0 starts at 10 T: t0 is taken from the first sync
    assert ex.tick_start_ns(1) == 11 * T
    clock.set(11 * T)
    ex.run_phase("sync")
    ex.run_phase("compute")
    clock.set(12 * T + 1)  # the write of tick 1 came after t_2
    ex.run_phase("write")
    ex.end_tick()
    assert ex.stats()["cycle"]["deadline_misses"] == 1


def test_an_exception_in_a_task_reaches_on_fault_and_the_task_is_disabled():
    faults = []
    ran = []

    def boom(tick, now):
        ran.append(("boom", tick))
        if tick == 1:
            raise ZeroDivisionError("division by zero")

    table = [task("boom", fn=boom), task("safe_tx", "write", fn=lambda k, t: ran.append(("tx", k)))]
    clock = SimClock()
    tm = MemoryTelemetry()
    ex = Executive(table, T, clock, tm, on_fault=faults.append)
    for k in range(3):
        run_tick(ex, clock, k * T)
    assert faults == ["task 'boom' raised ZeroDivisionError: division by zero"]
    assert ran == [("boom", 0), ("tx", 0), ("boom", 1), ("tx", 1), ("tx", 2)]
    s = ex.task_stats("boom")
    assert (s["faults"], s["enabled"], s["count"]) == (1, False, 2)
    assert isinstance(ex.last_exception["boom"], ZeroDivisionError)
    assert [m["faults"][0] for m in tm.messages(TOPIC)] == [{"task": "boom", "count": c}
                                                            for c in (0, 1, 1)]


def test_on_fault_wired_to_the_mode_machine_sends_it_to_fault():
    clock = SimClock()
    tm = MemoryTelemetry()
    modes = ModeMachine(clock, tm)
    modes.request(Mode.WAIT_SENSORS, "boot done")

    def bad(tick, now):
        raise KeyError("leg2")

    ex = Executive([task("est", fn=bad)], T, clock, tm, on_fault=modes.fault)
    run_tick(ex, clock, 0)
    assert modes.mode is Mode.FAULT
    assert modes.reason == "task 'est' raised KeyError: 'leg2'"


def test_reraise_propagates_after_reporting():
    faults = []

    def bad(tick, now):
        raise RuntimeError("bug")

    ex = Executive(
        [task("a", fn=bad)], T, SimClock(), NullTelemetry(), on_fault=faults.append, reraise=True
    )
    ex.run_phase("sync")
    with pytest.raises(RuntimeError, match="bug"):
        ex.run_phase("compute")
    assert faults == ["task 'a' raised RuntimeError: bug"]


def test_telemetry_is_declared_and_published_every_n_ticks_and_matches_its_schema():
    perf = FakePerf()
    clock = SimClock(perf=perf)
    tm = MemoryTelemetry()
    table = [
        task("sync", "sync", fn=lambda k, t: perf.work(1_000)),
        task("mpc", divider=2, offset=1, budget_ns=1_500, fn=lambda k, t: perf.work(2_000)),
    ]
    ex = Executive(table, T, clock, tm, publish_every=2)
    for k in range(5):
        run_tick(ex, clock, k * T + 7)
    assert tm.nondeterministic[TOPIC] == ("tasks", "cycle_ns", "cycle_overruns")
    msgs = tm.messages(TOPIC)
    assert [m["tick"] for m in msgs] == [0, 2, 4]
    assert tm.stamps(TOPIC) == [7, 2 * T + 7, 4 * T + 7]
    # mpc runs at odd ticks only, so at the even published ticks it shows 0, but its overruns count
    assert msgs[1]["tasks"] == [{"task": "sync", "exec_ns": 1_000, "overruns": 0},
                                {"task": "mpc", "exec_ns": 0, "overruns": 1}]
    assert msgs[2]["tasks"][1]["overruns"] == 2
    for m in msgs:
        jsonschema.validate(m, executive_schema())


def test_publish_every_zero_publishes_nothing_and_bad_parameters_are_refused():
    tm = MemoryTelemetry()
    ex = Executive([task("a")], T, SimClock(), tm, publish_every=0)
    run_tick(ex)
    assert tm.messages(TOPIC) == []
    with pytest.raises(ScheduleError, match="publish_every"):
        Executive([task("a")], T, SimClock(), tm, publish_every=-1)
    with pytest.raises(ScheduleError, match="ring"):
        Executive([task("a")], T, SimClock(), tm, ring=0)
    with pytest.raises(ScheduleError, match="no task named 'x'"):
        ex.task_stats("x")


def test_p99_uses_the_last_ring_samples_only():
    perf = FakePerf()
    clock = SimClock(perf=perf)
    durations = [1_000_000] * 10 + [5] * 100  # old large samples fall out of a 100-slot ring
    table = [task("a", budget_ns=T, fn=lambda k, t: perf.work(durations[k]))]
    ex = Executive(table, T, clock, NullTelemetry(), ring=100)
    for k in range(len(durations)):
        run_tick(ex, clock, k * T)
    s = ex.task_stats("a")
    assert s["p99_ns"] == 5
    assert s["max_ns"] == 1_000_000
    assert s["count"] == 110


def test_skipped_deadlines_move_the_tick_grid():
    from firmware.clock import SimClock
    from firmware.executive import Executive, Task
    from firmware.telemetry import NullTelemetry

    clock = SimClock(0)
    T = 1_000_000
    ex = Executive((Task("t", "sync", 1, 0, 10_000, lambda k, now: None),), T, clock,
                   NullTelemetry())

    def tick(at: int, end_at: int | None = None) -> None:
        clock.set(at)
        for ph in ("sync", "compute", "write"):
            ex.run_phase(ph)
        clock.set(end_at if end_at is not None else at)
        ex.end_tick()

    tick(0)
    tick(T, end_at=3 * T + 100)  # tick 1 overran past deadlines 2T and 3T
    assert ex.deadline_misses == 1
    ex.skip(2)  # the runner's overrun policy: the next cycle starts at 4T
    assert ex.tick_start_ns(2) == 4 * T
    tick(4 * T)
    tick(5 * T)
    assert ex.deadline_misses == 1  # without skip() every later tick would count as late
