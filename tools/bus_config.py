"""Where each firmware bus is, for `wheelleg deploy`: `--bus` specs and python-can's own config.

A bus comes from, first match wins:

1. `--bus NAME=SPEC[,KEY=VALUE...]` (repeatable), SPEC per interface:

       socketcand:HOST:PORT[/CHANNEL]   a socketcand server (plant-serve); CHANNEL defaults to NAME
       virtual:CHANNEL                  python-can's in-process virtual bus (tests only)
       INTERFACE:CHANNEL[:BITRATE]      any other python-can interface, e.g. socketcan:can0,
                                        pcan:PCAN_USBBUS1:1000000; BITRATE defaults to hal.toml's

   `,KEY=VALUE` are interface-specific keyword arguments passed through to python-can (kvaser
   `serial=12345`, vector `app_name=CANalyzer`, slcan `tty_baudrate=115200`,
   `receive_own_messages=true`);
2. python-can's configuration (`can.util.load_config` with the bus name as context): `--can-config
   FILE` if given, else its default files (~/can.conf, ...), and the environment (CAN_INTERFACE,
   CAN_CHANNEL, CAN_BITRATE, CAN_CONFIG, each also with a `_NAME` suffix). Every key of the
   section is passed through to the interface as python-can does.

python-can validates the interface name (here, at parse time) and each interface its own keyword
arguments (when the bus opens); wheelleg checks the keys it reads itself (bit rates, ports).
"""

from __future__ import annotations

import configparser
import socket
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from hal.errors import BusError, ConfigError
from tools.assembly import BODY_BUS, LEG_BUSES
from tools.errors import UsageError

BUS_NAMES = (*LEG_BUSES, BODY_BUS)
PROBE_TIMEOUT_S = 2.0
"""How long deploy waits for a socketcand server to accept before saying it is not there."""
_OURS = ("interface", "channel", "bitrate")


@dataclass(frozen=True)
class BusSpec:
    """Where one firmware bus is: python-can interface, channel, bitrate and extra options."""

    name: str
    interface: str
    channel: str
    bitrate: int | None = None
    options: dict[str, Any] = field(default_factory=dict)
    source: str = "--bus"

    def describe(self) -> str:
        if self.interface == "socketcand":
            o = self.options
            return f"socketcand {o['host']}:{o['port']} channel {self.channel}"
        rate = f" at {self.bitrate} bit/s" if self.bitrate else ""
        extra = "".join(f", {k}={v!r}" for k, v in self.options.items())
        return f"{self.interface} {self.channel}{rate}{extra} (from {self.source})"


def _check_interface(where: str, interface: str) -> None:
    if interface not in can.interfaces.VALID_INTERFACES:
        known = ", ".join(sorted(can.interfaces.VALID_INTERFACES))
        raise UsageError(f"{where}: unknown python-can interface '{interface}' (known: {known})")


def _value(text: str) -> Any:
    """A `KEY=VALUE` value as python-can casts its config strings (int, float, bool, text)."""
    return can.util.cast_from_string(text.strip())


