"""End-to-end protection as in AUTOSAR E2E profile 1 (CRC-8 + 4-bit alive counter).

CRC: CRC-8-SAE-J1850 polynomial 0x1D, processed MSB first, effective start value 0x00 and no final
XOR (profile 1 calls `Crc_CalculateCRC8` with start 0xFF and XORs the result with 0xFF, which
cancels the library's own inversion). Bytes covered, in order: data ID low byte, data ID high
byte (DataIDMode BOTH), then every payload byte except the CRC byte. This is CRC-8/GSM-A in the
CRC catalogue (check value of b"123456789": 0x37).

Counter: 0..14, wrapping 14 -> 0 (15 is not used). The receiver accepts a frame when the counter
advanced by 1..`max_delta` since the last accepted frame; delta 0 is a repeated frame (a stuck
sender), a larger delta means frames were lost (skipped). The first frame, and the first after a
timeout, only (re)synchronises the reference, as profile 1's `WaitForFirstData`.
"""

from __future__ import annotations

COUNTER_MODULO = 15  # counter values 0..14
POLY = 0x1D


def _table() -> tuple[int, ...]:
    out = []
    for b in range(256):
        c = b
        for _ in range(8):
            c = ((c << 1) ^ POLY) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        out.append(c)
    return tuple(out)


CRC8_TABLE = _table()


def crc8(data: bytes | bytearray, crc: int = 0x00) -> int:
    """CRC-8, polynomial 0x1D, from state `crc`, no final XOR (the profile 1 arithmetic)."""
    t = CRC8_TABLE
    for b in data:
        crc = t[crc ^ b]
    return crc


def data_id_seed(data_id: int) -> int:
    """The CRC state after the data ID's low and high byte: a per-message constant."""
    return crc8(bytes((data_id & 0xFF, (data_id >> 8) & 0xFF)))


def e2e_crc(data: bytes | bytearray, seed: int, crc_byte: int) -> int:
    """Profile 1 CRC of a payload whose CRC sits in byte `crc_byte` (that byte is skipped)."""
    t = CRC8_TABLE
    crc = seed
    for i, b in enumerate(data):
        if i != crc_byte:
            crc = t[crc ^ b]
    return crc


def _power(k: int) -> bytes:
    """T^k: the CRC state after k zero bytes from each start state (T applied k times)."""
    out = bytearray(range(256))
    for _ in range(k):
        out = bytearray(CRC8_TABLE[c] for c in out)
    return bytes(out)


_CHUNK_TABLES: dict[tuple[int, ...], bytes] = {}


def _chunk_table(powers: tuple[int, ...]) -> bytes:
    """CRC term of a little-endian chunk of 1 or 2 bytes whose bytes sit `powers` bytes before
    the end of the covered data: entry x (the chunk's value) = XOR of T^k(byte) over its bytes."""
    table = _CHUNK_TABLES.get(powers)
    if table is None:
        lo = _power(powers[0])
        if len(powers) == 1:
            table = lo
        else:
            hi = _power(powers[1])
            table = bytes(lo[x & 0xFF] ^ hi[x >> 8] for x in range(1 << 16))
        _CHUNK_TABLES[powers] = table
    return table


def crc_chunks(dlc: int, crc_byte: int) -> list[tuple[int, int, bytes]]:
    """The profile 1 CRC of a `dlc`-byte frame as a sum of table look-ups on its payload integer.

    The CRC has no final XOR, so it is affine in the data over GF(2): the state after the m
    covered bytes is T^m(seed) XOR the XOR over covered bytes b_i of T^(m-i)(b_i) (i = 0..m-1).
    Adjacent covered bytes are taken two at a time. Returns (first byte, byte count, table) per
    chunk; `crc = T^m(seed) ^ XOR(table[(v >> 8*first) & mask])` with v the frame as a
    little-endian integer (any value in the CRC byte itself is ignored). `crc_seed_term` gives
    T^m(seed).
    """
    covered = [j for j in range(dlc) if j != crc_byte]
    m = len(covered)
    power = {j: m - i for i, j in enumerate(covered)}
    chunks, j = [], 0
    while j < dlc:
        if j == crc_byte:
            j += 1
            continue
        n = 2 if j + 1 < dlc and j + 1 != crc_byte else 1
        powers = tuple(power[j + q] for q in range(n))
        chunks.append((j, n, _chunk_table(powers)))
        j += n
    return chunks


def crc_seed_term(seed: int, dlc: int) -> int:
    """T^m(seed) for the m = dlc - 1 covered payload bytes (see `crc_chunks`)."""
    return _power(dlc - 1)[seed]


def next_counter(counter: int) -> int:
    """The alive counter after `counter` (0..14, wraps)."""
    return (counter + 1) % COUNTER_MODULO


# Outcome of a counter check, used by both firmware drivers and plant devices.
SEQ_OK = 0
SEQ_INITIAL = 1
SEQ_REPEATED = 2
SEQ_SKIPPED = 3


class CounterCheck:
    """Receiver-side sequence state of one E2E-protected message (profile 1 `DoCheck`).

    `check(counter)` classifies a frame that already passed its CRC; the reference moves to
    `counter` on OK/INITIAL and on SKIPPED (so one loss costs one rejected frame, not all that
    follow), but not on REPEATED.
    """

    __slots__ = ("last", "max_delta")

    def __init__(self, max_delta: int = 1) -> None:
        if not 1 <= max_delta < COUNTER_MODULO:
            raise ValueError(f"max_delta must be in 1..{COUNTER_MODULO - 1}")
        self.max_delta = max_delta
        self.last = -1  # waiting for first data

    def reset(self) -> None:
        """Forget the reference (after a timeout): the next frame resynchronises."""
        self.last = -1

    def check(self, counter: int) -> int:
        if self.last < 0:
            self.last = counter
            return SEQ_INITIAL
        delta = (counter - self.last) % COUNTER_MODULO
        if delta == 0:
            return SEQ_REPEATED
        self.last = counter
        return SEQ_OK if delta <= self.max_delta else SEQ_SKIPPED
