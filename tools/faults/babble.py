"""A babbling node: its frames, and the bus timeline on which they win arbitration."""

from __future__ import annotations

from collections.abc import Sequence

import can

from hal.timeline import BusTimeline, frame_bits
from tools.faults.fault_spec import FaultSpec
from tools.faults.fault_state import FaultState
from tools.faults.frame_faults import can_frame

FW_END, PLANT_END = -1, -2  # keys of each end's count of flood frames handed over (st.frozen)


def babble_frames(st: FaultState, upto_ns: int, end: int = FW_END) -> list[can.Message]:
    """The babbler's frames stamped up to `upto_ns` not yet handed to `end` (see BabbleTimeline);
    `st.frames` counts the firmware end's."""
    s = st.spec
    dur, period = babble_timing(s, st.bitrate)
    k0 = st.frozen.get(end, 0)
    out = []
    k = k0
    while s.start_ns + k * period + dur <= upto_ns:
        out.append(can_frame(s.opt("id"), bytes(s.opt("dlc")), s.start_ns + k * period + dur))
        k += 1
    st.frozen[end] = k
    if end == FW_END:
        st.frames += k - k0
    return out


def babble_timing(s: FaultSpec, bitrate: int) -> tuple[int, int]:
    """(frame duration incl. interframe space, frame period) of a babbler, ns."""
    dur = -(-frame_bits(s.opt("dlc")) * 1_000_000_000 // bitrate)
    return dur, max(dur, round(dur / s.opt("load")))


class BabbleTimeline(BusTimeline):
    """A bus timeline with a babbling node: its frames (identifier `id`, every `period`) win
    arbitration against every higher identifier, so a frame that would start during one waits for
    its end (a flood at load 1 blocks the bus for the whole window). The babbler's own schedule is
    fixed (it does not back off behind frames that won the bus in a gap): an approximation that
    only makes the flood slightly heavier than `load`. Every frame it holds back, directly or
    behind the backlog it leaves (until the bus is next found idle after the window), is noted in
    `state.delayed` (id, stamp): the drives' end reads those only once their stamp has passed."""

    def __init__(self, bitrate: int, state: FaultState) -> None:
        super().__init__(bitrate)
        self._st = state
        s = state.spec
        self.babble_id = s.opt("id")
        self.babble_dur, self.babble_period = babble_timing(s, bitrate)
        self._backlog = False  # from the flood's first win until the bus is next found idle

    def _free_at(self, t: int) -> int:
        """When a lower-priority frame ready at `t` gets the bus."""
        s = self._st.spec
        if not s.start_ns <= t < s.end_ns:
            return t
        if self.babble_period == self.babble_dur:
            return s.end_ns  # a continuous flood: nothing of lower priority gets on
        b = s.start_ns + (t - s.start_ns) // self.babble_period * self.babble_period
        return b + self.babble_dur if t < b + self.babble_dur else t

    def stamp_and_send(
        self, bus: can.BusABC, messages: Sequence[can.Message], earliest_ns: int
    ) -> list[int]:
        order = sorted(range(len(messages)), key=lambda i: messages[i].arbitration_id)
        stamps = [0] * len(messages)
        end_ns = self._st.spec.end_ns
        for i in order:
            msg = messages[i]
            waits = self.busy_until_ns > earliest_ns  # the bus was taken when it was ready
            if not waits and earliest_ns >= end_ns:
                self._backlog = False  # idle again after the flood
            t = max(self.busy_until_ns, earliest_ns)
            pushed = False
            if msg.arbitration_id > self.babble_id:
                free = self._free_at(t)
                if free > t:
                    self._backlog = True
                pushed, t = self._backlog and (waits or free > t), free
                self.busy_until_ns = max(self.busy_until_ns, t)
            stamps[i] = super().stamp_and_send(bus, [msg], t)[0]
            if pushed:
                self._st.delayed.add((msg.arbitration_id, stamps[i]))
        return stamps
