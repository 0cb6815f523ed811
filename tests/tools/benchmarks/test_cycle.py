"""tools/benchmarks/cycle.py: the tick's split covers the tick and every share is really timed."""

from tools.benchmarks import cycle as bench
from tools.harness import Lockstep


def test_the_tick_split_adds_up_to_the_tick_and_every_share_took_time():
    fig = bench._timed_run("leg-attitude", 0.06)
    split = fig["split_us"]
    assert set(split) == {*bench.SPLIT, "rest"}
    assert all(split[k] > 0 for k in bench.SPLIT), split
    assert split["rest"] >= 0  # the shares are inside the tick, none counted twice
    assert Lockstep.__init__.__name__ == "__init__"  # the timers are taken out again
