"""The plant in real time, its CAN buses served over loopback TCP in the socketcand protocol.

`wheelleg plant-serve` runs the simulated plant (the single-leg rig, or the whole robot) as a
separate process and exposes each of its buses (leg0..leg3, body) to other processes through
python-can's stock `socketcand` interface, so that `wheelleg deploy` (or any python-can program)
talks to it exactly as it would talk to a real socketcand daemon in front of a real bus:

    wheelleg deploy --bus leg0=socketcand:127.0.0.1:PORT      # channel "leg0" on that server

Protocol (the server side of `can/interfaces/socketcand/socketcand.py`, rawmode only): on
connect the server says ``< hi >``; the client sends ``< open CHANNEL >`` (a bus name) and gets
``< ok >`` (``< error ... >`` for an unknown bus), then ``< rawmode >`` → ``< ok >``. After that the
client sends ``< send ID DLC B0 B1 ... >`` (hex) and receives ``< frame ID SECONDS.USEC HEXDATA >``.
One TCP port serves every bus; each connection opens one bus; several connections may open the
same bus (a sniffer): a frame one client sends reaches the plant's devices and every other
client on that bus, as on a real CAN bus. Frame time stamps are plant time (s since start).

The python-can client reads its handshake replies with one ``recv`` and compares them verbatim,
so no frame may follow ``< ok >`` in the same read: frames for a new connection are held back
(dropped, as a node that joins a bus late never sees older frames) until it sends its first
frame or `HANDSHAKE_GRACE_NS` has passed.

Only the loopback address is served (`LOOPBACK`); anything else is refused, nothing leaves the
machine. No discovery beacon is sent.

Real-time pacing: plant time is the monotonic time since start. Each pass of the loop advances
the plant to the last substep boundary not after now (`advance_to`), lets the `PlantGateway`
act on the frames received (SYNC answered by sampling the plant now, commands applied from their
receive time) and send what is due, then waits on the sockets until the next substep boundary.
A received SYNC therefore is answered within one substep's compute. If the plant computes
slower than real time it falls behind; `lag_max_ms` in the status says by how much, and beyond
`MAX_LAG_NS` the plant's time base slips (`slips`, `slipped_s`): a starved plant runs slower than
real time rather than in bursts. Received frames are stamped with plant time, so a command takes
effect at the plant's next substep whatever the lag.
"""

from __future__ import annotations

import contextlib
import json
import os
import select
import socket
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from hal.codec import Protocol
from hal.errors import BusError, WheellegError

LOOPBACK = "127.0.0.1"
HANDSHAKE_GRACE_NS = 1_000_000_000
"""How long frames are held back from a new connection that has not sent a frame yet, ns."""
_QUICKACK = getattr(socket, "TCP_QUICKACK", None)
MAX_LAG_NS = 20_000_000
"""A plant this far behind real time slips its time base (counted) instead of catching up."""
MAX_CATCHUP_SUBSTEPS = 4
"""Substeps a plant that fell behind real time integrates before it looks at its sockets again."""
MAX_OUTBUF = 1 << 20
"""A client that lets this many bytes pile up unread is disconnected (it is not reading)."""


class ServeError(WheellegError, OSError):
    """The server cannot be set up (address refused, port in use)."""


def check_loopback(host: str) -> str:
    """`host` if it is the loopback address 127.0.0.1; anything else is refused (one line)."""
    if host != LOOPBACK:
        raise ServeError(
            f"refusing to serve on '{host}': plant-serve binds the loopback address {LOOPBACK} only"
        )
    return host


# -- the socketcand text protocol ------------------------------------------------------------
def format_frame(msg: can.Message, t_ns: int) -> bytes:
    """``< frame ID SECONDS.USEC HEXDATA >`` for `msg`, stamped `t_ns` (ns)."""
    ident = f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"
    data = bytes(msg.data[: msg.dlc]).hex().upper()
    sec, usec = t_ns // 1_000_000_000, t_ns % 1_000_000_000 // 1000
    return f"< frame {ident} {sec}.{usec:06d} {data} >".encode()


