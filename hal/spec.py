"""The protocol model: the DBC parsed once by cantools into frozen, plain specs.

Nothing outside this module touches cantools' model; the codecs (`hal.codec`) are compiled from
these specs, so a layout lives only in `hal/wheelleg.dbc`.

What the DBC must follow (checked here, each violation is one `ProtocolError` line):
- classic CAN, 11-bit identifiers, DLC 0..8;
- integer signals in little-endian (Intel) byte order, no multiplexing;
- a message with attribute `E2E_DataID` > 0 is E2E protected (AUTOSAR E2E profile 1): it has an
  8-bit, byte-aligned unsigned signal `e2e_crc` and a 4-bit unsigned signal `e2e_counter`;
- attribute `WlBus` names the bus kinds it lives on (`leg`, `body`, space separated);
  `WlTrigger` says when it is sent: `control` (once per control period), `rate` (its own
  `GenMsgCycleTime`, ms) or `event`.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import math
import os
from dataclasses import asdict, dataclass
from pathlib import Path

from hal.errors import ProtocolError

DEFAULT_DBC = Path(__file__).with_name("wheelleg.dbc")

CRC_SIGNAL = "e2e_crc"
COUNTER_SIGNAL = "e2e_counter"
BUS_KINDS = ("leg", "body")
TRIGGERS = ("control", "rate", "event")


@dataclass(frozen=True)
class SignalSpec:
    """One signal: bit field [start, start+length) of the little-endian payload integer.

    physical = raw * scale + offset; `minimum`/`maximum` are the physically plausible limits
    (a decoded value outside them is rejected); `raw_min`/`raw_max` are those limits in raw counts.
    """

    name: str
    start: int
    length: int
    signed: bool
    scale: float
    offset: float
    minimum: float
    maximum: float
    unit: str
    comment: str
    raw_min: int
    raw_max: int
    choices: tuple[tuple[int, str], ...] = ()  # the DBC value table (VAL_), raw -> name

    def choice(self, name: str) -> int:
        """The raw value the value table names `name`."""
        for raw, n in self.choices:
            if n == name:
                return raw
        raise ProtocolError(f"signal {self.name}: no value named '{name}' in its value table")

    @property
    def field_min(self) -> int:
        """Smallest raw value the bit field can hold."""
        return -(1 << (self.length - 1)) if self.signed else 0

    @property
    def field_max(self) -> int:
        """Largest raw value the bit field can hold."""
        return (1 << (self.length - 1)) - 1 if self.signed else (1 << self.length) - 1


@dataclass(frozen=True)
class MessageSpec:
    """One frame: identifier, length, sender, receivers, timing and signals (in start-bit order)."""

    name: str
    frame_id: int
    dlc: int
    sender: str
    receivers: tuple[str, ...]
    buses: tuple[str, ...]
    trigger: str
    cycle_time_ms: int
    data_id: int  # 0 = not E2E protected
    signals: tuple[SignalSpec, ...]
    comment: str

    @property
    def e2e(self) -> bool:
        return self.data_id > 0

    def signal(self, name: str) -> SignalSpec:
        for s in self.signals:
            if s.name == name:
                return s
        raise ProtocolError(f"message {self.name}: no signal '{name}'")


def _attr(msg, name: str, default):
    attrs = msg.dbc.attributes if msg.dbc is not None else {}
    return attrs[name].value if name in attrs else default


def _raw_limit(value: float, scale: float, offset: float, up: bool) -> int:
    # a tolerance of 1e-6 counts keeps 1600 / 0.05 from becoming 31999.999999 -> 31999
    x = (value - offset) / scale
    return math.floor(x + 1e-6) if up else math.ceil(x - 1e-6)


def _signal_spec(msg_name: str, sig) -> SignalSpec:
    where = f"message {msg_name} signal {sig.name}"
    if sig.byte_order != "little_endian":
        raise ProtocolError(f"{where}: only little-endian (Intel) signals are supported")
    if sig.is_float:
        raise ProtocolError(f"{where}: float signals are not supported")
    if sig.is_multiplexer or sig.multiplexer_ids:
        raise ProtocolError(f"{where}: multiplexing is not supported")
    if sig.minimum is None or sig.maximum is None:
        raise ProtocolError(f"{where}: needs a [min|max] range")
    scale, offset = float(sig.scale), float(sig.offset)
    if scale <= 0:
        raise ProtocolError(f"{where}: scale must be positive")
    lo = _raw_limit(sig.minimum, scale, offset, up=False)
    hi = _raw_limit(sig.maximum, scale, offset, up=True)
    fmin = -(1 << (sig.length - 1)) if sig.is_signed else 0
    fmax = (1 << (sig.length - 1)) - 1 if sig.is_signed else (1 << sig.length) - 1
    if lo < fmin or hi > fmax or lo > hi:
        raise ProtocolError(
            f"{where}: range [{sig.minimum}, {sig.maximum}] does not fit {sig.length} bits"
        )
    return SignalSpec(
        name=sig.name,
        start=sig.start,
        length=sig.length,
        signed=bool(sig.is_signed),
        scale=scale,
        offset=offset,
        minimum=float(sig.minimum),
        maximum=float(sig.maximum),
        unit=sig.unit or "",
        comment=sig.comment or "",
        raw_min=lo,
        raw_max=hi,
        choices=tuple(sorted((int(k), str(v)) for k, v in (sig.choices or {}).items())),
    )


def _message_spec(msg) -> MessageSpec:
    where = f"message {msg.name}"
    if msg.is_extended_frame or msg.frame_id > 0x7FF:
        raise ProtocolError(f"{where}: only 11-bit identifiers are used")
    if msg.length > 8:
        raise ProtocolError(f"{where}: classic CAN allows at most 8 bytes")
    if len(msg.senders) != 1:
        raise ProtocolError(f"{where}: needs exactly one sender")
    buses = tuple(str(_attr(msg, "WlBus", "leg")).split())
    if not buses or any(b not in BUS_KINDS for b in buses):
        raise ProtocolError(f"{where}: WlBus must name {' / '.join(BUS_KINDS)} (got {buses})")
    trigger = str(_attr(msg, "WlTrigger", "event"))
    if trigger not in TRIGGERS:
        raise ProtocolError(f"{where}: WlTrigger must be one of {', '.join(TRIGGERS)}")
    cycle = int(_attr(msg, "GenMsgCycleTime", 0))
    if trigger != "event" and cycle <= 0:
        raise ProtocolError(f"{where}: a {trigger} message needs GenMsgCycleTime > 0")
    signals = tuple(sorted((_signal_spec(msg.name, s) for s in msg.signals), key=lambda s: s.start))
    data_id = int(_attr(msg, "E2E_DataID", 0))
    spec = MessageSpec(
        name=msg.name,
        frame_id=msg.frame_id,
        dlc=msg.length,
        sender=msg.senders[0],
        receivers=tuple(sorted(msg.receivers)),
        buses=buses,
        trigger=trigger,
        cycle_time_ms=cycle,
        data_id=data_id,
        signals=signals,
        comment=msg.comment or "",
    )
    if spec.e2e:
        names = [s.name for s in signals]
        if CRC_SIGNAL not in names or COUNTER_SIGNAL not in names:
            raise ProtocolError(
                f"{where}: E2E message needs signals {CRC_SIGNAL} and {COUNTER_SIGNAL}"
            )
        crc, ctr = spec.signal(CRC_SIGNAL), spec.signal(COUNTER_SIGNAL)
        if crc.length != 8 or crc.start % 8 or crc.signed:
            raise ProtocolError(
                f"{where}: {CRC_SIGNAL} must be an unsigned, byte-aligned 8-bit field"
            )
        if ctr.length != 4 or ctr.signed or ctr.raw_max != 14 or ctr.start % 8 not in (0, 4):
            raise ProtocolError(
                f"{where}: {COUNTER_SIGNAL} must be a 4-bit nibble, range 0..14 (E2E profile 1)"
            )
    return spec


def read_dbc(path: str | Path | None = None) -> tuple[Path, str]:
    """The DBC's resolved path (default hal/wheelleg.dbc) and its text."""
    p = Path(path) if path is not None else DEFAULT_DBC
    try:
        return p.resolve(), p.read_text(encoding="utf-8")
    except OSError as e:
        raise ProtocolError(f"{p}: cannot read DBC: {e.strerror or e}") from None


