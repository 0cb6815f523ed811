"""hal/bus.py: in-process buses per run (lockstep and virtual), sim-time stamps preserved."""

import can
import pytest

from hal.bus import SIM_INTERFACES, open_bus, open_sim_pair, sim_channel, timestamp_ns
from hal.errors import BusError


@pytest.mark.parametrize("interface", SIM_INTERFACES)
def test_sim_pair_preserves_sim_time_stamps_to_the_ns(interface):
    a, b = open_sim_pair(f"bus-test-1-{interface}", "leg0", interface)
    try:
        t_ns = 123_456_789_012_345  # ~34 h of sim time
        a.send(
            can.Message(
                arbitration_id=0x181, data=b"\x01", timestamp=t_ns / 1e9, is_extended_id=False
            )
        )
        msg = b.recv(timeout=0)
        assert timestamp_ns(msg) == t_ns and msg.data == b"\x01" and msg.is_rx
        assert a.recv(timeout=0) is None  # no echo of own frames
    finally:
        a.shutdown()
        b.shutdown()


@pytest.mark.parametrize("interface", SIM_INTERFACES)
def test_runs_on_different_channels_never_cross_talk(interface):
    a1, b1 = open_sim_pair("run-A", "leg0", interface)
    a2, b2 = open_sim_pair("run-B", "leg0", interface)
    try:
        a1.send(can.Message(arbitration_id=0x80, dlc=0, is_extended_id=False))
        assert b2.recv(timeout=0) is None
        assert b1.recv(timeout=0) is not None
        assert sim_channel("run-A", "leg0") != sim_channel("run-B", "leg0")
    finally:
        for bus in (a1, b1, a2, b2):
            bus.shutdown()


def test_a_non_sim_interface_is_refused_for_a_sim_pair():
    with pytest.raises(BusError, match="'socketcan' is not one of lockstep, virtual"):
        open_sim_pair("run-C", "leg0", "socketcan")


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


def test_a_lockstep_option_typo_is_a_bus_error():
    with pytest.raises(BusError, match=r"unknown option.*recieve_own"):
        open_bus("leg0", "lockstep", "typo-test", recieve_own_messages=True)