def parse_send(command: str) -> can.Message:
    """A `can.Message` from ``send ID DLC B0 ...`` (the text inside ``< >``); ValueError if bad."""
    parts = command.split()
    if len(parts) < 3 or parts[0] != "send":
        raise ValueError(f"not a send command: {command!r}")
    ident, dlc = parts[1], int(parts[2], 16)
    data = bytes(int(b, 16) for b in parts[3:])
    if dlc != len(data) or dlc > 8:
        raise ValueError(f"DLC {dlc} does not match {len(data)} data bytes")
    return can.Message(arbitration_id=int(ident, 16), is_extended_id=len(ident) > 3, dlc=dlc,
                       data=data, is_rx=True)


def split_commands(buffer: bytes) -> tuple[list[str], bytes]:
    """Complete ``< ... >`` commands in `buffer` (text inside the brackets) and the rest."""
    out = []
    while True:
        start = buffer.find(b"<")
        if start < 0:
            return out, b""
        end = buffer.find(b">", start)
        if end < 0:
            return out, buffer[start:]
        out.append(buffer[start + 1 : end].decode("ascii", "replace").strip())
        buffer = buffer[end + 1 :]


# -- the server ------------------------------------------------------------------------------
@dataclass
class _Client:
    sock: socket.socket
    peer: str
    channel: str | None = None
    raw: bool = False
    hold_until_ns: int = 0
    inbuf: bytes = b""
    outbuf: bytearray = field(default_factory=bytearray)


class ServerBus(can.BusABC):
    """The plant side of one served bus: what `PlantGateway` sends goes to the TCP clients."""

    def __init__(self, name: str, server: SocketcandServer) -> None:
        self.name = name
        self._server = server
        self.inbox: deque[can.Message] = deque()
        super().__init__(channel=name)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._server.broadcast(self.name, msg, round(msg.timestamp * 1e9), None)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        return self.inbox.popleft() if self.inbox else None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.recv(), False


