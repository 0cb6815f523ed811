"""What a lockstep run keeps beside its log: frames batched per tick, the metrics' topics in memory.

`FrameLog` buffers the frames the bus timelines' taps see and writes them once per tick, so the
recorder's encoding stays out of the firmware tasks that send them (the executive's execution
times are the firmware's own); frames and stamps are unchanged. `Capture` keeps (t_ns, message)
of the topics a scenario's metrics read, so the metrics come from the very messages logged.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from hal.codec import Protocol
from tools.logtools.series import LogSeries
from tools.recorder import Recorder


def firmware_ids(protocol: Protocol) -> set[int]:
    """Arbitration ids the firmware sends (SYNC and the RPDO commands)."""
    ids = {protocol.sync.frame_id}
    ids.update(protocol.node_message(n, "RPDO").frame_id for n in protocol.cylinders)
    return ids


class FrameLog:
    """Frames seen by the bus timelines' taps, written to the recorder once per tick.

    `compiled=False` writes them through `Recorder.frames` frame by frame (the reference of the
    compiled `Recorder.frame_batches`)."""

    def __init__(self, recorder: Recorder, tx_ids: set[int], compiled: bool = True) -> None:
        self._rec = recorder
        self._tx = frozenset(tx_ids)
        self.compiled = compiled
        # as `Recorder.frame_batches` takes them: every frame (t_ns, can_id, data) in tap order,
        # and the runs of one bus (bus, frames)
        self._frames: list[tuple[int, int, bytes]] = []
        self._spans: list[tuple[str, int]] = []

    def tap_frames(self, bus: str) -> Callable[[list[tuple[int, int, bytes]]], None]:
        """A `BusTimeline.tap_frames` for bus `bus`."""
        frames, spans = self._frames, self._spans

        def tap_frames(batch: list[tuple[int, int, bytes]]) -> None:
            frames.extend(batch)
            spans.append((bus, len(batch)))

        return tap_frames

    def tap(self, bus: str) -> Callable[[Any, int], None]:
        """A per-frame `BusTimeline.tap` for bus `bus` (same records as `tap_frames`)."""
        frames, spans = self._frames, self._spans

        def tap(msg, t_ns: int) -> None:
            frames.append((t_ns, msg.arbitration_id, bytes(msg.data)))
            spans.append((bus, 1))

        return tap

    def flush(self) -> None:
        self._rec.frame_batches(self._frames, self._spans, self._tx, compiled=self.compiled)
        self._frames.clear()
        self._spans.clear()


class Capture:
    """Keeps (t_ns, message) for the topics the metrics read, and the MPC's solve statistics."""

    def __init__(self, topics: set[str]) -> None:
        self._topics = topics
        self.records: dict[str, tuple[list[int], list[dict]]] = {t: ([], []) for t in topics}
        self.solve_times: list[float] = []
        self.status: dict[str, int] = {}

    def publish(self, topic: str, t_ns: int, msg: dict) -> None:
        if topic.endswith("/control"):
            st = msg.get("mpc_status", "none")
            if st != "none":
                self.status[st] = self.status.get(st, 0) + 1
                self.solve_times.append(msg.get("mpc_solve_time_s", 0.0))
        if topic in self._topics:
            ts, ms = self.records[topic]
            ts.append(t_ns)
            ms.append(dict(msg))  # publishers put fresh values in their reused dicts

    def series(self) -> LogSeries:
        return LogSeries(self.records)


class Tee:
    """Telemetry to the recorder and the in-memory capture."""

    def __init__(self, recorder: Recorder, capture: Capture) -> None:
        self._rec = recorder
        self._cap = capture

    def declare(
        self, topic: str, schema: dict, nondeterministic_fields: Sequence[str] = ()
    ) -> None:
        self._rec.declare(topic, schema, nondeterministic_fields)

    def publish(self, topic: str, t_ns: int, msg: dict) -> None:
        self._rec.publish(topic, t_ns, msg)
        self._cap.publish(topic, t_ns, msg)
