"""The lockstep CAN bus: a python-can interface (`lockstep`) for single-process simulation.

Every `LockstepBus` opened on the same `channel` (any hashable) is one node on one wire: a frame
sent by one endpoint is delivered to every other open endpoint (and to itself with
`receive_own_messages=True`), in send order, as its own `can.Message` (`is_rx=True`, `channel`
set), like python-can's `virtual` interface. It differs from `virtual` where lockstep simulation
needs speed and a realistic controller state, never in what a receiver reads:

- delivery is a `collections.deque` append instead of a `deepcopy` into a `queue.Queue` per
  receiver. A plain data frame (standard identifier, immutable `bytes` payload of `dlc` bytes, no
  remote/error/FD flags) travels as one shared `(timestamp_s, arbitration_id, data)` tuple: no
  `can.Message` is built per frame per receiver unless a reader asks for one (`recv`, `drain`).
  Anything else travels as a shallow copy (a `bytearray` payload copied). `drain_frames()` hands the
  pending entries over as they are (tuples and messages, oldest first): the lockstep drivers'
  one call per cycle; `send_frames(frames)` is `send` of a batch of plain frames in one call
  (what `hal.timeline.BusTimeline` uses for an unwrapped lockstep endpoint);
- the time stamp the sender set is always kept (`virtual`'s `preserve_timestamps=True`): in
  lockstep a frame's `timestamp` is sim time (`hal.timeline.BusTimeline` sets it);
- each endpoint has a controller state (`state`, python-can's `BusState`) that can be set, as a
  fault would: `ERROR` is bus-off (`send` raises `can.CanOperationError`, nothing is received),
  `PASSIVE` is error-passive (frames still flow). Every change puts a SocketCAN-style error frame
  (`is_error_frame`, error class in `arbitration_id`, `hal.error_frames`) in that endpoint's own
  receive queue, so a receiver sees the change the way it does on a Linux bus in deploy.

Blocking `recv(timeout>0)` waits on a condition, so python-can tools that read from a thread (a
`can.Notifier`, `can.Logger`) work; the lockstep harness itself only ever polls with timeout 0.

Registered as python-can interface `lockstep` through the `can.interface` entry point of
pyproject.toml: `can.Bus(interface="lockstep", channel="leg0")`.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Hashable
from typing import Any

import can
from can import BusState, CanOperationError, Message

from hal.error_frames import error_frame

INTERFACE = "lockstep"

# options python-can or a config file pass to any interface: the wire time is hal.timeline's and
# time stamps are always kept, so these change nothing here
_IGNORED_OPTIONS = frozenset({"bitrate", "data_bitrate", "fd", "preserve_timestamps"})

_channels: dict[Hashable, list[LockstepBus]] = {}
_channels_lock = threading.Lock()
_BUS_OFF = BusState.ERROR
_new = object.__new__

Frame = tuple[float, int, bytes]
"""A plain data frame as delivered: (timestamp_s, arbitration_id, data); see the module doc."""


class LockstepBus(can.BusABC):
    """One endpoint (controller) on a lockstep channel; see the module docstring."""

    def __init__(
        self,
        channel: Hashable = "lockstep-0",
        receive_own_messages: bool = False,
        can_filters: can.typechecking.CanFilters | None = None,
        **kwargs: Any,
    ) -> None:
        unknown = sorted(set(kwargs) - _IGNORED_OPTIONS)
        if unknown:
            raise ValueError(f"lockstep bus: unknown option(s) {', '.join(unknown)}")
        self.channel_id = channel
        self.channel_info = f"lockstep bus channel {channel}"
        self.receive_own_messages = bool(receive_own_messages)
        self._queue: deque[Frame | Message] = deque()
        self._cv = threading.Condition()
        self._waiters = 0
        self._state = BusState.ACTIVE
        self._last_timestamp = 0.0  # of the last frame this endpoint sent
        self._targets: tuple[LockstepBus, ...] = ()
        self.sent = 0
        self.dropped = 0  # frames not taken in while this endpoint was bus-off
        super().__init__(channel=channel, can_filters=can_filters)
        with _channels_lock:
            _channels.setdefault(channel, []).append(self)
            _rewire(channel)

    # -- python-can BusABC -------------------------------------------------------------------
    def send(self, msg: Message, timeout: float | None = None) -> None:
        """Deliver `msg` to every other endpoint now (lockstep: the wire time is the timeline's)."""
        if self._is_shutdown:
            raise CanOperationError(f"{self.channel_info}: bus is shut down")
        if self._state is _BUS_OFF:
            raise CanOperationError(f"{self.channel_info}: bus-off, cannot transmit")
        data = msg.data
        ts = msg.timestamp
        self._last_timestamp = ts
        plain = (
            type(data) is bytes
            and msg.dlc == len(data)
            and not (msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame or msg.is_fd
                     or msg.bitrate_switch or msg.error_state_indicator)
        )
        frame = (ts, msg.arbitration_id, data) if plain else None  # one immutable entry for all
        for peer in self._targets:
            if peer._state is _BUS_OFF:
                peer.dropped += 1
                continue
            if frame is not None and peer is not self:
                peer._queue.append(frame)
            else:
                peer._queue.append(_copy(msg, self.channel_id, peer is not self))
            if peer._waiters:
                with peer._cv:
                    peer._cv.notify_all()
        self.sent += 1

    def send_frames(self, frames: list[Frame]) -> bool:
        """Deliver plain data frames `(timestamp_s, arbitration_id, data)` (standard identifier,
        `bytes` payload, no flags), in order, as `send` of each would: one call per batch. False,
        with nothing delivered, when this endpoint cannot take the batch whole (shut down,
        bus-off, or receiving its own messages, which get a `can.Message` copy each): then send
        frame by frame, which raises or copies as `send` does."""
        if self._is_shutdown or self._state is _BUS_OFF or self.receive_own_messages:
            return False
        if not frames:
            return True
        self._last_timestamp = frames[-1][0]
        for peer in self._targets:
            if peer._state is _BUS_OFF:
                peer.dropped += len(frames)
                continue
            peer._queue.extend(frames)
            if peer._waiters:
                with peer._cv:
                    peer._cv.notify_all()
        self.sent += len(frames)
        return True

    def recv(self, timeout: float | None = None) -> Message | None:
        """The next frame, or None; `timeout=0` (the lockstep case) never waits."""
        if self._filters is None and not self._is_shutdown:
            q = self._queue
            if q:
                e = q.popleft()
                return frame_message(e, self.channel_id) if e.__class__ is tuple else e
            if timeout == 0:
                return None
        if self._is_shutdown:
            raise CanOperationError(f"{self.channel_info}: bus is shut down")
        return super().recv(timeout)

    def drain(self) -> list[Message]:
        """Every frame pending now, oldest first (what `recv(timeout=0)` in a loop would return,
        in one call: a lockstep receiver polls once per cycle and takes everything)."""
        if self._is_shutdown:
            raise CanOperationError(f"{self.channel_info}: bus is shut down")
        ch = self.channel_id
        return [frame_message(e, ch) if e.__class__ is tuple else e for e in self.drain_frames()]

    def drain_frames(self) -> list[Frame | Message]:
        """Every entry pending now, oldest first, as delivered: a plain data frame as its
        `(timestamp_s, arbitration_id, data)` tuple, any other frame as its `can.Message`
        (filters applied). The same frames `drain` returns, without building the messages."""
        if self._is_shutdown:
            raise CanOperationError(f"{self.channel_info}: bus is shut down")
        q = self._queue
        if self._filters is None:
            out = list(q)
            q.clear()
            return out
        out = []
        while (msg := self._next_matching()) is not None:
            out.append(msg)
        return out

    def _recv_internal(self, timeout: float | None) -> tuple[Message | None, bool]:
        msg = self._next_matching()
        if msg is not None or (timeout is not None and timeout <= 0):
            return msg, True
        deadline = None if timeout is None else time.monotonic() + timeout
        with self._cv:
            self._waiters += 1
            try:
                while msg is None and not self._is_shutdown:
                    left = None if deadline is None else deadline - time.monotonic()
                    if left is not None and left <= 0:
                        break
                    self._cv.wait_for(lambda: bool(self._queue) or self._is_shutdown, left)
                    msg = self._next_matching()
            finally:
                self._waiters -= 1
        return msg, True

    def _next_matching(self) -> Message | None:
        """Pop frames until one passes the filters (software filtering, as python-can's)."""
        q = self._queue
        while q:
            e = q.popleft()
            msg = frame_message(e, self.channel_id) if e.__class__ is tuple else e
            if self._filters is None or self._matches_filters(msg):
                return msg
        return None

    @property
    def state(self) -> BusState:
        """The controller state: ACTIVE, PASSIVE (error-passive) or ERROR (bus-off)."""
        return self._state

    @state.setter
    def state(self, new_state: BusState) -> None:
        """Enter `new_state` at the time stamp of the last frame any endpoint sent on the wire."""
        with _channels_lock:
            peers = _channels.get(self.channel_id, [self])
            t = max(p._last_timestamp for p in peers)
        self.set_state(new_state, t)

    def set_state(self, new_state: BusState, timestamp: float) -> None:
        """Enter `new_state` at `timestamp` (s); the change is reported as an error frame."""
        if not isinstance(new_state, BusState):
            raise ValueError(f"state must be a can.BusState (got {new_state!r})")
        if new_state is self._state:
            return
        self._state = new_state
        self._queue.append(error_frame(new_state, timestamp, self.channel_id))
        if self._waiters:
            with self._cv:
                self._cv.notify_all()

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        super().shutdown()
        with _channels_lock:
            peers = _channels.get(self.channel_id, [])
            if self in peers:
                peers.remove(self)
            if peers:
                _rewire(self.channel_id)
            else:
                _channels.pop(self.channel_id, None)
        self._targets = ()
        with self._cv:
            self._cv.notify_all()

    @staticmethod
    def _detect_available_configs() -> list[can.typechecking.AutoDetectedConfig]:
        with _channels_lock:
            return [{"interface": INTERFACE, "channel": ch} for ch in _channels]


def _copy(msg: Message, channel: Hashable, is_rx: bool) -> Message:
    """A receiver's own copy of `msg` (a `bytearray` payload copied: nobody's edit reaches
    another)."""
    c = _new(Message)
    c.timestamp = msg.timestamp
    c.arbitration_id = msg.arbitration_id
    c.is_extended_id = msg.is_extended_id
    c.is_remote_frame = msg.is_remote_frame
    c.is_error_frame = msg.is_error_frame
    c.channel = channel
    c.dlc = msg.dlc
    data = msg.data
    c.data = data if type(data) is bytes else bytearray(data)
    c.is_fd = msg.is_fd
    c.is_rx = is_rx
    c.bitrate_switch = msg.bitrate_switch
    c.error_state_indicator = msg.error_state_indicator
    return c


def frame_message(frame: Frame, channel: Hashable) -> Message:
    """The received `can.Message` of a plain data frame entry."""
    ts, can_id, data = frame
    c = _new(Message)
    c.timestamp = ts
    c.arbitration_id = can_id
    c.is_extended_id = False
    c.is_remote_frame = False
    c.is_error_frame = False
    c.channel = channel
    c.dlc = len(data)
    c.data = data
    c.is_fd = False
    c.is_rx = True
    c.bitrate_switch = False
    c.error_state_indicator = False
    return c


def _rewire(channel: Hashable) -> None:
    """Recompute who receives what on `channel` (called with the lock held)."""
    peers = _channels[channel]
    for bus in peers:
        bus._targets = tuple(p for p in peers if p is not bus or bus.receive_own_messages)