def parse_specs(text: str, source: str) -> tuple[MessageSpec, ...]:
    """Parse DBC text with cantools into message specs sorted by frame id.

    The specs of a text parsed before are read back from `_spec_cache` (importing cantools and
    parsing cost ~0.15 s of every start); a DBC that fails to parse is never cached."""
    cache = _spec_cache(text)
    try:
        return _specs_from_json(cache.read_text(encoding="utf-8"))
    except (OSError, ValueError, TypeError, KeyError):  # none yet, or unreadable: parse
        pass
    specs = _parse_specs(text, source)
    with contextlib.suppress(OSError):  # a read-only installation parses at every start
        cache.parent.mkdir(exist_ok=True)
        tmp = cache.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(json.dumps([asdict(m) for m in specs]), encoding="utf-8")
        os.replace(tmp, cache)  # atomic: a concurrent start reads the whole file or none
    return specs


def _spec_cache(text: str) -> Path:
    """Where the specs of DBC `text` are cached: next to this module's bytecode, named by a hash
    of the text and of this module's source (a change to either is a new entry)."""
    key = hashlib.sha256(text.encode() + Path(__file__).read_bytes()).hexdigest()[:32]
    return Path(__file__).with_name("__pycache__") / f"dbc-specs-{key}.json"


def _specs_from_json(data: str) -> tuple[MessageSpec, ...]:
    specs = []
    for m in json.loads(data):
        sigs = tuple(SignalSpec(**{**sg, "choices": tuple(tuple(c) for c in sg["choices"])})
                     for sg in m["signals"])
        specs.append(MessageSpec(**{**m, "receivers": tuple(m["receivers"]),
                                    "buses": tuple(m["buses"]), "signals": sigs}))
    return tuple(specs)


def _parse_specs(text: str, source: str) -> tuple[MessageSpec, ...]:
    import cantools  # imported here: only this function needs it

    try:
        db = cantools.database.load_string(text, database_format="dbc", strict=True)
    except Exception as e:  # cantools raises several unrelated types for a bad file
        first = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise ProtocolError(f"{source}: not a valid DBC: {first}") from e
    try:
        specs = tuple(sorted((_message_spec(m) for m in db.messages), key=lambda m: m.frame_id))
    except ProtocolError as e:
        raise ProtocolError(f"{source}: {e}") from None
    ids = [m.frame_id for m in specs]
    if len(set(ids)) != len(ids):
        raise ProtocolError(f"{source}: duplicate frame identifiers")
    return specs
