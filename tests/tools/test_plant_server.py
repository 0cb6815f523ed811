"""tools/plant_server.py, tools/socketcand_server.py: the plant served, to python-can's client."""

from __future__ import annotations

import json
import socket
import threading
import time

import can
import pytest
from can.interfaces.socketcand.socketcand import (
    convert_ascii_message_to_can_message,
    convert_can_message_to_ascii_message,
)

from hal.codec import load_protocol
from hal.errors import BusError
from hal.hal_config import load_hal_config
from hal.tx import MODE_BRAKE, MODE_FORCE, Actuator, SyncSender
from plant.devices import PlantGateway
from plant.params import load_robot
from plant.robot import make_rig
from tools.cli import main
from tools.plant_server import PlantServer
from tools.socketcand_server import (
    ServeError,
    check_loopback,
    format_frame,
    parse_send,
    split_commands,
)
from tools.status_file import StatusFile

PROTOCOL = load_protocol()
TPDO_IDS = {PROTOCOL.node_message(n, "TPDO").frame_id for n in PROTOCOL.cylinders}


# -- the text protocol, checked against the python-can client's own converters ---------------
@pytest.mark.parametrize("data", [b"", b"\x01", bytes(range(8))])
def test_send_command_of_the_client_parses_back_to_the_same_frame(data):
    msg = can.Message(arbitration_id=0x201, is_extended_id=False, dlc=len(data), data=data)
    text = convert_can_message_to_ascii_message(msg)
    (cmd,), rest = split_commands(text.encode())
    back = parse_send(cmd)
    assert rest == b""
    assert (back.arbitration_id, back.dlc, bytes(back.data), back.is_extended_id) == (
        0x201, len(data), data, False)


def test_extended_ids_keep_their_width_both_ways():
    msg = can.Message(arbitration_id=0x1ABCDE, is_extended_id=True, data=b"\xff")
    back = parse_send(split_commands(convert_can_message_to_ascii_message(msg).encode())[0][0])
    assert back.is_extended_id and back.arbitration_id == 0x1ABCDE
    client = convert_ascii_message_to_can_message(format_frame(msg, 5).decode())
    assert client.is_extended_id and client.arbitration_id == 0x1ABCDE


@pytest.mark.parametrize("data", [b"", b"\x00\x10", bytes(range(8))])
def test_frames_the_server_formats_are_what_the_client_parses(data):
    msg = can.Message(arbitration_id=0x181, is_extended_id=False, dlc=len(data), data=data)
    got = convert_ascii_message_to_can_message(format_frame(msg, 12_345_678_901).decode())
    assert got is not None
    assert (got.arbitration_id, bytes(got.data), got.is_extended_id) == (0x181, data, False)
    assert got.timestamp == pytest.approx(12.345678)


def test_split_commands_keeps_an_incomplete_tail_for_the_next_read():
    cmds, rest = split_commands(b"< send 080 0  >< send 201 4 1 2")
    assert cmds == ["send 080 0"] and rest == b"< send 201 4 1 2"
    cmds, rest = split_commands(rest + b" 3 4 >")
    assert cmds == ["send 201 4 1 2 3 4"] and rest == b""


def test_a_send_whose_dlc_disagrees_with_its_bytes_is_refused():
    with pytest.raises(ValueError, match="DLC"):
        parse_send("send 201 4 1 2")


@pytest.mark.parametrize("host", ["0.0.0.0", "192.168.1.5", "::1", "localhost"])
def test_only_the_loopback_address_is_served(host):
    with pytest.raises(ServeError, match="loopback"):
        check_loopback(host)


