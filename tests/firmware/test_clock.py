"""firmware/clock.py: sim time is set and monotonic; the real clock sleeps until its deadline."""

import itertools

import pytest

from firmware.clock import Clock, ClockError, MonotonicClock, SimClock
from hal.errors import WheellegError


def test_sim_clock_returns_what_the_harness_set():
    c = SimClock()
    assert c.now_ns() == 0
    c.set(3_000_000)
    assert c.now_ns() == 3_000_000
    c.set(3_000_000)  # same instant is allowed
    c.advance(500_000)
    assert c.now_ns() == 3_500_000


def test_sim_clock_refuses_to_go_back():
    c = SimClock(5_000)
    with pytest.raises(ClockError, match="cannot go back"):
        c.set(4_999)
    with pytest.raises(ClockError, match="cannot go back"):
        c.advance(-1)
    assert c.now_ns() == 5_000


@pytest.mark.parametrize("bad", [1.5, True, "3", None])
def test_sim_clock_refuses_non_integer_time(bad):
    with pytest.raises(ClockError, match="integer"):
        SimClock().set(bad)


def test_clock_errors_are_wheelleg_and_value_errors():
    with pytest.raises(WheellegError):
        SimClock(-1)
    with pytest.raises(ValueError):
        SimClock(-1)


def test_sim_clock_perf_counter_is_injectable():
    ticks = iter([10, 25])
    c = SimClock(perf=lambda: next(ticks))
    assert (c.perf_ns(), c.perf_ns()) == (10, 25)
    c.set(7)
    assert c.now_ns() == 7  # perf never moves sim time


def test_both_clocks_satisfy_the_protocol():
    assert isinstance(SimClock(), Clock)
    assert isinstance(MonotonicClock(), Clock)


def test_monotonic_clock_starts_near_zero_and_never_goes_back():
    c = MonotonicClock()
    readings = [c.now_ns() for _ in range(1000)]
    assert readings[0] >= 0
    assert all(b >= a for a, b in itertools.pairwise(readings))


@pytest.mark.parametrize("spin_ns", [0, 200_000, 10_000_000])
def test_sleep_until_returns_at_or_after_the_deadline(spin_ns):
    c = MonotonicClock()
    deadline = c.now_ns() + 2_000_000
    woke = c.sleep_until(deadline, spin_ns=spin_ns)
    assert woke >= deadline
    assert c.now_ns() >= deadline


def test_sleep_until_a_past_deadline_returns_at_once_with_the_current_time():
    c = MonotonicClock()
    before = c.now_ns()
    woke = c.sleep_until(before - 1_000_000)
    assert woke >= before


def test_sleep_until_refuses_negative_spin():
    with pytest.raises(ClockError):
        MonotonicClock().sleep_until(0, spin_ns=-1)