def _extras(where: str, items: Sequence[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for item in items:
        k, eq, v = item.partition("=")
        if not eq or not k.strip() or k.strip() in _OURS:
            raise UsageError(f"{where}: '{item}' is not KEY=VALUE (interface, channel and bitrate "
                             f"go in the spec)")
        out[k.strip()] = _value(v)
    return out


def parse_bus_spec(text: str) -> BusSpec:
    """`NAME=SPEC[,KEY=VALUE...]` (module docstring) -> `BusSpec`; one-line `UsageError`."""
    where = f"--bus {text}"
    name, sep, spec = text.partition("=")
    name = name.strip()
    if not sep or not spec:
        raise UsageError(f"{where}: expected NAME=INTERFACE:CHANNEL (e.g. leg0=socketcan:can0)")
    if name not in BUS_NAMES:
        raise UsageError(f"{where}: unknown bus '{name}' (buses: {', '.join(BUS_NAMES)})")
    spec, *extra = spec.split(",")
    interface, _, rest = spec.partition(":")
    _check_interface(where, interface)
    if not rest:
        raise UsageError(f"{where}: no channel after '{interface}:'")
    options = _extras(where, extra)
    if interface == "socketcand":
        addr, _, channel = rest.partition("/")
        host, _, port = addr.rpartition(":")
        if not host or not port.isdigit() or not 0 < int(port) < 65536:
            raise UsageError(
                f"{where}: socketcand takes HOST:PORT[/CHANNEL] (e.g. 127.0.0.1:29536)")
        # tcp_tune: TCP_NODELAY + QUICKACK, or Nagle holds each small frame for an ack
        opts = {"host": host, "port": int(port), "tcp_tune": True, **options}
        return BusSpec(name, interface, channel or name, None, opts)
    channel, bitrate = rest, None
    head, _, tail = rest.rpartition(":")
    if head and tail.isdigit():
        channel, bitrate = head, int(tail)
        if bitrate <= 0:
            raise UsageError(f"{where}: bitrate must be positive")
    return BusSpec(name, interface, channel, bitrate, options)


def check_config_file(path: Path) -> None:
    """A python-can ini file whose sections are `default` or bus names (one line if not)."""
    cp = configparser.ConfigParser(interpolation=None)
    try:
        with open(path, encoding="utf-8") as fh:
            cp.read_file(fh)
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except (OSError, UnicodeDecodeError, configparser.Error) as e:
        first = str(e).splitlines()[0]
        raise ConfigError(f"{path}: not a python-can configuration: {first}") from None
    for section in cp.sections():
        if section not in (*BUS_NAMES, "default"):
            raise ConfigError(f"{path}: section [{section}] is not a bus ({', '.join(BUS_NAMES)})")


def from_python_can(name: str, path: Path | None) -> BusSpec | None:
    """Bus `name` from python-can's configuration (file, environment), or None if it has none."""
    source = str(path) if path is not None else "python-can config"
    where = f"{source}: bus {name}"
    if not _has_interface(name, path):
        return None
    try:
        cfg = dict(can.util.load_config(path=path, context=name))
    except (can.CanInterfaceNotImplementedError, ValueError, TypeError) as e:
        raise UsageError(f"{where}: {str(e).splitlines()[0]}") from None
    interface = cfg.pop("interface", None)
    if not interface:
        return None
    _check_interface(where, interface)
    channel = cfg.pop("channel", name)
    bitrate = cfg.pop("bitrate", None)
    if bitrate is not None and (not isinstance(bitrate, int) or bitrate <= 0):
        raise UsageError(f"{where}: bitrate must be a positive integer (got {bitrate!r})")
    if interface == "socketcand":
        if "host" not in cfg or "port" not in cfg:
            raise UsageError(f"{where}: socketcand needs host and port")
        cfg.setdefault("tcp_tune", True)
        bitrate = None
    return BusSpec(name, interface, str(channel), bitrate, cfg, source)


def _has_interface(name: str, path: Path | None) -> bool:
    """Whether any of python-can's sources names an interface for `name` (load_config's order)."""
    u = can.util
    sources = (can.rc, u.load_environment_config(name), u.load_environment_config(),
               u.load_file_config(path, name), u.load_file_config(path))
    return any(src.get("interface") or src.get("bustype") for src in sources)


def bus_specs(texts: Sequence[str], config: Path | None, needed: Sequence[str]
              ) -> dict[str, BusSpec]:
    """The spec of every bus in `needed`: `--bus` first, then python-can's configuration."""
    if config is not None:
        check_config_file(config)
    given = {}
    for text in texts:
        s = parse_bus_spec(text)
        given[s.name] = s
    out = {}
    for name in needed:
        spec = given.get(name) or from_python_can(name, config)
        if spec is None:
            raise UsageError(
                f"no bus given for {name}: add --bus {name}=INTERFACE:CHANNEL, a [{name}] section "
                f"in --can-config or python-can's config file, or CAN_INTERFACE_{name}")
        out[name] = spec
    return out


def _probe_socketcand(spec: BusSpec) -> None:
    # python-can's client retries a refused connection for 10 s, logging each attempt: ask first
    host, port = spec.options["host"], spec.options["port"]
    try:
        socket.create_connection((host, port), timeout=PROBE_TIMEOUT_S).close()
    except OSError as e:
        why = e.strerror or type(e).__name__
        raise BusError(f"bus {spec.name} (socketcand {host}:{port}): cannot connect: {why} "
                       f"(is `wheelleg plant-serve` or socketcand running?)") from None


def open_buses(specs: Mapping[str, BusSpec], default_bitrate: int) -> dict[str, can.BusABC]:
    """Open every bus in `specs` (all or none: a failure closes the ones already open)."""
    from hal.bus import open_bus

    opened: dict[str, can.BusABC] = {}
    try:
        for name, s in specs.items():
            if s.interface == "socketcand":
                _probe_socketcand(s)
            rate = s.bitrate or default_bitrate
            if s.interface in ("socketcand", "virtual"):
                rate = None  # set by the server / not modelled
            opened[name] = open_bus(name, s.interface, s.channel, bitrate=rate, **s.options)
    except Exception:
        for b in opened.values():
            b.shutdown()
        raise
    return opened