def test_plant_serve_refuses_a_public_bind_address_in_one_line(capsys):
    assert main(["plant-serve", "--host", "0.0.0.0", "--port", "0"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("wheelleg plant-serve: error:") and err.count("\n") == 1
    assert "127.0.0.1" in err


# -- the server with the real rig, in a thread, and python-can clients -----------------------
@pytest.fixture
def served_rig():
    hal = load_hal_config(None, [])
    plant = make_rig(load_robot(None, []), 1)
    srv = PlantServer(plant, PROTOCOL, lambda buses: PlantGateway(plant, buses, PROTOCOL, hal),
                      port=0)
    stop: list[str] = []
    th = threading.Thread(target=srv.run, args=(None, lambda: stop[0] if stop else None))
    th.start()
    clients: list[can.BusABC] = []

    def connect(channel: str = "leg0") -> can.BusABC:
        b = can.Bus(interface="socketcand", channel=channel, host="127.0.0.1",
                    port=srv.server.port, tcp_tune=True)
        clients.append(b)
        return b

    yield srv, connect
    stop.append("test over")
    th.join(timeout=5)
    for b in clients:
        b.shutdown()
    srv.close()


def _collect(bus: can.BusABC, want: set[int], timeout_s: float = 2.0) -> list[can.Message]:
    got, end = [], time.monotonic() + timeout_s
    while time.monotonic() < end and not want <= {m.arbitration_id for m in got}:
        m = bus.recv(0.01)
        if m is not None:
            got.append(m)
    return got


def _wait_for(cond, timeout_s: float = 2.0) -> None:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end and not cond():
        time.sleep(0.005)


def test_every_sync_is_answered_with_the_six_tpdos(served_rig):
    srv, connect = served_rig
    bus = connect()
    sync, act = SyncSender(PROTOCOL), Actuator(PROTOCOL)
    for _ in range(3):  # the commands between SYNCs must not hold the next answer back
        sync.send(bus, 0)
        got = _collect(bus, TPDO_IDS)
        assert {m.arbitration_id for m in got} >= TPDO_IDS
        act.write(bus, [0.0] * 6, MODE_BRAKE, 0)
    _wait_for(lambda: srv.server.frames_in["leg0"] >= 21)
    assert srv.server.frames_in["leg0"] == 3 + 18


def test_the_drive_monitor_sees_the_modes_commanded(served_rig):
    srv, connect = served_rig
    bus = connect()
    act = Actuator(PROTOCOL)
    act.write(bus, [10.0] * 6, MODE_FORCE, 0)
    act.write(bus, [0.0] * 6, MODE_BRAKE, 0)
    _wait_for(lambda: srv.monitor.brake_frames["leg0"] >= 6)
    d = srv.status()["drives"]["leg0"]
    assert d["last_modes"] == [0] * 6
    assert d["force_frames"] == 6 and d["brake_frames_since_force"] == 6


def test_a_second_client_on_the_bus_sees_the_first_ones_frames(served_rig):
    srv, connect = served_rig
    a, sniffer = connect(), connect()
    # a new connection gets frames once it has sent one (or after the handshake grace)
    sniffer.send(can.Message(arbitration_id=0x7FF, is_extended_id=False, data=b""))
    _wait_for(lambda: srv.server.frames_in["leg0"] >= 1)
    a.send(can.Message(arbitration_id=0x123, is_extended_id=False, data=b"\x42"))
    got = _collect(sniffer, {0x123})
    assert any(m.arbitration_id == 0x123 and bytes(m.data) == b"\x42" for m in got)


def test_opening_a_bus_the_plant_does_not_have_is_refused(served_rig):
    _srv, connect = served_rig
    with pytest.raises(can.CanError, match="no bus 'leg3'"):
        connect("leg3")


# -- the status file --------------------------------------------------------------------------
def test_the_status_file_holds_the_latest_snapshot_whole(tmp_path):
    path = tmp_path / "plant.json"
    writer = StatusFile(path)
    for k in range(50):
        writer.submit({"k": k, "pad": "x" * 1000})
    writer.close({"k": "final"})
    assert json.loads(path.read_text()) == {"k": "final"}
    assert [p.name for p in tmp_path.iterdir()] == ["plant.json"]  # no temporary left behind


def test_submitting_never_waits_for_a_slow_disk(tmp_path, monkeypatch):
    import tools.status_file as ps

    release = threading.Event()
    written: list[dict] = []

    def slow_write(path, obj):  # a rename stuck in the kernel until the test releases it
        release.wait(10)
        written.append(obj)

    monkeypatch.setattr(ps, "write_json_atomically", slow_write)
    writer = StatusFile(tmp_path / "plant.json")
    writer.submit({"k": 0})
    for k in range(1, 100):  # would block here if submit wrote in the caller's thread
        writer.submit({"k": k})
    assert not release.is_set() and written == []
    release.set()
    writer.close()
    assert written[-1] == {"k": 99} and len(written) <= 3  # older unwritten snapshots dropped


def test_a_status_file_that_cannot_be_written_is_reported_by_the_next_submit(tmp_path):
    writer = StatusFile(tmp_path / "missing" / "plant.json")
    writer.submit({"k": 0})
    with pytest.raises(BusError, match=r"status file .*missing.*plant\.json"):
        for _ in range(1000):  # the writer thread fails soon; a later submit raises it
            writer.submit({"k": 1})
            time.sleep(0.001)
        writer.close()


# -- a misbehaving client ---------------------------------------------------------------------
def _raw_client(port: int, channel: str | None = "leg0") -> socket.socket:
    """A hand-written client past the handshake (hi, open CHANNEL, rawmode)."""
    s = socket.create_connection(("127.0.0.1", port), timeout=5)
    assert _read_until(s, b"< hi >")
    if channel is not None:
        s.sendall(f"< open {channel} >".encode())
        assert _read_until(s, b"< ok >")
        s.sendall(b"< rawmode >")
        assert _read_until(s, b"< ok >")
    return s


def _read_until(s: socket.socket, want: bytes, timeout_s: float = 5.0) -> bytes:
    """What the server sent until `want` was seen or the server closed the connection."""
    got, end = b"", time.monotonic() + timeout_s
    while want not in got and time.monotonic() < end:
        try:
            chunk = s.recv(65536)
        except (TimeoutError, ConnectionResetError):
            break
        if not chunk:
            break
        got += chunk
    return got


def _closed_by_server(s: socket.socket) -> bool:
    try:
        s.settimeout(5)
        while chunk := s.recv(65536):
            del chunk
        return True
    except ConnectionResetError:
        return True
    except TimeoutError:
        return False


@pytest.mark.parametrize("command, answer", [
    (b"< send xyz 1 00 >", b"< error malformed send"),
    (b"< send 123 9 00 >", b"< error malformed send"),
    (b"< bogus >", b"< error unsupported command >"),
])
def test_a_malformed_command_is_answered_with_an_error_and_the_client_dropped(
        served_rig, command, answer):
    srv, _connect = served_rig
    s = _raw_client(srv.server.port)
    try:
        s.sendall(command)
        assert answer in _read_until(s, answer)
        assert _closed_by_server(s)
    finally:
        s.close()
    _wait_for(lambda: srv.server.dropped >= 1)
    assert srv.server.dropped == 1 and srv.server.protocol_errors == 1


def test_a_frame_that_never_ends_is_cut_off_and_the_plant_keeps_its_time(served_rig):
    """A 40 MiB `send` without its closing `>`: the client is dropped after a bounded read (the
    server never reads the rest, so the plant loop spends no time on it), the plant keeps its time
    base, and a well-behaved client on the bus is still answered."""
    from tools.socketcand_server import MAX_COMMAND_BYTES, RECV_BYTES

    srv, connect = served_rig
    good = connect()
    slipped0, t0, w0 = srv.slipped_ns, srv.plant.t_ns, time.monotonic_ns()
    read0 = srv.server.bytes_in
    s = _raw_client(srv.server.port)
    sent = 0
    try:
        s.sendall(b"< send 123 8 ")
        chunk = b"0" * (1 << 20)
        for _ in range(40):
            s.sendall(chunk)
            sent += len(chunk)
    except (BrokenPipeError, ConnectionResetError):
        pass  # the server hung up, as it should
    finally:
        s.close()
    _wait_for(lambda: srv.server.dropped >= 1)
    assert srv.server.dropped == 1 and sent < 40 << 20  # cut off long before the end
    handshake = 64
    assert srv.server.bytes_in - read0 <= MAX_COMMAND_BYTES + RECV_BYTES + handshake
    SyncSender(PROTOCOL).send(good, 0)
    assert {m.arbitration_id for m in _collect(good, TPDO_IDS)} >= TPDO_IDS
    wall, plant = time.monotonic_ns() - w0, srv.plant.t_ns - t0
    # was 11.6 s before the input was bounded; what slips here is the loaded machine's (the rig
    # alone slips ~0.2-0.4 s per second at a load of 8 on two cores)
    assert srv.slipped_ns - slipped0 < 1_000_000_000
    assert plant > wall - 1_000_000_000


def test_clients_beyond_the_cap_are_told_and_refused(served_rig):
    from tools.socketcand_server import MAX_CLIENTS

    srv, _connect = served_rig
    held = [_raw_client(srv.server.port, channel=None) for _ in range(MAX_CLIENTS)]
    try:
        extra = socket.create_connection(("127.0.0.1", srv.server.port), timeout=5)
        assert b"at most" in _read_until(extra, b"clients >")
        assert _closed_by_server(extra)
        extra.close()
        assert srv.server.refused == 1 and len(srv.server.clients) == MAX_CLIENTS
        held.pop().close()  # a slot frees up
        _wait_for(lambda: len(srv.server.clients) < MAX_CLIENTS)
        again = _raw_client(srv.server.port)
        again.close()
    finally:
        for s in held:
            s.close()
