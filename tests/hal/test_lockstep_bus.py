"""hal/lockstep_bus.py: a python-can interface with virtual's message semantics, a controller
state (bus-off, error-passive) and its registration through the `can.interface` entry point."""

import subprocess
import sys
import threading
import time
import tomllib
from pathlib import Path

import can
import pytest

from hal.error_frames import (
    CAN_ERR_BUSOFF,
    CAN_ERR_CRTL,
    CAN_ERR_CRTL_RX_PASSIVE,
    CAN_ERR_RESTARTED,
    controller_state,
)
from hal.lockstep_bus import LockstepBus

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def wire(request):
    buses = []

    def open_(**kw):
        b = LockstepBus(channel=f"lockstep-test-{request.node.name}", **kw)
        buses.append(b)
        return b

    yield open_
    for b in buses:
        b.shutdown()


def _msg(fid=0x181, data=b"\x01\x02", t=0.001):
    return can.Message(arbitration_id=fid, data=data, timestamp=t, is_extended_id=False)


def test_every_other_endpoint_gets_its_own_copy_in_send_order(wire):
    a, b, c = wire(), wire(), wire()
    payload = bytearray(b"\x01\x02")
    sent = _msg(data=payload)
    a.send(sent)
    a.send(_msg(fid=0x182))
    payload[0] = 0xFF  # the sender changes its buffer after sending
    for rx in (b, c):
        first, second = rx.recv(0), rx.recv(0)
        assert (first.arbitration_id, second.arbitration_id) == (0x181, 0x182)
        assert first.data == b"\x01\x02" and first is not sent and first.is_rx
        assert first.channel == a.channel_id and first.timestamp == 0.001
        assert rx.recv(0) is None
    assert b.recv(0) is None and a.recv(0) is None


def test_receive_own_messages_echoes_to_the_sender(wire):
    a, b = wire(receive_own_messages=True), wire()
    a.send(_msg())
    own = a.recv(0)
    assert own is not None and not own.is_rx
    assert b.recv(0).is_rx


def test_filters_are_applied(wire):
    a, b = wire(), wire(can_filters=[{"can_id": 0x182, "can_mask": 0x7FF}])
    a.send(_msg(fid=0x181))
    a.send(_msg(fid=0x182))
    assert b.recv(0).arbitration_id == 0x182
    assert b.recv(0) is None


def test_bus_off_refuses_to_send_receives_nothing_and_reports_an_error_frame(wire):
    a, b = wire(), wire()
    a.send(_msg(t=0.5))
    assert b.recv(0) is not None
    b.state = can.BusState.ERROR
    err = b.recv(0)
    assert err.is_error_frame and err.arbitration_id & CAN_ERR_BUSOFF and err.timestamp == 0.5
    assert controller_state(err) is can.BusState.ERROR
    with pytest.raises(can.CanOperationError, match="bus-off"):
        b.send(_msg())
    a.send(_msg())
    assert b.recv(0) is None and b.dropped == 1
    b.set_state(can.BusState.ACTIVE, 0.75)
    back = b.recv(0)
    assert back.is_error_frame and back.arbitration_id & CAN_ERR_RESTARTED
    assert controller_state(back) is can.BusState.ACTIVE
    a.send(_msg())
    assert b.recv(0) is not None


def test_error_passive_still_communicates_and_is_reported(wire):
    a, b = wire(), wire()
    b.state = can.BusState.PASSIVE
    err = b.recv(0)
    assert err.arbitration_id & CAN_ERR_CRTL and err.data[1] & CAN_ERR_CRTL_RX_PASSIVE
    assert controller_state(err) is can.BusState.PASSIVE
    a.send(_msg())
    b.send(_msg(fid=0x201))
    assert b.recv(0).arbitration_id == 0x181 and a.recv(0).arbitration_id == 0x201
    assert b.state is can.BusState.PASSIVE


def test_a_blocking_recv_wakes_on_a_frame_from_another_thread(wire):
    a, b = wire(), wire()
    threading.Timer(0.05, lambda: a.send(_msg())).start()
    t0 = time.monotonic()
    got = b.recv(timeout=2.0)
    assert got is not None and time.monotonic() - t0 < 1.5
    assert b.recv(timeout=0.01) is None


def test_shutdown_is_safe_twice_and_leaves_the_channel(wire):
    a, b = wire(), wire()
    b.shutdown()
    b.shutdown()
    a.send(_msg())  # nobody listens any more: not an error, as on a real wire
    with pytest.raises(can.CanOperationError):
        b.recv(0)
    configs = LockstepBus._detect_available_configs()
    assert {"interface": "lockstep", "channel": a.channel_id} in configs