class SocketcandServer:
    """A socketcand-protocol TCP server for a set of bus names, on 127.0.0.1 (single-threaded).

    `poll(timeout_s)` waits for socket activity and handles it: new connections, commands,
    frames from clients (stamped `stamp_ns()`, the plant's time, queued on the `ServerBus` of
    their channel and copied to the channel's other clients; `on_frame(bus, msg)` is told of
    each). `flush()` writes what is queued for the clients.
    """

    def __init__(
        self,
        names: tuple[str, ...],
        stamp_ns: Callable[[], int],
        host: str = LOOPBACK,
        port: int = 0,
        on_frame: Callable[[str, can.Message], None] | None = None,
    ) -> None:
        check_loopback(host)
        self.names = names
        self._stamp = stamp_ns
        self._now = time.monotonic_ns  # handshake grace only
        self._on_frame = on_frame
        self._listen = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self._listen.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._listen.bind((host, port))
        except OSError as e:
            self._listen.close()
            raise ServeError(f"cannot listen on {host}:{port}: {e.strerror}") from None
        self._listen.listen(16)
        self._listen.setblocking(False)
        self.host, self.port = self._listen.getsockname()[:2]
        self.buses = {n: ServerBus(n, self) for n in names}
        self.clients: list[_Client] = []
        self.frames_in = dict.fromkeys(names, 0)
        self.frames_out = dict.fromkeys(names, 0)
        self.protocol_errors = 0
        self.connections = 0

    def address(self) -> str:
        return f"{self.host}:{self.port}"

    def clients_on(self, name: str) -> int:
        return sum(1 for c in self.clients if c.channel == name and c.raw)

    # -- io -------------------------------------------------------------------------------
    def poll(self, timeout_s: float) -> None:
        socks = [self._listen, *(c.sock for c in self.clients)]
        ready, _, _ = select.select(socks, [], [], max(0.0, timeout_s))
        for s in ready:
            if s is self._listen:
                self._accept()
            else:
                client = next((c for c in self.clients if c.sock is s), None)
                if client is not None:
                    self._read(client)

    def flush(self) -> None:
        for c in list(self.clients):
            if not c.outbuf:
                continue
            try:
                n = c.sock.send(c.outbuf)
            except BlockingIOError:
                n = 0
            except OSError:
                self._drop(c)
                continue
            del c.outbuf[:n]
            if len(c.outbuf) > MAX_OUTBUF:
                self._drop(c)

    def broadcast(self, name: str, msg: can.Message, t_ns: int, origin: _Client | None) -> None:
        """Queue `msg` for every ready client of bus `name` except `origin`."""
        line = None
        now = self._now()
        for c in self.clients:
            if c is origin or c.channel != name or not c.raw or now < c.hold_until_ns:
                continue
            line = line or format_frame(msg, t_ns)
            c.outbuf += line
            self.frames_out[name] += 1

    def close(self) -> None:
        for c in list(self.clients):
            self._drop(c)
        self._listen.close()
        for b in self.buses.values():
            b.shutdown()

    # -- internals ------------------------------------------------------------------------
    def _accept(self) -> None:
        try:
            sock, peer = self._listen.accept()
        except BlockingIOError:
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        c = _Client(sock, f"{peer[0]}:{peer[1]}")
        self.clients.append(c)
        self.connections += 1
        c.outbuf += b"< hi >"
        self.flush()

    def _drop(self, c: _Client) -> None:
        if c in self.clients:
            self.clients.remove(c)
        with contextlib.suppress(OSError):
            c.sock.close()

    def _reply(self, c: _Client, text: str) -> None:
        c.outbuf += text.encode()
        self.flush()  # a handshake reply must travel alone (see the module docstring)

    def _read(self, c: _Client) -> None:
        try:
            data = c.sock.recv(65536)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if not data:
            self._drop(c)
            return
        if _QUICKACK is not None:
            # ack at once: a client with Nagle on (python-can's default) holds its next small
            # frame until this ack, and Linux's delayed ack would make that ~40 ms
            with contextlib.suppress(OSError):
                c.sock.setsockopt(socket.IPPROTO_TCP, _QUICKACK, 1)
        commands, c.inbuf = split_commands(c.inbuf + data)
        for cmd in commands:
            self._command(c, cmd)

    def _command(self, c: _Client, cmd: str) -> None:
        if c.raw and cmd.startswith("send "):
            try:
                msg = parse_send(cmd)
            except ValueError:
                self.protocol_errors += 1
                return
            now = self._stamp()
            msg.timestamp = now / 1e9
            c.hold_until_ns = 0  # it is past its handshake: frames may flow
            name = c.channel
            self.frames_in[name] += 1
            self.buses[name].inbox.append(msg)
            if self._on_frame is not None:
                self._on_frame(name, msg)
            self.broadcast(name, msg, now, c)
        elif cmd.startswith("open ") and c.channel is None:
            name = cmd[5:].strip()
            if name in self.buses:
                c.channel = name
                self._reply(c, "< ok >")
            else:
                self._reply(c, f"< error no bus '{name}' (served: {', '.join(self.names)}) >")
        elif cmd == "rawmode" and c.channel is not None:
            c.raw = True
            c.hold_until_ns = self._now() + HANDSHAKE_GRACE_NS
            self._reply(c, "< ok >")
        else:
            self.protocol_errors += 1
            self._reply(c, "< error unsupported command >")


# -- what the drives were told ---------------------------------------------------------------
class DriveMonitor:
    """Decodes the RPDO commands reaching the plant: last drive mode per strut, frame counts."""

    def __init__(self, protocol: Protocol, n_legs: int) -> None:
        self._rpdo = {}
        for n in protocol.cylinders:
            c = protocol.node_message(n, "RPDO")
            self._rpdo[c.frame_id] = (n.strut, c)
        self.last_modes = {f"leg{i}": [-1] * 6 for i in range(n_legs)}
        self.brake_frames = dict.fromkeys(self.last_modes, 0)
        self.force_frames = dict.fromkeys(self.last_modes, 0)
        self.brake_since_force = dict.fromkeys(self.last_modes, 0)

    def on_frame(self, bus: str, msg: can.Message) -> None:
        entry = self._rpdo.get(msg.arbitration_id)
        if entry is None or bus not in self.last_modes or msg.is_extended_id:
            return
        strut, codec = entry
        if len(msg.data) != codec.dlc or not codec.crc_ok(msg.data):
            return
        (mode, _force), _bad = codec.decode_payload(msg.data)
        mode = int(mode)
        self.last_modes[bus][strut] = mode
        if mode == 0:
            self.brake_frames[bus] += 1
            self.brake_since_force[bus] += 1
        else:
            self.force_frames[bus] += 1
            self.brake_since_force[bus] = 0

    def as_dict(self) -> dict[str, Any]:
        return {
            b: {
                "last_modes": list(self.last_modes[b]),
                "brake_frames": self.brake_frames[b],
                "force_frames": self.force_frames[b],
                "brake_frames_since_force": self.brake_since_force[b],
            }
            for b in self.last_modes
        }


