"""firmware/modes.py: transitions follow the table, illegal ones are refused, all are published."""

import itertools

import jsonschema
import pytest

from firmware.clock import SimClock
from firmware.modes import TOPIC, TRANSITIONS, Mode, ModeError, ModeMachine, mode_schema
from firmware.telemetry import MemoryTelemetry

M = Mode
# the table written out by hand, independently of the module's construction of it
EXPECTED = {
    (M.BOOT, M.WAIT_SENSORS), (M.BOOT, M.FAULT), (M.BOOT, M.SAFE),
    (M.WAIT_SENSORS, M.STANDBY), (M.WAIT_SENSORS, M.FAULT), (M.WAIT_SENSORS, M.SAFE),
    (M.STANDBY, M.ACTIVE), (M.STANDBY, M.SAFE), (M.STANDBY, M.FAULT),
    (M.ACTIVE, M.STANDBY), (M.ACTIVE, M.SAFE), (M.ACTIVE, M.FAULT),
    (M.FAULT, M.SAFE),
    (M.SAFE, M.WAIT_SENSORS), (M.SAFE, M.FAULT),
}  # fmt: skip

PATH_TO = {  # a legal path from BOOT to each mode
    M.BOOT: [],
    M.WAIT_SENSORS: [M.WAIT_SENSORS],
    M.STANDBY: [M.WAIT_SENSORS, M.STANDBY],
    M.ACTIVE: [M.WAIT_SENSORS, M.STANDBY, M.ACTIVE],
    M.FAULT: [M.FAULT],
    M.SAFE: [M.FAULT, M.SAFE],
}


def machine(t_ns=0):
    clock = SimClock(t_ns)
    tm = MemoryTelemetry()
    return ModeMachine(clock, tm), clock, tm


def test_the_table_is_the_documented_one():
    table = {(a, b) for a, targets in TRANSITIONS.items() for b in targets}
    assert table == EXPECTED


@pytest.mark.parametrize(("src", "dst"), list(itertools.product(Mode, Mode)))
def test_every_pair_follows_the_table(src, dst):
    mm, _, tm = machine()
    for m in PATH_TO[src]:
        assert mm.request(m, "setup")
    assert mm.mode is src
    published = len(tm.messages(TOPIC))
    ok = mm.request(dst, "test")
    if (src, dst) in EXPECTED:
        assert ok and mm.mode is dst
        assert len(tm.messages(TOPIC)) == published + 1
        assert (mm.refused, mm.repeated) == (0, 0)
    else:
        assert not ok and mm.mode is src
        assert len(tm.messages(TOPIC)) == published  # nothing published
        assert mm.refused + mm.repeated == 1
        assert mm.last_refused == (src, dst, "test")
        assert (mm.repeated == 1) == (src is dst)


def test_every_transition_is_published_with_its_reason_and_time():
    mm, clock, tm = machine(1_000)
    clock.set(2_000)
    mm.request(M.WAIT_SENSORS, "boot done")
    clock.set(5_000)
    assert not mm.request(M.ACTIVE, "too early")  # illegal: refused, counted, not published
    mm.request(M.STANDBY, "all sensors valid")
    clock.set(9_000)
    mm.request(M.ACTIVE, "scenario enable")
    mm.fault("leg1 strut 3 force timeout")
    mm.request(M.SAFE, "safe state confirmed")
    msgs = tm.messages(TOPIC)
    assert msgs == [
        {"mode": "BOOT", "previous": "NONE", "reason": "boot"},
        {"mode": "WAIT_SENSORS", "previous": "BOOT", "reason": "boot done"},
        {"mode": "STANDBY", "previous": "WAIT_SENSORS", "reason": "all sensors valid"},
        {"mode": "ACTIVE", "previous": "STANDBY", "reason": "scenario enable"},
        {"mode": "FAULT", "previous": "ACTIVE", "reason": "leg1 strut 3 force timeout"},
        {"mode": "SAFE", "previous": "FAULT", "reason": "safe state confirmed"},
    ]
    assert tm.stamps(TOPIC) == [1_000, 2_000, 5_000, 9_000, 9_000, 9_000]
    assert (mm.transitions, mm.refused) == (5, 1)
    for m in msgs:
        jsonschema.validate(m, mode_schema())
    assert tm.nondeterministic[TOPIC] == ()


def test_since_ns_and_time_in_mode_follow_the_clock():
    mm, clock, _ = machine(100)
    assert mm.since_ns == 100
    clock.set(400)
    mm.request(M.WAIT_SENSORS, "boot done")
    clock.set(1_400)
    assert mm.since_ns == 400
    assert mm.time_in_mode_ns() == 1_000
    mm.request(M.ACTIVE, "illegal")
    assert mm.since_ns == 400  # a refused request does not restart the mode's clock


def test_a_second_fault_is_not_a_transition():
    mm, _, tm = machine()
    assert mm.fault("first")
    assert not mm.fault("second")
    assert mm.reason == "first"
    assert mm.repeated == 1
    assert mm.last_refused == (M.FAULT, M.FAULT, "second")
    assert [m["reason"] for m in tm.messages(TOPIC)] == ["boot", "first"]


def test_on_enter_runs_after_each_transition():
    seen = []
    mm = ModeMachine(SimClock(), MemoryTelemetry(), on_enter=lambda *a: seen.append(a))
    mm.request(M.WAIT_SENSORS, "boot done")
    mm.request(M.ACTIVE, "illegal")
    mm.fault("sensor timeout")
    assert seen == [
        (M.WAIT_SENSORS, M.BOOT, "boot done"),
        (M.FAULT, M.WAIT_SENSORS, "sensor timeout"),
    ]


def test_allowed_matches_request():
    mm, _, _ = machine()
    assert mm.allowed(M.WAIT_SENSORS) and not mm.allowed(M.ACTIVE)


def test_request_refuses_a_non_mode():
    mm, _, _ = machine()
    with pytest.raises(ModeError):
        mm.request("ACTIVE", "a string is not a Mode")
    with pytest.raises(TypeError):
        mm.request(None, "neither is None")
