"""What the drives were told: the RPDO commands reaching the plant, decoded (drive mode per strut).

The one place in tools/ that decodes a drive mode, for plant-serve's status and its closing line.
"""

from __future__ import annotations

from typing import Any

import can

from hal.codec import Protocol
from hal.tx import MODE_BRAKE, MODE_FORCE

NO_COMMAND = -1
"""`last_modes` of a strut that has received no command yet."""
MODE_NAMES = {MODE_BRAKE: "BRAKE", MODE_FORCE: "FORCE", NO_COMMAND: "none"}


def mode_name(mode: int) -> str:
    """BRAKE, FORCE, none (no command yet), or the number of an unknown mode."""
    return MODE_NAMES.get(mode, str(mode))


class DriveMonitor:
    """Decodes the RPDO commands reaching the plant: last drive mode per strut, frame counts."""

    def __init__(self, protocol: Protocol, n_legs: int) -> None:
        self._rpdo = {}
        for n in protocol.cylinders:
            c = protocol.node_message(n, "RPDO")
            self._rpdo[c.frame_id] = (n.strut, c)
        self.last_modes = {f"leg{i}": [NO_COMMAND] * 6 for i in range(n_legs)}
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
        if mode == MODE_BRAKE:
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
