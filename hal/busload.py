"""Worst-case bus load of each bus, computed from the DBC's message timing and `frame_bits`.

Rates: `control` messages (SYNC, TPDO, RPDO) once per control period, `rate` messages at their
`GenMsgCycleTime` (IMU, heartbeats), `event` messages (EMCY) are not counted (they are sent only
on a fault). Each frame counts its worst-case stuffed length including the interframe space.
Design limit: 60 % worst case (DESIGN.md); above 100 % a classic CAN bus cannot carry the traffic.
"""

from __future__ import annotations

from dataclasses import dataclass

from hal.codec import Protocol
from hal.timeline import frame_bits

DESIGN_LIMIT_PCT = 60.0


@dataclass(frozen=True)
class FrameLoad:
    name: str
    frame_id: int
    dlc: int
    bits: int  # worst case, stuffed, incl. interframe space
    per_s: float

    @property
    def bits_per_s(self) -> float:
        return self.bits * self.per_s


@dataclass(frozen=True)
class BusLoad:
    bus: str
    frames: tuple[FrameLoad, ...]
    bitrate: int

    @property
    def frames_per_s(self) -> float:
        return sum(f.per_s for f in self.frames)

    @property
    def bits_per_s(self) -> float:
        return sum(f.bits_per_s for f in self.frames)

    @property
    def load_pct(self) -> float:
        return 100.0 * self.bits_per_s / self.bitrate

    @property
    def status(self) -> str:
        if self.load_pct > 100.0:
            return "cannot be carried"
        if self.load_pct > DESIGN_LIMIT_PCT:
            return f"over the {DESIGN_LIMIT_PCT:.0f} % limit"
        return "ok"

    def as_dict(self) -> dict:
        return {
            "bus": self.bus,
            "frames_per_s": self.frames_per_s,
            "bits_per_s": self.bits_per_s,
            "load_pct": self.load_pct,
            "status": self.status,
            "frames": [
                {"name": f.name, "id": f.frame_id, "dlc": f.dlc, "bits": f.bits, "per_s": f.per_s}
                for f in self.frames
            ],
        }


def bus_load(protocol: Protocol, kind: str, bus: str, period_s: float, bitrate: int) -> BusLoad:
    """Load of one bus of `kind` ('leg' or 'body') at control period `period_s` and `bitrate`."""
    if period_s <= 0 or bitrate <= 0:
        raise ValueError("period and bitrate must be positive")
    frames = []
    for c in protocol.bus_messages(kind):
        spec = c.spec
        if spec.trigger == "control":
            per_s = 1.0 / period_s
        elif spec.trigger == "rate":
            per_s = 1000.0 / spec.cycle_time_ms
        else:
            continue
        frames.append(FrameLoad(spec.name, spec.frame_id, spec.dlc, frame_bits(spec.dlc), per_s))
    return BusLoad(bus, tuple(frames), int(bitrate))


def all_bus_loads(
    protocol: Protocol, period_s: float, bitrate: int, n_legs: int = 4
) -> list[BusLoad]:
    """leg0..leg{n_legs-1} (identical layout) and body."""
    out = [bus_load(protocol, "leg", f"leg{i}", period_s, bitrate) for i in range(n_legs)]
    out.append(bus_load(protocol, "body", "body", period_s, bitrate))
    return out
