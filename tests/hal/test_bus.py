"""hal/bus.py: python-can buses, virtual channels per run, sim-time stamps preserved."""

import can
import pytest

from hal.bus import open_bus, open_virtual_pair, timestamp_ns, virtual_channel
from hal.errors import BusError


def test_virtual_pair_preserves_sim_time_stamps_to_the_ns():
    a, b = open_virtual_pair("bus-test-1", "leg0")
    try:
        t_ns = 123_456_789_012_345  # ~34 h of sim time
        a.send(
            can.Message(
                arbitration_id=0x181, data=b"\x01", timestamp=t_ns / 1e9, is_extended_id=False
            )
        )
        msg = b.recv(timeout=0)
        assert timestamp_ns(msg) == t_ns and msg.data == b"\x01"
        assert a.recv(timeout=0) is None  # no echo of own frames
    finally:
        a.shutdown()
        b.shutdown()


def test_runs_on_different_channels_never_cross_talk():
    a1, b1 = open_virtual_pair("run-A", "leg0")
    a2, b2 = open_virtual_pair("run-B", "leg0")
    try:
        a1.send(can.Message(arbitration_id=0x80, dlc=0, is_extended_id=False))
        assert b2.recv(timeout=0) is None
        assert b1.recv(timeout=0) is not None
        assert virtual_channel("run-A", "leg0") != virtual_channel("run-B", "leg0")
    finally:
        for bus in (a1, b1, a2, b2):
            bus.shutdown()


def test_unknown_interface_is_one_bus_error_line():
    with pytest.raises(
        BusError, match=r"bus leg0 \(nosuchcan:can0\): unknown interface 'nosuchcan'"
    ) as e:
        open_bus("leg0", "nosuchcan", "can0", 1_000_000)
    assert "\n" not in str(e.value)


def test_a_real_interface_that_cannot_open_is_a_bus_error():
    # socketcan on a channel that does not exist (or no socketcan at all) fails to open
    with pytest.raises(BusError, match="bus leg1 \\(socketcan:wheelleg_no_such_if\\): cannot open"):
        open_bus("leg1", "socketcan", "wheelleg_no_such_if", 1_000_000)
