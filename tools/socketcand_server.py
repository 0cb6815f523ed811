"""The server side of python-can's `socketcand` interface, rawmode only, on 127.0.0.1.

Protocol (`can/interfaces/socketcand/socketcand.py`): on connect the server says ``< hi >``; the
client sends ``< open CHANNEL >`` (a bus name) and gets ``< ok >`` (``< error ... >`` for an
unknown bus), then ``< rawmode >`` → ``< ok >``. After that the client sends ``< send ID DLC B0 B1
... >`` (hex) and receives ``< frame ID SECONDS.USEC HEXDATA >``. One TCP port serves every bus;
each connection opens one bus; several connections may open the same bus (a sniffer): a frame
one client sends reaches the plant's devices and every other client on that bus, as on a real
CAN bus.

The python-can client reads its handshake replies with one ``recv`` and compares them verbatim,
so no frame may follow ``< ok >`` in the same read: frames for a new connection are held back
(dropped, as a node that joins a bus late never sees older frames) until it sends its first
frame or `HANDSHAKE_GRACE_NS` has passed.

A misbehaving client costs the plant nothing it cannot afford: at most `MAX_CLIENTS`
connections (more are told so and closed); an unfinished command longer than
`MAX_COMMAND_BYTES` (a frame without its closing ``>``), a malformed or unsupported command, or
more than `MAX_OUTBUF` bytes left unread is answered with ``< error ... >`` where possible and
the client dropped (counted in `protocol_errors` / `dropped`).

Only the loopback address is served (`LOOPBACK`); anything else is refused, nothing leaves the
machine. No discovery beacon is sent.
"""

from __future__ import annotations

import contextlib
import select
import socket
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import can

from hal.errors import WheellegError

LOOPBACK = "127.0.0.1"
HANDSHAKE_GRACE_NS = 1_000_000_000
"""How long frames are held back from a new connection that has not sent a frame yet, ns."""
_QUICKACK = getattr(socket, "TCP_QUICKACK", None)
MAX_OUTBUF = 1 << 20
"""A client that lets this many bytes pile up unread is disconnected (it is not reading)."""
MAX_COMMAND_BYTES = 256
"""Longest command accepted (a `send` of 8 bytes is ~40): more without a `>` drops the client."""
MAX_CLIENTS = 16
"""Connections served at once (five buses, a sniffer each, and room to spare)."""
RECV_BYTES = 65536
"""Bytes read from one client per wake-up."""
LISTEN_BACKLOG = 16


class ServeError(WheellegError, OSError):
    """The server cannot be set up (address refused, port in use)."""


def check_loopback(host: str) -> str:
    """`host` if it is the loopback address 127.0.0.1; anything else is refused (one line)."""
    if host != LOOPBACK:
        raise ServeError(
            f"refusing to serve on '{host}': plant-serve binds the loopback address {LOOPBACK} only"
        )
    return host


# -- the text protocol -----------------------------------------------------------------------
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
    can_id = int(ident, 16)
    if can_id < 0 or can_id >= 1 << 29:
        raise ValueError(f"identifier {ident} out of range")
    return can.Message(arbitration_id=can_id, is_extended_id=len(ident) > 3, dlc=dlc,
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
    """The plant side of one served bus: what the plant's devices send goes to the TCP clients."""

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
        self._listen.listen(LISTEN_BACKLOG)
        self._listen.setblocking(False)
        self.host, self.port = self._listen.getsockname()[:2]
        self.buses = {n: ServerBus(n, self) for n in names}
        self.clients: list[_Client] = []
        self.frames_in = dict.fromkeys(names, 0)
        self.frames_out = dict.fromkeys(names, 0)
        self.protocol_errors = 0
        self.connections = 0
        self.refused = 0  # connections beyond MAX_CLIENTS
        self.dropped = 0  # clients dropped for misbehaving
        self.bytes_in = 0  # bytes read from all clients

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
                self._drop(c, misbehaved=True)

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
        if len(self.clients) >= MAX_CLIENTS:
            self.refused += 1
            with contextlib.suppress(OSError):
                sock.send(f"< error at most {MAX_CLIENTS} clients >".encode())
            sock.close()
            return
        sock.setblocking(False)
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        c = _Client(sock, f"{peer[0]}:{peer[1]}")
        self.clients.append(c)
        self.connections += 1
        c.outbuf += b"< hi >"
        self.flush()

    def _drop(self, c: _Client, *, misbehaved: bool = False) -> None:
        if c in self.clients:
            self.clients.remove(c)
            self.dropped += misbehaved
        with contextlib.suppress(OSError):
            c.sock.close()

    def _reject(self, c: _Client, problem: str) -> None:
        """Tell the client what was wrong (best effort), then drop it."""
        self.protocol_errors += 1
        with contextlib.suppress(OSError):
            c.sock.send(f"< error {problem} >".encode())
        self._drop(c, misbehaved=True)

    def _reply(self, c: _Client, text: str) -> None:
        c.outbuf += text.encode()
        self.flush()  # a handshake reply must travel alone (see the module docstring)

    def _read(self, c: _Client) -> None:
        try:
            data = c.sock.recv(RECV_BYTES)
        except BlockingIOError:
            return
        except OSError:
            data = b""
        if not data:
            self._drop(c)
            return
        self.bytes_in += len(data)
        if _QUICKACK is not None:
            # ack at once: a client with Nagle on (python-can's default) holds its next small
            # frame until this ack, and Linux's delayed ack would make that ~40 ms
            with contextlib.suppress(OSError):
                c.sock.setsockopt(socket.IPPROTO_TCP, _QUICKACK, 1)
        commands, c.inbuf = split_commands(c.inbuf + data)
        for cmd in commands:
            if c not in self.clients or not self._command(c, cmd):
                return
        if len(c.inbuf) > MAX_COMMAND_BYTES:
            self._reject(c, f"command longer than {MAX_COMMAND_BYTES} bytes")

    def _command(self, c: _Client, cmd: str) -> bool:
        """Act on one command; False if it was refused (and the client dropped)."""
        if len(cmd) > MAX_COMMAND_BYTES:
            self._reject(c, f"command longer than {MAX_COMMAND_BYTES} bytes")
            return False
        if c.raw and cmd.startswith("send "):
            try:
                msg = parse_send(cmd)
            except ValueError as e:
                self._reject(c, f"malformed send: {e}")
                return False
            self._frame(c, msg)
        elif cmd.startswith("open ") and c.channel is None:
            name = cmd[5:].strip()
            if name not in self.buses:
                self._reject(c, f"no bus '{name}' (served: {', '.join(self.names)})")
                return False
            c.channel = name
            self._reply(c, "< ok >")
        elif cmd == "rawmode" and c.channel is not None:
            c.raw = True
            c.hold_until_ns = self._now() + HANDSHAKE_GRACE_NS
            self._reply(c, "< ok >")
        else:
            self._reject(c, "unsupported command")
            return False
        return True

    def _frame(self, c: _Client, msg: can.Message) -> None:
        now = self._stamp()
        msg.timestamp = now / 1e9
        c.hold_until_ns = 0  # it is past its handshake: frames may flow
        name = c.channel
        self.frames_in[name] += 1
        self.buses[name].inbox.append(msg)
        if self._on_frame is not None:
            self._on_frame(name, msg)
        self.broadcast(name, msg, now, c)
