"""tools/harness.py: the in-process backends give one message stream, and the bus_wrapper hook."""

from __future__ import annotations

import can
import pytest

from hal.bus import SIM_INTERFACES
from hal.timeline import INTERFRAME_BITS, frame_bits
from tools.harness import FIRMWARE_END, PLANT_END, BusNetwork
from tools.lockstep_runner import RunRequest, run_scenario
from tools.logtools.compare import first_difference


@pytest.mark.parametrize(("scenario", "duration"), [("leg-bezier", 0.3), ("speed-bumps", 0.12)])
def test_lockstep_and_virtual_backends_give_the_same_message_stream(tmp_path, scenario, duration):
    # every scenario test run on the default backend therefore holds on python-can's virtual
    logs = []
    for interface in SIM_INTERFACES:
        req = RunRequest(scenario=scenario, duration_s=duration, out=tmp_path / f"{interface}.mcap",
                         overrides=(f"hal.bus.interface={interface}",))
        logs.append(run_scenario(req).log_path)
    diff, compared, _ = first_difference(*logs)
    assert diff is None, diff
    assert compared > 500


class _Counting(can.BusABC):
    """A pass-through proxy, the shape a fault injector takes."""

    def __init__(self, inner: can.BusABC, log: list) -> None:
        self.inner, self.log = inner, log
        super().__init__(channel=f"proxy:{inner.channel_info}")

    def send(self, msg, timeout=None):
        self.log.append(("send", msg.arbitration_id))
        self.inner.send(msg)

    def _recv_internal(self, timeout):
        msg = self.inner.recv(0)
        if msg is not None:
            self.log.append(("recv", msg.arbitration_id))
        return msg, True

    def shutdown(self):
        super().shutdown()
        self.inner.shutdown()


@pytest.mark.parametrize("interface", SIM_INTERFACES)
def test_the_bus_wrapper_sits_between_every_bus_and_both_its_ends(interface):
    calls, log = [], []

    def wrap(name, end, bus, timeline):
        calls.append((name, end, timeline))
        return _Counting(bus, log)

    net = BusNetwork.open(("leg0", "body"), 1_000_000, interface, bus_wrapper=wrap)
    try:
        assert [(n, e) for n, e, _ in calls] == [
            ("leg0", FIRMWARE_END), ("leg0", PLANT_END), ("body", FIRMWARE_END), ("body", PLANT_END)
        ]
        assert calls[0][2] is net.timelines["leg0"] is calls[1][2]  # both ends share the wire
        net.timelines["leg0"].stamp_and_send(
            net.firmware["leg0"], [can.Message(arbitration_id=0x80, is_extended_id=False)], 0
        )
        got = net.plant["leg0"].recv(0)
        wire_s = (frame_bits(0) - INTERFRAME_BITS) * 1e-6  # a SYNC at 1 Mbit/s
        assert got.arbitration_id == 0x80 and got.timestamp == pytest.approx(wire_s)
        assert log == [("send", 0x80), ("recv", 0x80)]
        assert net.plant["body"].recv(0) is None
    finally:
        net.shutdown()
    assert all(b._is_shutdown for b in net.raw)


def test_the_default_backend_is_hal_toml_s():
    net = BusNetwork.open(("leg0",), 1_000_000)
    try:
        assert net.interface == "lockstep"
        assert type(net.raw[0]).__name__ == "LockstepBus"
    finally:
        net.shutdown()


def test_no_frame_is_put_on_the_wire_inside_a_firmware_phase(tmp_path, monkeypatch):
    # the firmware's sends only enqueue; the harness stamps them after the phase
    from firmware.app import Firmware
    from hal.timeline import BusTimeline

    in_phase, inside, outside = [False], [], []
    run_phase, stamp = Firmware.run_phase, BusTimeline.stamp_and_send

    def timed_phase(self, *a, **k):
        in_phase[0] = True
        try:
            return run_phase(self, *a, **k)
        finally:
            in_phase[0] = False

    def watched_stamp(self, bus, messages, earliest_ns):
        (inside if in_phase[0] else outside).extend(m.arbitration_id for m in messages)
        return stamp(self, bus, messages, earliest_ns)

    monkeypatch.setattr(Firmware, "run_phase", timed_phase)
    monkeypatch.setattr(BusTimeline, "stamp_and_send", watched_stamp)
    run_scenario(RunRequest(scenario="speed-bumps", duration_s=0.03, out=tmp_path / "a.mcap"))
    assert inside == []
    assert 0x80 in outside and len(outside) > 100  # the firmware's SYNCs did reach the wire
