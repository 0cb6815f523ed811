"""hal/timeline.py: frame length with worst-case bit stuffing and the busy-until time stamps."""

import itertools

import can
import pytest

from hal.bus import open_sim_pair, timestamp_ns
from hal.timeline import BusTimeline, TxQueue, frame_bits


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


def test_a_tx_queue_puts_its_batches_on_the_wire_only_at_flush_as_an_immediate_send_would():
    def batches(data):
        return [
            ([can.Message(arbitration_id=i, data=data, is_extended_id=False)
              for i in (0x183, 0x181)], 1_000_000),
            ([can.Message(arbitration_id=0x80, dlc=0, is_extended_id=False)], 0),
        ]

    wires = []
    for queued in (False, True):
        fw, rx = open_sim_pair(f"txqueue-test-{queued}", "leg0")
        try:
            tl = BusTimeline(1_000_000)
            tapped = []
            tl.tap = lambda m, t, tapped=tapped: tapped.append((m.arbitration_id, bytes(m.data), t))
            q = TxQueue({"leg0": tl}, "leg0")
            sender = q if queued else tl
            for msgs, ready in batches(bytes(8)):
                sender.stamp_and_send(fw, msgs, ready)
                for m in msgs:  # the driver reuses its messages: the wire has what was queued
                    m.data = bytes([0xFF] * m.dlc)
            if queued:
                assert q.pending == 2 and tl.frames == 0 and not tapped
                assert rx.recv(timeout=0) is None
                q.flush()
                assert q.pending == 0
            got = [(m.arbitration_id, bytes(m.data), timestamp_ns(m))
                   for m in iter(lambda rx=rx: rx.recv(timeout=0), None)]
            assert got == tapped
            wires.append((got, tl.busy_until_ns, tl.frames, tl.bits))
        finally:
            fw.shutdown()
            rx.shutdown()
    assert wires[0] == wires[1]
    assert [c for c, _, _ in wires[0][0]] == [0x181, 0x183, 0x80]
    assert all(d == bytes(8) for c, d, _ in wires[0][0] if c != 0x80)
