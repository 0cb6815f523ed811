"""Firmware-side transmit drivers: the SYNC that starts a cycle and the six strut force commands.

Both reuse preallocated `can.Message` objects (python-can's send copies what it needs: the
lockstep and virtual buses copy per receiver, a real interface copies into its driver). A frame
the bus refuses (`can.CanError`: bus-off, a full queue) never raises out of a driver: it is
counted in `send_errors` with the reason in `last_send_error`, for the firmware to act on.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import can
import numpy as np

from hal.batch_codec import BatchEncoder
from hal.codec import Protocol
from hal.errors import ProtocolError
from hal.timeline import BusTimeline

MODE_BRAKE = 0  # hold / brake: the safe state
MODE_FORCE = 1  # track the commanded axial force


def _send(
    bus: can.BusABC, msgs: list[can.Message], now_ns: int, timeline: BusTimeline | None
) -> tuple[int, str]:
    """Send a batch; returns (frames the bus refused, the first refusal's reason)."""
    if timeline is not None:
        before = timeline.send_errors
        timeline.stamp_and_send(bus, msgs, now_ns)
        failed = timeline.send_errors - before
        return failed, (timeline.last_send_error if failed else "")
    # without a timeline (a real bus) the interface stamps; keep arbitration order anyway
    failed, why = 0, ""
    for m in msgs:
        m.timestamp = now_ns / 1e9
        try:
            bus.send(m)
        except can.CanError as e:
            failed += 1
            why = why or (str(e).splitlines()[0] if str(e) else type(e).__name__)
    return failed, why


class SyncSender:
    """Sends the CANopen SYNC (0x080, no payload) on one bus."""

    def __init__(self, protocol: Protocol) -> None:
        c = protocol.sync
        self._msg = can.Message(
            arbitration_id=c.frame_id, is_extended_id=False, dlc=c.dlc, data=b""
        )
        self._batch = [self._msg]
        self.sent = 0
        self.send_errors = 0  # SYNCs the bus refused (e.g. bus-off)
        self.last_send_error = ""

    def send(self, bus: can.BusABC, now_ns: int, timeline: BusTimeline | None = None) -> None:
        failed, why = _send(bus, self._batch, now_ns, timeline)
        if failed:
            self.send_errors += failed
            self.last_send_error = why
        self.sent += 1


class Actuator:
    """The six cylinder drives of one leg bus, commanded through their RPDOs.

    `write` sends, in node order (= arbitration order), one E2E-protected RPDO per drive with its
    own alive counter, the six encoded in one compiled call (hal/batch_codec.py). Forces are
    saturated to the DBC range of `force_cmd` (counted in `saturated`); a non-finite force
    commands that strut's brake with zero force instead (counted in `nonfinite`), so a numerical
    fault upstream lands in the safe state.
    """

    def __init__(self, protocol: Protocol) -> None:
        self._codecs = [protocol.node_message(n, "RPDO") for n in protocol.cylinders]
        c0 = self._codecs[0]
        if c0.payload_names != ("drive_mode", "force_cmd"):
            raise ProtocolError(
                f"RPDO payload must be (drive_mode, force_cmd), got {c0.payload_names}"
            )
        spec = c0.spec.signal("force_cmd")
        self.force_min_n = spec.minimum
        self.force_max_n = spec.maximum
        self._msgs = [
            can.Message(
                arbitration_id=c.frame_id, is_extended_id=False, dlc=c.dlc, data=bytes(c.dlc)
            )
            for c in self._codecs
        ]
        self._batch = BatchEncoder(self._codecs)  # rows: drive_mode, force_cmd
        self._modes = [MODE_BRAKE] * len(self._codecs)
        self._forces = [0.0] * len(self._codecs)
        self.saturated = 0
        self.nonfinite = 0
        self.writes = 0
        self.send_errors = 0  # command frames the bus refused (e.g. bus-off)
        self.last_send_error = ""

    def write(
        self,
        bus: can.BusABC,
        forces_n: Sequence[float],
        mode: int,
        now_ns: int,
        timeline: BusTimeline | None = None,
    ) -> None:
        """Command axial forces f_i [N] (positive pushes) with `mode` 0 = brake or 1 = force."""
        if mode not in (MODE_BRAKE, MODE_FORCE):
            raise ProtocolError(f"drive mode must be 0 (brake) or 1 (force), got {mode!r}")
        if len(forces_n) != len(self._codecs):
            raise ProtocolError(f"expected {len(self._codecs)} forces, got {len(forces_n)}")
        lo, hi = self.force_min_n, self.force_max_n
        msgs, modes, fs = self._msgs, self._modes, self._forces
        values = forces_n.tolist() if isinstance(forces_n, np.ndarray) else forces_n
        for i in range(len(msgs)):
            f = float(values[i])
            m = mode
            if not lo <= f <= hi:  # also true for NaN
                if not math.isfinite(f):
                    f, m = 0.0, MODE_BRAKE
                    self.nonfinite += 1
                else:
                    f = lo if f < lo else hi
                    self.saturated += 1
            modes[i] = m
            fs[i] = f
        batch = self._batch
        batch.values[0] = modes
        batch.values[1] = fs
        for msg, data in zip(msgs, batch.encode(), strict=True):
            msg.data = data
        failed, why = _send(bus, msgs, now_ns, timeline)
        if failed:
            self.send_errors += failed
            self.last_send_error = why
        self.writes += 1
