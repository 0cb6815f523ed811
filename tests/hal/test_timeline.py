"""hal/timeline.py: frame length with worst-case bit stuffing and the busy-until time stamps."""

import itertools

import can
import pytest

from hal.bus import open_sim_pair, timestamp_ns
from hal.timeline import BusTimeline, frame_bits


def test_frame_bits_match_the_hand_calculation():
    # 8 bytes: 34 + 64 + 13 + floor(97 / 4) = 135 (SOF+11 ID+RTR+IDE+r0+4 DLC+15 CRC = 34 stuffed)
    assert frame_bits(8) == 135
    assert frame_bits(0) == 34 + 13 + 33 // 4 == 55
    assert frame_bits(4) == 34 + 32 + 13 + 65 // 4 == 95
    assert frame_bits(8, extended=True) == 160
    assert frame_bits(8, worst_case=False) == 111
    with pytest.raises(ValueError):
        frame_bits(9)


def test_batch_goes_in_arbitration_order_spaced_by_serialisation_time():
    fw, rx = open_sim_pair("timeline-test", "leg0")
    try:
        tl = BusTimeline(1_000_000)
        msgs = [
            can.Message(arbitration_id=i, data=bytes(8), is_extended_id=False)
            for i in (0x186, 0x181, 0x183)
        ]
        msgs.append(can.Message(arbitration_id=0x201, data=bytes(4), is_extended_id=False))
        stamps = tl.stamp_and_send(fw, msgs, 1_000_000)
        # returned in the caller's order; the wire order is by identifier
        assert stamps == [
            1_000_000 + 132_000 + 270_000,
            1_000_000 + 132_000,
            1_000_000 + 132_000 + 135_000,
            1_000_000 + 405_000 + 92_000,
        ]
        got = [rx.recv(timeout=0) for _ in range(4)]
        assert [m.arbitration_id for m in got] == [0x181, 0x183, 0x186, 0x201]
        t = [timestamp_ns(m) for m in got]
        assert [b - a for a, b in itertools.pairwise(t)] == [135_000, 135_000, 95_000]
        assert tl.busy_until_ns == t[-1] + 3_000
        # a batch ready before the bus is idle waits for it
        later = tl.stamp_and_send(
            fw, [can.Message(arbitration_id=0x80, dlc=0, is_extended_id=False)], 0
        )
        assert later == [t[-1] + 3_000 + 52_000]
        assert tl.frames == 5 and tl.bits == 3 * 135 + 95 + 55
    finally:
        fw.shutdown()
        rx.shutdown()


def test_slower_bitrate_rounds_up_to_whole_ns():
    tl = BusTimeline(800_000)  # 1.25 us per bit
    assert tl.bits_ns(135) == 168_750
    assert BusTimeline(3_000_000).bits_ns(1) == 334


class _OneByOne(can.BusABC):
    """A bus without `send_batch`: the timeline sends frame by frame to it."""

    def __init__(self, inner):
        self.inner = inner
        super().__init__(channel=None)

    def send(self, msg, timeout=None):
        self.inner.send(msg)

    def _recv_internal(self, timeout):
        return None, False


def _burst(k):
    """Six frames out of order, with `bytes` payloads as the drivers set them (plain frames)."""
    ids = (0x186, 0x181, 0x183, 0x185, 0x182, 0x184)
    msgs = [can.Message(arbitration_id=i, dlc=8, is_extended_id=False) for i in ids]
    for j, m in enumerate(msgs):
        m.data = bytes([k, j] * 4)
    return msgs


def test_a_bus_with_send_batch_gets_the_stamps_taps_and_counters_of_frame_by_frame():
    outcomes = []
    for batched in (True, False):
        fw, rx = open_sim_pair(f"timeline-batch-{batched}", "leg0")
        try:
            tl = BusTimeline(1_000_000)
            tapped = []
            tl.tap = lambda m, t, seen=tapped: seen.append((m.arbitration_id, bytes(m.data), t))
            bus = fw if batched else _OneByOne(fw)
            stamps = [tl.stamp_and_send(bus, _burst(k), 1_000_000 * k) for k in range(3)]
            got = [(m.arbitration_id, bytes(m.data), timestamp_ns(m)) for m in rx.drain()]
            fw.state = can.BusState.ERROR  # refused: no wire time, no tap, counted per frame
            refused = tl.stamp_and_send(bus, _burst(9), 5_000_000)
            outcomes.append((stamps, got, tapped, refused, tl.frames, tl.bits, tl.send_errors,
                             tl.busy_until_ns))
        finally:
            for b in {bus, fw, rx}:
                b.shutdown()
    assert outcomes[0] == outcomes[1]
    stamps, got, tapped, refused, frames, _, errors, _ = outcomes[0]
    assert refused == [-1] * 6 and errors == 6 and frames == 18
    assert got == tapped and [g[0] for g in got[:6]] == sorted(g[0] for g in got[:6])