def test_the_entry_point_in_pyproject_registers_lockstep_with_python_can(tmp_path):
    # a clean interpreter that only sees the package metadata pyproject.toml declares
    eps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["entry-points"]
    target = eps["can.interface"]["lockstep"]
    dist = tmp_path / "wheelleg_ep_probe-0.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: wheelleg-ep-probe\nVersion: 0\n")
    (dist / "entry_points.txt").write_text(f"[can.interface]\nlockstep = {target}\n")
    probe = (
        "import can\n"
        "a = can.Bus(interface='lockstep', channel='ep')\n"
        "b = can.Bus(interface='lockstep', channel='ep')\n"
        "a.send(can.Message(arbitration_id=5, data=b'x', is_extended_id=False))\n"
        "print(type(a).__module__, b.recv(0).arbitration_id)\n"
        "a.shutdown(); b.shutdown()\n"
    )
    path = f"import sys; sys.path[:0] = {[str(tmp_path), str(ROOT)]!r}\n"
    out = subprocess.run(
        [sys.executable, "-I", "-c", path + probe], capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["hal.lockstep_bus", "5"]


def test_drain_takes_every_pending_frame_in_order_and_applies_filters(wire):
    a, b = wire(), wire(can_filters=[{"can_id": 0x180, "can_mask": 0x7F0}])
    c = wire()
    for fid in (0x181, 0x201, 0x182):
        a.send(_msg(fid=fid))
    assert [m.arbitration_id for m in b.drain()] == [0x181, 0x182]
    assert [m.arbitration_id for m in c.drain()] == [0x181, 0x201, 0x182]
    assert b.drain() == [] and c.recv(0) is None


def _plain(fid, data, t):
    """A frame as the lockstep drivers send it: a reused message given an immutable payload."""
    m = _msg(fid=fid, t=t)
    m.data = data  # python-can's constructor would make it a bytearray
    return m


def test_drain_frames_hands_plain_frames_over_as_tuples_and_the_rest_as_messages(wire):
    a, b = wire(), wire()
    a.send(_plain(0x181, b"\x01\x02", 0.25))
    a.send(can.Message(arbitration_id=0x1ABCDE, data=b"\x03", is_extended_id=True))
    a.send(_msg(fid=0x182, data=bytearray(b"\x04")))  # a mutable payload: copied, as a message
    a.send(can.Message(arbitration_id=0x183, data=b"\x05\x06", dlc=3, is_extended_id=False))
    a.send(can.Message(arbitration_id=0x184, is_remote_frame=True, dlc=2, is_extended_id=False))
    got = b.drain_frames()
    assert got[0] == (0.25, 0x181, b"\x01\x02")
    assert [type(e) for e in got[1:]] == [can.Message] * 4
    assert got[1].is_extended_id and got[2].data == bytearray(b"\x04") and got[3].dlc == 3
    assert got[4].is_remote_frame and b.drain_frames() == []


def test_a_plain_frame_read_with_recv_is_the_message_virtual_would_give(wire):
    a, b = wire(), wire()
    sent = _plain(0x181, b"\x01\x02", 0.5)
    a.send(sent)
    a.send(sent)
    got = b.recv(0)
    assert got.equals(sent, timestamp_delta=None, check_channel=False)
    assert got.timestamp == 0.5 and got.is_rx and got.channel == a.channel_id
    assert (got.dlc, got.is_fd, got.bitrate_switch, got.error_state_indicator) == (
        2, False, False, False)
    assert b.drain()[0].equals(got, timestamp_delta=None)


def test_send_frames_delivers_a_batch_as_sends_would_or_refuses_it_whole(wire):
    a, b, c = wire(), wire(), wire()
    frames = [(0.001, 0x181, b"\x01"), (0.002, 0x182, b"")]
    assert a.send_frames(frames)
    for ts, fid, data in frames:
        msg = can.Message(timestamp=ts, arbitration_id=fid, is_extended_id=False, dlc=len(data))
        msg.data = data  # immutable bytes: a plain frame
        a.send(msg)
    for rx in (b, c):
        assert rx.drain_frames() == frames + frames  # one shared tuple per frame, in order
    assert a.sent == 4
    c.set_state(can.BusState.ERROR, 0.003)
    assert a.send_frames(frames) and b.drain_frames() == frames
    assert c.dropped == 2 and len(c.drain_frames()) == 1  # only its bus-off error frame
    a.set_state(can.BusState.ERROR, 0.004)
    assert not a.send_frames(frames) and not b.drain_frames()  # bus-off: nothing, send raises
    echo = wire(receive_own_messages=True)
    assert not echo.send_frames(frames)  # its own copy is a message: frame by frame