# -- the status file, written beside the loop ------------------------------------------------
class StatusFile:
    """Writes the latest status snapshot to `path` as JSON, atomically, from its own thread.

    Why a thread: replacing a file can block in the kernel for tens of milliseconds (ext4 flushes
    the new file's data before a rename over an existing one commits; seen 18 ms on an idle
    machine, more on a busy disk), and the real-time loop must not stall that long. The thread
    spends its time in system calls, which release the GIL. `submit` only hands over a dict; a
    write error is raised by the next `submit` (or `close`) in the caller's thread.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        self._cv = threading.Condition()
        self._latest: dict[str, Any] | None = None
        self._closing = False
        self._error: BusError | None = None
        self._thread = threading.Thread(target=self._run, name="status-file", daemon=True)
        self._thread.start()

    def submit(self, status: dict[str, Any]) -> None:
        """Queue `status` (replacing an unwritten older one); raise an earlier write's error."""
        self._raise()
        with self._cv:
            self._latest = status
            self._cv.notify()

    def close(self, final: dict[str, Any] | None = None) -> None:
        """Write `final` (if given) and everything pending, stop the thread, raise an error."""
        with self._cv:
            if final is not None:
                self._latest = final
            self._closing = True
            self._cv.notify()
        self._thread.join()
        self._raise()

    def _raise(self) -> None:
        if self._error is not None:
            e, self._error = self._error, None
            raise e

    def _run(self) -> None:
        while True:
            with self._cv:
                while self._latest is None and not self._closing:
                    self._cv.wait()
                status, self._latest = self._latest, None
                closing = self._closing
            if status is not None:
                try:
                    write_json_atomically(self.path, status)
                except BusError as e:
                    self._error = e
            if closing and self._latest is None:
                return


def write_json_atomically(path: Path, obj: dict[str, Any]) -> None:
    """Write `obj` as JSON to `path` through a temporary file and a rename (never half a file)."""
    tmp = path.with_name(f"{path.name}.{os.getpid()}.tmp")  # two servers never share one
    try:
        tmp.write_text(json.dumps(obj))
        os.replace(tmp, path)
    except OSError as e:
        raise BusError(f"status file {path}: {e.strerror}") from e


