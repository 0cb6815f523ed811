"""The real-time run's log: telemetry encoded at once, written to the MCAP file in slack.

Log time = firmware clock (monotonic ns since boot) + `epoch_offset_ns` (the wall clock at
boot), so the log carries wall-clock time on one monotonic base. Without a recorder nothing is
encoded (dry runs, benchmarks).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence

from firmware.telemetry import array_of, integer, obj, string
from tools.logtools.log_format import encode_message
from tools.recorder import Recorder

JITTER_TOPIC = "/rt/jitter"


class DeferredLog:
    """The firmware's telemetry sink on a real bus: encode now, write in slack (`drain`)."""

    def __init__(self, recorder: Recorder | None, epoch_offset_ns: int) -> None:
        self.recorder = recorder
        self.offset = epoch_offset_ns
        self._pending: deque[tuple] = deque()

    def declare(
        self, topic: str, schema: dict, nondeterministic_fields: Sequence[str] = ()
    ) -> None:
        if self.recorder is not None:
            self.recorder.declare(topic, schema, nondeterministic_fields)

    def publish(self, topic: str, t_ns: int, msg: dict) -> None:
        if self.recorder is not None:
            self._pending.append((topic, t_ns, encode_message(msg)))

    def frame(self, bus: str, t_ns: int, can_id: int, data: bytes, direction: str) -> None:
        if self.recorder is not None:
            self._pending.append((bus, t_ns, can_id, data, direction))

    @property
    def pending(self) -> int:
        return len(self._pending)

    def drain(self, limit: int | None = None) -> int:
        """Write up to `limit` buffered records (all by default) to the recorder."""
        rec, q, off = self.recorder, self._pending, self.offset
        n = len(q) if limit is None else min(limit, len(q))
        for _ in range(n):
            item = q.popleft()
            if len(item) == 3:
                topic, t, data = item
                rec.write_encoded(rec.channel_id(topic), t + off, data)  # encoded in publish
            else:
                bus, t, can_id, data, d = item
                rec.frame(bus, t + off, can_id, data, d)
        return n


def jitter_schema() -> dict:
    return obj(
        "real-time cycle timing over the last window of cycles (wall-clock: nondeterministic)",
        cycles=integer("cycles run so far"),
        window=integer("cycles in this window"),
        lateness_p50_ns=integer("ns; wake-up after the deadline, median over the window"),
        lateness_p99_ns=integer("ns; 99th percentile over the window"),
        lateness_max_ns=integer("ns; worst over the window"),
        compute_p50_ns=integer("ns; firmware phases (sync + compute + write), median"),
        compute_p99_ns=integer("ns; firmware phases, 99th percentile"),
        overruns=integer("cycles so far that ended after their deadline"),
        skipped=integer("deadlines skipped so far (overrun policy)"),
        window_timeouts=integer("cycles so far whose sensor frames were not all in by the window"),
        late_frames=array_of(
            obj("one bus", bus=string("bus name"), count=integer("frames")),
            description="frames so far that missed their window, per bus"),
        gc_collections=integer("young-generation collections run in slack so far"),
        mode=string("firmware mode at the end of the window"),
    )
