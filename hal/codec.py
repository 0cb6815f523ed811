"""Frame codecs compiled once from the DBC specs, and the `Protocol` that holds them.

A payload of n bytes is one little-endian integer; each signal is the bit field
`(v >> start) & mask`, two's complement when signed, physical = raw * scale + offset (the DBC's
linear conversion, the same arithmetic as cantools so results agree bit for bit). Encoding uses
`round((x - offset) / scale)` as cantools does, then saturates at the bit field's limits (a real
sensor saturates; the receiver then rejects the value as out of its DBC range).

The hot path is `encode(payload, counter)` (sender) and `unpack(data)` (receiver: CRC, counter,
payload and range mask in one call); the E2E counter and CRC are handled here (`hal.e2e`), so
callers never see a byte offset. Both are straight-line Python generated from the specs at load,
with the CRC computed from the payload integer by table look-ups (`hal.e2e.crc_chunks`), no
per-byte loop: Python's per-operation cost, not arithmetic, is what a frame costs.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

from hal.e2e import CRC8_TABLE, crc_chunks, crc_seed_term, data_id_seed
from hal.errors import ProtocolError
from hal.spec import COUNTER_SIGNAL, CRC_SIGNAL, MessageSpec, parse_specs, read_dbc


def _field(s) -> tuple:
    mask = (1 << s.length) - 1
    sign = 1 << (s.length - 1) if s.signed else 0
    return (
        s.start,
        mask,
        sign,
        mask + 1,
        s.scale,
        s.offset,
        s.raw_min,
        s.raw_max,
        s.field_min,
        s.field_max,
    )


def _crc_expr(dlc: int, crc_byte: int, seed: int, scope: dict) -> str:
    """Python expression of the profile 1 CRC of payload integer `v` (tables put in `scope`)."""
    terms = [str(crc_seed_term(seed, dlc))]
    for first, n, table in crc_chunks(dlc, crc_byte):
        name = f"CRC_T{first}_{n}_{dlc}_{crc_byte}"
        scope[name] = table
        shifted = f"(v >> {8 * first})" if first else "v"
        top = first + n == dlc  # the highest chunk needs no mask
        terms.append(f"{name}[{shifted}]" if top else f"{name}[{shifted} & {(1 << 8 * n) - 1}]")
    return " ^ ".join(terms)


def field_source(pay) -> tuple[list[str], list[str]]:
    """Statements that extract raw signal i of `pay` into `r{i}` from payload integer `v`
    (indented 4), and the expression of each physical value (the DBC's linear conversion)."""
    body, vals = [], []
    for i, s in enumerate(pay):
        mask = (1 << s.length) - 1
        field = f"(v >> {s.start})" if s.start else "v"
        body.append(f"    r{i} = {field} & {mask}")
        if s.signed:
            body.append(f"    if r{i} & {1 << (s.length - 1)}:\n        r{i} -= {mask + 1}")
        vals.append(f"r{i} * {s.scale!r}" + (f" + {s.offset!r}" if s.offset else ""))
    return body, vals


def _source(name: str, pay, dlc: int, crc_byte: int, ctr_shift: int, crc: str) -> str:
    """Python source of `encode`, `decode_payload` and `unpack` for one message, every constant
    inlined (straight-line code; the CRC as table look-ups on the payload integer, `_crc_expr`).

    The same arithmetic as `MessageCodec.pack` / `decode` and `hal.e2e.e2e_crc` (which stay the
    loop-based references); the tests check it bit for bit against cantools and the reference.
    """
    xs = [f"x{i}" for i in range(len(pay))]
    enc = [f"def encode(payload, counter=0):  # {name}"]
    enc.append(
        f"    {', '.join(xs)}, = payload"
        if xs
        else "    if len(payload):\n        raise ValueError('no payload signals')"
    )
    parts = []
    for i, s in enumerate(pay):
        mask = (1 << s.length) - 1
        num = f"x{i} - {s.offset!r}" if s.offset else f"x{i}"
        enc.append(f"    r{i} = round(({num}) / {s.scale!r})")
        enc.append(
            f"    r{i} = {s.field_min} if r{i} < {s.field_min} else "
            f"{s.field_max} if r{i} > {s.field_max} else r{i}"
        )
        parts.append(f"((r{i} & {mask}) << {s.start})")
    if crc_byte >= 0:
        parts.append(f"((counter & 15) << {ctr_shift})")
    enc.append(f"    v = {' | '.join(parts) or '0'}")
    if crc_byte >= 0:
        enc.append(f"    v |= ({crc})" + (f" << {8 * crc_byte}" if crc_byte else ""))
    enc.append(f"    return v.to_bytes({dlc}, 'little')")
    body, vals = field_source(pay)
    bads = [f"(0 if {s.raw_min} <= r{i} <= {s.raw_max} else {1 << i})" for i, s in enumerate(pay)]
    ret = f"[{', '.join(vals)}], {' | '.join(bads) or '0'}"
    dec = [f"def decode_payload(data):  # {name}", "    v = int.from_bytes(data, 'little')"]
    dec += [*body, f"    return {ret}"]
    unp = [f"def unpack(data):  # {name}", "    v = int.from_bytes(data, 'little')"]
    if crc_byte >= 0:
        got = f"(v >> {8 * crc_byte}) & 255" if crc_byte else "v & 255"
        unp.append(f"    if ({got}) != ({crc}):\n        return None")
        unp.append(f"    counter = (v >> {ctr_shift}) & 15")
    else:
        unp.append("    counter = 0")
    unp += [*body, f"    return counter, {ret}"]
    return "\n\n\n".join("\n".join(f) for f in (enc, dec, unp)) + "\n"


class MessageCodec:
    """Pack/unpack one message. Built from a `MessageSpec`; immutable afterwards."""

    __slots__ = (
        "_all",
        "_ctr_shift",
        "_dec",
        "_pay",
        "counter_shift",
        "crc_byte",
        "crc_expr",
        "crc_scope",
        "dlc",
        "e2e",
        "encode",
        "frame_id",
        "name",
        "names",
        "payload_names",
        "payload_specs",
        "seed",
        "source",
        "spec",
        "unpack",
    )

    def __init__(self, spec: MessageSpec) -> None:
        self.spec = spec
        self.name = spec.name
        self.frame_id = spec.frame_id
        self.dlc = spec.dlc
        self.e2e = spec.e2e
        self.names = tuple(s.name for s in spec.signals)
        self._all = tuple(_field(s) for s in spec.signals)
        skip = (CRC_SIGNAL, COUNTER_SIGNAL) if spec.e2e else ()
        pay = [s for s in spec.signals if s.name not in skip]
        self.payload_names = tuple(s.name for s in pay)
        self.payload_specs = tuple(pay)
        self._pay = tuple(_field(s) for s in pay)
        if spec.e2e:
            self.crc_byte = spec.signal(CRC_SIGNAL).start // 8
            self._ctr_shift = spec.signal(COUNTER_SIGNAL).start
            self.seed = data_id_seed(spec.data_id)
        else:
            self.crc_byte = -1
            self._ctr_shift = 0
            self.seed = 0
        scope: dict = {}
        crc = _crc_expr(spec.dlc, self.crc_byte, self.seed, scope) if spec.e2e else ""
        # for receivers that generate their own checking code (hal.health): the CRC of payload
        # integer `v` as an expression over the look-up tables in `crc_scope`
        self.crc_expr, self.crc_scope = crc, dict(scope)
        self.counter_shift = self._ctr_shift
        self.source = _source(self.name, pay, spec.dlc, self.crc_byte, self._ctr_shift, crc)
        exec(compile(self.source, f"<codec {self.name}>", "exec"), scope)
        # encode(payload, counter=0) -> bytes: payload signals (`payload_names` order,
        # physical); E2E messages get counter and CRC. The generated function itself (no
        # method layer: it is the sender's one call per frame)
        self.encode = scope["encode"]
        self._dec = scope["decode_payload"]
        self.unpack = scope["unpack"]

    def __repr__(self) -> str:
        return f"MessageCodec({self.name}, 0x{self.frame_id:03X}, dlc={self.dlc})"

    # -- layout only (no E2E arithmetic): what the tests compare with cantools --------------------
    def pack_raw(self, raws: Sequence[int]) -> bytes:
        """All signals' raw counts, in `names` order, into `dlc` bytes (saturating)."""
        v = 0
        for (shift, mask, _s, _m, _k, _o, _lo, _hi, fmin, fmax), r in zip(
            self._all, raws, strict=True
        ):
            r = fmin if r < fmin else fmax if r > fmax else r
            v |= (r & mask) << shift
        return v.to_bytes(self.dlc, "little")

    def pack(self, values: Sequence[float]) -> bytes:
        """All signals' physical values, in `names` order (the CRC is taken as given)."""
        v = 0
        for (shift, mask, _s, _m, scale, offset, _lo, _hi, fmin, fmax), x in zip(
            self._all, values, strict=True
        ):
            r = round((x - offset) / scale)
            r = fmin if r < fmin else fmax if r > fmax else r
            v |= (r & mask) << shift
        return v.to_bytes(self.dlc, "little")

    def decode_raw(self, data: bytes | bytearray) -> list[int]:
        """All signals' raw counts, in `names` order."""
        v = int.from_bytes(data, "little")
        out = []
        for shift, mask, sign, mod, *_ in self._all:
            r = (v >> shift) & mask
            out.append(r - mod if r & sign else r)
        return out

    def decode(self, data: bytes | bytearray) -> list[float]:
        """All signals' physical values, in `names` order (no checks)."""
        v = int.from_bytes(data, "little")
        out = []
        for shift, mask, sign, mod, scale, offset, *_ in self._all:
            r = (v >> shift) & mask
            if r & sign:
                r -= mod
            out.append(r * scale + offset)
        return out

    # -- the hot path: straight-line functions generated from the spec (see `_compile`) -----------
    def decode_payload(self, data: bytes | bytearray) -> tuple[list[float], int]:
        """Payload signals (physical, `payload_names` order) and a bit mask of the signals whose
        raw value lies outside their DBC [min, max] (bit i = payload signal i; 0 = all plausible).
        """
        return self._dec(data)

    # unpack(data) -> (counter, payload values, out-of-range mask), or None if the CRC fails:
    # the receive path's one call per frame (generated; an attribute, so no method call layer)

    def crc_ok(self, data: bytes | bytearray) -> bool:
        """True if the E2E CRC matches (always True for unprotected messages)."""
        if not self.e2e:
            return True
        cb = self.crc_byte
        t = CRC8_TABLE
        crc = self.seed
        for b in data[:cb]:
            crc = t[crc ^ b]
        for b in data[cb + 1 :]:
            crc = t[crc ^ b]
        return crc == data[cb]

    def counter(self, data: bytes | bytearray) -> int:
        """The alive counter field (0..15 as sent; 15 is not a valid profile 1 counter)."""
        return (data[self._ctr_shift >> 3] >> (self._ctr_shift & 7)) & 0xF

    # -- conveniences for tools and tests (not for the cycle) -------------------------------------
    def encode_dict(self, values: Mapping[str, float], counter: int = 0) -> bytes:
        missing = [n for n in self.payload_names if n not in values]
        extra = [n for n in values if n not in self.payload_names]
        if missing or extra:
            raise ProtocolError(f"{self.name}: missing signals {missing}, unknown signals {extra}")
        return self.encode([values[n] for n in self.payload_names], counter)

    def decode_dict(self, data: bytes | bytearray) -> dict[str, float]:
        return dict(zip(self.names, self.decode(data), strict=True))


@dataclass(frozen=True)
class NodeInfo:
    """A CANopen node of the protocol: DBC node name, node id, strut index (cylinders) or -1."""

    name: str
    node_id: int
    strut: int


class Protocol:
    """All message codecs of the DBC, by name and by frame id, plus the node map."""

    def __init__(self, path: Path, dbc_text: str, specs: Sequence[MessageSpec]) -> None:
        self.path = path
        self.dbc_text = dbc_text
        self.messages: dict[str, MessageCodec] = {s.name: MessageCodec(s) for s in specs}
        self.by_id: dict[int, MessageCodec] = {c.frame_id: c for c in self.messages.values()}
        # node ids come from the heartbeat identifiers (0x700 + id), the one frame every node sends
        nodes = []
        for c in self.messages.values():
            if 0x701 <= c.frame_id <= 0x77F:
                nodes.append((c.spec.sender, c.frame_id - 0x700))
        cyl = sorted((nid, name) for name, nid in nodes if name.startswith("CYL"))
        self.cylinders = tuple(NodeInfo(name, nid, i) for i, (nid, name) in enumerate(cyl))
        imu = [NodeInfo(name, nid, -1) for name, nid in nodes if name == "IMU"]
        if len(self.cylinders) != 6 or len(imu) != 1:
            raise ProtocolError(f"{path}: expected six CYL nodes and one IMU node with heartbeats")
        self.imu = imu[0]
        self.sync = self.message("SYNC")

    def message(self, name: str) -> MessageCodec:
        try:
            return self.messages[name]
        except KeyError:
            raise ProtocolError(f"{self.path}: no message '{name}'") from None

    def node_message(self, node: NodeInfo, kind: str) -> MessageCodec:
        """The codec of `kind` (TPDO, RPDO, HB, EMCY, GYRO, ACCEL) of `node`."""
        return self.message(f"{node.name}_{kind}")

    def bus_messages(self, kind: str) -> tuple[MessageCodec, ...]:
        """Codecs of the messages that live on a bus of `kind` ('leg' or 'body'), by frame id."""
        return tuple(
            sorted(
                (c for c in self.messages.values() if kind in c.spec.buses),
                key=lambda c: c.frame_id,
            )
        )


_CACHE: dict[tuple[Path, str], Protocol] = {}


def load_protocol(path: str | Path | None = None) -> Protocol:
    """Parse the DBC (default hal/wheelleg.dbc) with cantools and compile its codecs.

    Parsed once per (path, content): later calls return the same frozen `Protocol`.
    """
    p, text = read_dbc(path)
    proto = _CACHE.get((p, text))
    if proto is None:
        proto = Protocol(p, text, parse_specs(text, str(p)))
        _CACHE[(p, text)] = proto
    return proto