# -- the plant, paced in real time -----------------------------------------------------------
class PlantServer:
    """Plant + its CAN devices (`PlantGateway`) + the socketcand server, on the monotonic clock.

    `make_gateway(buses)` builds the `PlantGateway` on the server's buses (so this module needs
    no plant construction details). `run(duration_ns, should_stop)` serves until either.
    """

    def __init__(
        self,
        plant: Any,
        protocol: Protocol,
        make_gateway: Callable[[Mapping[str, can.BusABC]], Any],
        *,
        host: str = LOOPBACK,
        port: int = 0,
        status_path: Path | None = None,
        status_period_ns: int = 100_000_000,
        label: str = "rig",
    ) -> None:
        self.plant = plant
        self.label = label
        names = tuple(f"leg{i}" for i in range(plant.n_legs))
        if plant.sample_imu() is not None:
            names += ("body",)
        self._t0 = time.monotonic_ns()
        self.monitor = DriveMonitor(protocol, plant.n_legs)
        self.server = SocketcandServer(names, lambda: self.plant.t_ns, host, port,
                                       self.monitor.on_frame)
        try:
            self.gateway = make_gateway(self.server.buses)
        except Exception:
            self.server.close()
            raise
        self.status_path = status_path
        self._status_file: StatusFile | None = None  # the writer thread, while `run` runs
        self._status_period = status_period_ns
        self.lag_max_ns = 0
        self.slips = 0
        self.slipped_ns = 0
        self.stop_reason = ""

    def now_ns(self) -> int:
        """Plant time: monotonic ns since the server started."""
        return time.monotonic_ns() - self._t0

    def mapping(self) -> dict[str, str]:
        """Bus name → the `--bus` value that reaches it."""
        return {n: f"socketcand:{self.server.address()}" for n in self.server.names}

    def step(self, max_wait_ns: int) -> None:
        """One pass: advance the plant towards now, service the devices, flush, wait for sockets.

        A pass advances at most `MAX_CATCHUP_SUBSTEPS`, so that a plant running behind (the
        machine was busy) still answers a SYNC within about a millisecond, from its state then.
        """
        plant, sub = self.plant, self.plant.substep_ns
        now = self.now_ns()
        lag = now - plant.t_ns
        if lag > MAX_LAG_NS:
            # starved (a busy machine): slip the time base rather than rush the physics through
            # a burst; the protocol never sees it (frames carry plant time)
            self._t0 += lag - sub
            self.slips += 1
            self.slipped_ns += lag - sub
            now = self.now_ns()
        target = min(now - now % sub, plant.t_ns + MAX_CATCHUP_SUBSTEPS * sub)
        if target > plant.t_ns:
            plant.advance_to(target)
        self.lag_max_ns = max(self.lag_max_ns, self.now_ns() - plant.t_ns - sub)
        self.gateway.service(plant.t_ns)
        self.server.flush()
        wait = min(max_wait_ns, plant.t_ns + sub - self.now_ns())
        self.server.poll(max(0, wait) * 1e-9)
        # answer what just arrived (a SYNC) at once, at the plant's current state
        self.gateway.service(plant.t_ns)
        self.server.flush()

    def run(self, duration_ns: int | None, should_stop: Callable[[], str | None]) -> str:
        """Serve until `duration_ns` of plant time or `should_stop()` gives a reason; return it."""
        self._t0 = time.monotonic_ns() - self.plant.t_ns  # plant time starts now
        next_status = 0
        reason = None
        if self.status_path is not None and self._status_file is None:
            self._status_file = StatusFile(self.status_path)
        while reason is None:
            self.step(self._status_period)
            now = self.now_ns()
            if self._status_file is not None and now >= next_status:
                self._status_file.submit(self.status())
                next_status = now + self._status_period
            reason = should_stop()
            if reason is None and duration_ns is not None and self.plant.t_ns >= duration_ns:
                reason = "duration elapsed"
        self.stop_reason = reason
        return reason

    def status(self) -> dict[str, Any]:
        s = self.server
        return {
            "plant": self.label,
            "address": s.address(),
            "t_s": self.plant.t_ns * 1e-9,
            "lag_max_ms": max(0, self.lag_max_ns) * 1e-6,
            "slips": self.slips,
            "slipped_s": self.slipped_ns * 1e-9,
            "connections": s.connections,
            "clients": {n: s.clients_on(n) for n in s.names},
            "frames_from_clients": dict(s.frames_in),
            "frames_to_clients": dict(s.frames_out),
            "protocol_errors": s.protocol_errors,
            "drives": self.monitor.as_dict(),
            "stopped": bool(self.stop_reason),
            "stop_reason": self.stop_reason,
        }

    def write_status(self) -> None:
        """Write `status()` to the status file now, after what the writer thread had pending."""
        if self.status_path is None:
            return
        if self._status_file is not None:
            writer, self._status_file = self._status_file, None
            writer.close()
        write_json_atomically(self.status_path, self.status())

    def close(self) -> None:
        if self._status_file is not None:
            with contextlib.suppress(BusError):
                self._status_file.close()
            self._status_file = None
        self.server.close()
