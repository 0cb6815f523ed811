"""The one-line fault syntax: ``KIND:TARGET@START[+DURATION][,KEY=VALUE...]``.

    drop:leg0.3@0.5s+10ms,count=2        two TPDOs of node 3 on leg0 lost
    stuck:leg0.3.strut_length@0.5s       node 3's length frozen in valid frames
    babble:leg0@0.5s+30ms,id=0x001       a top-priority flood on leg0 for 30 ms
    loadcell_bias:leg0.3@0.5s,bias_n=200

TARGET is ``BUS``, ``BUS.NODE`` or ``BUS.NODE.SIGNAL`` (node = CANopen node id, signal = a DBC
signal name). Times take a unit suffix (s, ms, us, ns; a bare number is seconds) and become
integer ns; no DURATION means "until the end of the run". Every parse error is one line naming
the spec and what is wrong (`FaultError`, exit status 2).
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable
from dataclasses import dataclass, field

from hal.codec import Protocol
from hal.errors import WheellegError


class FaultError(WheellegError, ValueError):
    """A fault spec is malformed or names something the protocol does not have."""


@dataclass(frozen=True)
class Kind:
    """What a fault kind targets and which parameters it takes (name -> (type, default))."""

    level: str  # "bus" | "node" | "signal" | "node_or_bus"
    params: dict[str, tuple[str, object]] = field(default_factory=dict)
    doc: str = ""


# type codes: "int", "float", "dur" (duration -> ns), "str"
KINDS: dict[str, Kind] = {
    "drop": Kind("node_or_bus", {"count": ("int", 0), "p": ("float", 1.0), "dir": ("str", "rx")},
                 "frames lost: the first `count` in the window (0 = all), each with probability p;"
                 " dir rx = to the firmware, tx = its commands"),
    "delay": Kind("node_or_bus", {"by": ("dur", None)},
                  "frames to the firmware held back by `by` (their bus stamp kept: they arrive "
                  "late)"),
    "corrupt": Kind("node_or_bus", {"what": ("str", "crc"), "bits": ("int", 1)},
                    "crc: CRC byte inverted; counter: alive counter frozen (CRC recomputed); "
                    "bits: `bits` random payload bits flipped"),
    "stuck": Kind("signal", {"value": ("float", math.nan)},
                  "a signal frozen at its onset value (or `value`) in valid frames (fresh CRC)"),
    "range": Kind("signal", {"value": ("float", math.nan)},
                  "a signal outside its DBC range (default: the field limit) in valid frames"),
    "rate": Kind("signal", {"step": ("float", None)},
                 "a signal offset by `step` (SI units) from onset on: an implausible jump"),
    "silent": Kind("node", {}, "a node sends nothing (PDOs, heartbeat, EMCY)"),
    "bus_off": Kind("bus", {},
                    "every frame of a bus lost in both directions; the firmware's end reads a "
                    "bus-off error frame at onset (as SocketCAN reports it)"),
    "babble": Kind("bus", {"id": ("int", 0x001), "load": ("float", 1.0), "dlc": ("int", 8),
                           "ends": ("str", "all")},
                   "a node floods frames of identifier `id` at `load` of the bus time: they win "
                   "arbitration and delay every lower-priority frame on the bus timeline; "
                   "ends=all: every node reads the bus as the flood leaves it (the drives get "
                   "the flood, and SYNC and commands when they really end), fw: only the "
                   "firmware's end does"),
    "imu_loss": Kind("bus", {}, "the IMU's gyro and accel frames lost (heartbeat alive)"),
    "drive_ignore": Kind("node", {},
                         "the drive keeps applying the last command it had before onset"),
    "drive_emcy": Kind("node", {"code": ("int", 0x2310), "register": ("int", 0x01)},
                       "the drive sends an EMCY frame at onset (default 0x2310 over-current)"),
    "drive_nmt": Kind("node", {"state": ("int", 4)},
                      "the drive's NMT state changes (default 4 = stopped): heartbeat says so, "
                      "no PDOs either way"),
    "drive_brake": Kind("node", {},
                        "the drive brakes on its own: every command reaches it as mode 0"),
    "strut_jam": Kind("node", {}, "plant: the strut is mechanically locked at its length"),
    "loadcell_bias": Kind("node", {"bias_n": ("float", 200.0)},
                          "plant: the strut's load cell reads `bias_n` too much"),
    "loadcell_dead": Kind("node", {"value_n": ("float", 0.0)},
                          "plant: the strut's load cell reads a constant `value_n`"),
}

_UNITS = {"s": 1_000_000_000, "ms": 1_000_000, "us": 1_000, "ns": 1}
_TIME = re.compile(r"^([0-9]*\.?[0-9]+(?:[eE][-+]?[0-9]+)?)(s|ms|us|ns)?$")
_SPEC = re.compile(r"^([a-z_]+):([A-Za-z0-9_.]+)@([^+,]+)(?:\+([^,]+))?((?:,[^,]*)*)$")


@dataclass(frozen=True)
class FaultSpec:
    """One parsed fault: what, where (bus, node id or -1, signal or ""), when (ns), options."""

    text: str
    kind: str
    bus: str
    node: int
    signal: str
    start_ns: int
    end_ns: int  # exclusive; 2**62 = until the end of the run
    options: tuple[tuple[str, object], ...]

    def opt(self, name: str):
        return dict(self.options)[name]

    @property
    def target(self) -> str:
        return ".".join(p for p in (self.bus, str(self.node) if self.node >= 0 else "",
                                    self.signal) if p)

    def active(self, t_ns: int) -> bool:
        return self.start_ns <= t_ns < self.end_ns


FOREVER_NS = 1 << 62


def parse_time_ns(text: str, what: str) -> int:
    """'0.5s', '10ms', '250us', '1000ns' or '0.5' (s) -> integer ns; finite and >= 0."""
    m = _TIME.match(text.strip())
    if not m:
        raise FaultError(f"{what} '{text}': expected a number with unit s, ms, us or ns")
    v = float(m.group(1)) * _UNITS[m.group(2) or "s"]
    if not math.isfinite(v) or v >= FOREVER_NS:
        raise FaultError(f"{what} '{text}': too large")
    return round(v)


def _value(kind: str, name: str, text: str, spec: str):
    try:
        if kind == "int":
            return int(text, 0)
        if kind == "float":
            v = float(text)
            if not math.isfinite(v):
                raise ValueError
            return v
        if kind == "dur":
            return parse_time_ns(text, f"fault '{spec}': {name}")
    except ValueError:
        raise FaultError(f"fault '{spec}': {name}={text} is not a finite {kind}") from None
    return text


def parse_fault(text: str, protocol: Protocol, buses: Iterable[str] | None = None) -> FaultSpec:
    """Parse and check one spec against the protocol (and the run's bus names, if given)."""
    spec = text.strip()
    m = _SPEC.match(spec)
    if not m:
        raise FaultError(f"fault '{text}': expected KIND:TARGET@START[+DURATION][,KEY=VALUE...]")
    kind, target, start, dur, rest = m.groups()
    if kind not in KINDS:
        raise FaultError(f"fault '{spec}': unknown kind '{kind}' (known: {', '.join(KINDS)})")
    bus, node, signal, depth = _parse_target(spec, target, protocol, buses)
    _check_kind_target(spec, kind, bus, depth)
    start_ns, end_ns = _parse_window(spec, kind, start, dur)
    opts = _parse_options(spec, kind, rest)
    return FaultSpec(spec, kind, bus, node, signal, start_ns, end_ns, tuple(opts.items()))


def _parse_target(spec: str, target: str, protocol: Protocol,
                  buses: Iterable[str] | None) -> tuple[str, int, str, int]:
    """BUS[.NODE[.SIGNAL]] -> (bus, node id or -1, signal or "", number of parts)."""
    parts = target.split(".")
    bus = parts[0]
    if not re.fullmatch(r"leg[0-9]+|body", bus):
        raise FaultError(f"fault '{spec}': bus '{bus}' is not leg0..legN or body")
    if buses is not None and bus not in set(buses):
        raise FaultError(f"fault '{spec}': this run has no bus '{bus}'")
    node, signal = -1, ""
    if len(parts) > 3:
        raise FaultError(f"fault '{spec}': target is BUS[.NODE[.SIGNAL]]")
    if len(parts) >= 2:
        try:
            node = int(parts[1])
        except ValueError:
            raise FaultError(f"fault '{spec}': node '{parts[1]}' is not a node id") from None
        ids = ({n.node_id for n in protocol.cylinders} if bus != "body"
               else {protocol.imu.node_id})
        if node not in ids:
            raise FaultError(f"fault '{spec}': bus {bus} has no node {node} "
                             f"(nodes: {', '.join(map(str, sorted(ids)))})")
    if len(parts) == 3:
        signal = parts[2]
        if signal not in signal_names(protocol, bus):
            raise FaultError(f"fault '{spec}': no signal '{signal}' on {bus} "
                             f"(known: {', '.join(signal_names(protocol, bus))})")
    return bus, node, signal, len(parts)


def _check_kind_target(spec: str, kind: str, bus: str, depth: int) -> None:
    """The target has the shape (BUS, BUS.NODE, BUS.NODE.SIGNAL) and the bus the kind needs."""
    need = {"bus": (1,), "node": (2,), "signal": (3,), "node_or_bus": (1, 2)}[KINDS[kind].level]
    if depth not in need:
        shape = {1: "BUS", 2: "BUS.NODE", 3: "BUS.NODE.SIGNAL"}
        raise FaultError(f"fault '{spec}': {kind} targets "
                         f"{' or '.join(shape[n] for n in need)}")
    if kind == "imu_loss" and bus != "body":
        raise FaultError(f"fault '{spec}': imu_loss targets the body bus")
    if kind in ("drive_ignore", "drive_emcy", "drive_nmt", "drive_brake", "strut_jam",
                "loadcell_bias", "loadcell_dead") and bus == "body":
        raise FaultError(f"fault '{spec}': {kind} targets a cylinder node on a leg bus")


def _parse_window(spec: str, kind: str, start: str, dur: str | None) -> tuple[int, int]:
    """START[+DURATION] -> (start, end) in ns; no DURATION = until the end of the run."""
    start_ns = parse_time_ns(start, f"fault '{spec}': start")
    end_ns = FOREVER_NS
    if dur is not None:
        d = parse_time_ns(dur, f"fault '{spec}': duration")
        if d <= 0:
            raise FaultError(f"fault '{spec}': duration must be positive")
        end_ns = start_ns + d
    if kind == "babble" and end_ns == FOREVER_NS:
        raise FaultError(f"fault '{spec}': babble needs a duration (+DURATION)")
    return start_ns, end_ns


def _parse_options(spec: str, kind: str, rest: str) -> dict[str, object]:
    """`,KEY=VALUE...` -> every option of the kind (defaults filled in), checked."""
    k = KINDS[kind]
    opts = {n: d for n, (_t, d) in k.params.items()}
    for item in filter(None, (p.strip() for p in rest.split(","))):
        name, eq, val = item.partition("=")
        if not eq or name not in k.params:
            known = ", ".join(k.params) or "none"
            raise FaultError(f"fault '{spec}': unknown option '{item}' for {kind} "
                             f"(known: {known})")
        opts[name] = _value(k.params[name][0], name, val, spec)
    for name, v in opts.items():
        if v is None:
            raise FaultError(f"fault '{spec}': {kind} needs {name}=...")
    _check_options(spec, kind, opts)
    return opts


def _check_options(spec: str, kind: str, o: dict) -> None:
    bad = None
    if kind == "drop" and (o["count"] < 0 or not 0.0 < o["p"] <= 1.0 or o["dir"] not in
                           ("rx", "tx")):
        bad = "count >= 0, 0 < p <= 1, dir rx|tx"
    elif kind == "delay" and o["by"] <= 0:
        bad = "by > 0"
    elif kind == "corrupt" and (o["what"] not in ("crc", "counter", "bits") or o["bits"] < 1):
        bad = "what crc|counter|bits, bits >= 1"
    elif kind == "babble" and (not 0 <= o["id"] <= 0x7FF or not 0.0 < o["load"] <= 1.0
                               or not 0 <= o["dlc"] <= 8 or o["ends"] not in ("all", "fw")):
        bad = "id 0..0x7FF, 0 < load <= 1, dlc 0..8, ends all|fw"
    elif kind == "drive_nmt" and not 0 <= o["state"] <= 127:
        bad = "state 0..127"
    elif kind == "drive_emcy" and not (0 <= o["code"] <= 0xFFFF and 0 <= o["register"] <= 0xFF):
        bad = "code 0..0xFFFF, register 0..0xFF"
    if bad:
        raise FaultError(f"fault '{spec}': options out of range (need {bad})")


def signal_names(protocol: Protocol, bus: str) -> tuple[str, ...]:
    """Payload signals a fault can target on `bus`: sensor signals and the drive command."""
    kinds = ("TPDO", "RPDO") if bus != "body" else ("GYRO", "ACCEL")
    node = protocol.cylinders[0] if bus != "body" else protocol.imu
    out: list[str] = []
    for k in kinds:
        out += [n for n in protocol.node_message(node, k).payload_names if n not in out]
    return tuple(out)


def parse_faults(texts: Iterable[str], protocol: Protocol,
                 buses: Iterable[str] | None = None) -> tuple[FaultSpec, ...]:
    names = tuple(buses) if buses is not None else None
    return tuple(parse_fault(t, protocol, names) for t in texts)
