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

from hal.batch_codec import BatchEncoder, encode_rows
from hal.codec import Protocol
from hal.errors import ProtocolError
from hal.jit import kernel, registries_without_scipy
from hal.timeline import BusTimeline

MODE_BRAKE = 0  # hold / brake: the safe state
MODE_FORCE = 1  # track the commanded axial force


@kernel
def command_rows(forces, mode, lo, hi, counts, x, counters, sig, ctr_shift, crc_byte, seeds,
                 table, modulo, out):
    """One leg's RPDOs in one call: row 0 of `x` the drive modes, row 1 the forces f_i [N]
    saturated to [lo, hi] (counts[0] += 1 each) or, when not finite, 0 N with the brake
    (counts[1] += 1 each); then `encode_rows` (hal/batch_codec.py) into `out`. Returns its
    result (0: every frame encoded). `Actuator.write_reference` is the plain form."""
    for i in range(forces.shape[0]):
        f = forces[i]
        m = mode
        if not lo <= f <= hi:  # also true for NaN
            if not np.isfinite(f):
                f = 0.0
                m = MODE_BRAKE
                counts[1] += 1
            else:
                f = lo if f < lo else hi
                counts[0] += 1
        x[0, i] = m
        x[1, i] = f
    return encode_rows(x, counters, sig, ctr_shift, crc_byte, seeds, table, modulo, out)


def _warm_up(actuator: Actuator) -> None:
    """Load (or compile) `command_rows` at construction, not in the first `hal_tx` (once a
    process; the types `write` passes, on scratch copies so no counter moves)."""
    global _warm
    if not _warm:
        b = actuator._batch
        sig, shift, crc_byte, seeds, table, modulo, out = actuator._layout
        with registries_without_scipy():
            command_rows(np.zeros(len(b.codecs)), MODE_BRAKE, 0.0, 0.0, np.zeros(2, np.int64),
                         b.values.copy(), b.counters.copy(), sig, shift, crc_byte, seeds, table,
                         modulo, out.copy())
        _warm = True


_warm = False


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
        self._msg.data = b""  # immutable bytes (python-can makes a bytearray): a plain frame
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

    def __init__(self, protocol: Protocol, *, compiled: bool = True) -> None:
        self.compiled = compiled  # False: the plain-Python reference (`_encode_reference`)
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
        self._layout = self._batch.layout_args
        self._counts = np.zeros(2, dtype=np.int64)  # saturated, non-finite: totals
        if compiled:
            _warm_up(self)
        # command_rows' arguments after (forces, mode), bound once (a write is every cycle)
        self._rows_args = (self.force_min_n, self.force_max_n, self._counts,
                           self._batch.values, self._batch.counters, *self._layout)
        self._out = self._layout[-1]
        self._cuts = tuple(slice(i * c0.dlc, (i + 1) * c0.dlc) for i in range(len(self._msgs)))
        self._msg_cuts = tuple(zip(self._msgs, self._cuts, strict=True))
        self._modes = [MODE_BRAKE] * len(self._codecs)
        self._forces = [0.0] * len(self._codecs)
        self.writes = 0
        self.send_errors = 0  # command frames the bus refused (e.g. bus-off)
        self.last_send_error = ""

    @property
    def saturated(self) -> int:
        """Forces saturated to the DBC range so far."""
        return int(self._counts[0])

    @property
    def nonfinite(self) -> int:
        """Non-finite forces so far (braked with 0 N)."""
        return int(self._counts[1])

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
        if self.compiled and forces_n.__class__ is np.ndarray and forces_n.dtype == np.float64:
            if command_rows(forces_n, mode, *self._rows_args):
                # every value is finite once braked: the encoder cannot refuse one
                raise ProtocolError("RPDO batch: a value without a raw count")
            buf = self._out.tobytes()  # the six frames back to back (BatchEncoder.frames)
            for msg, cut in self._msg_cuts:
                msg.data = buf[cut]
        else:
            frames = self._encode_reference(forces_n, mode)
            for msg, data in zip(self._msgs, frames, strict=True):
                msg.data = data
        failed, why = _send(bus, self._msgs, now_ns, timeline)
        if failed:
            self.send_errors += failed
            self.last_send_error = why
        self.writes += 1

    def _encode_reference(self, forces_n: Sequence[float], mode: int) -> list[bytes]:
        """Saturate, brake the non-finite and encode, plain Python (what `command_rows` is
        held to; also the path of a force sequence that is not a float64 array)."""
        lo, hi = self.force_min_n, self.force_max_n
        modes, fs = self._modes, self._forces
        values = forces_n.tolist() if isinstance(forces_n, np.ndarray) else forces_n
        for i in range(len(self._msgs)):
            f = float(values[i])
            m = mode
            if not lo <= f <= hi:  # also true for NaN
                if not math.isfinite(f):
                    f, m = 0.0, MODE_BRAKE
                    self._counts[1] += 1
                else:
                    f = lo if f < lo else hi
                    self._counts[0] += 1
            modes[i] = m
            fs[i] = f
        batch = self._batch
        batch.values[0] = modes
        batch.values[1] = fs
        return batch.encode_reference() if not self.compiled else batch.encode()
