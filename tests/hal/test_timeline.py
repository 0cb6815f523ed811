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


class _Proxy(can.BusABC):
    """A bus that is not a `LockstepBus` (as a fault injector's): the frame-by-frame path."""

    def __init__(self, raw):
        self.raw = raw
        super().__init__(channel="proxy")

    def send(self, msg, timeout=None):
        self.raw.send(msg, timeout)

    def shutdown(self):
        super().shutdown()

    def _recv_internal(self, timeout):
        return self.raw.recv(0), False


def test_a_lockstep_batch_in_one_delivery_gives_the_frame_by_frame_wire_and_taps():
    # the lockstep bus takes a plain batch whole; through a proxy the same batches go frame by
    # frame: stamps, deliveries (order, payload, stamp), taps and the timeline's figures agree
    def batches():
        out = []
        for k, ids in enumerate(((0x186, 0x181, 0x183), (0x80,), (0x701, 0x702), (0x201, 0x202))):
            msgs = [can.Message(arbitration_id=i, data=bytes([i & 0xFF, k] * (1 + i % 4)),
                                is_extended_id=False) for i in ids]
            for m in msgs:
                m.data = bytes(m.data)  # immutable bytes, as the drivers hand them over
            out.append((msgs, k * 400_000))
        return out

    wires = []
    for proxied in (False, True):
        fw, rx = open_sim_pair(f"plain-batch-{proxied}", "leg0", "lockstep")
        try:
            tl = BusTimeline(1_000_000)
            tapped, batched = [], []
            tl.tap = lambda m, t, tapped=tapped: tapped.append((m.arbitration_id, m.data, t))
            tl.tap_frames = batched.append
            bus = _Proxy(fw) if proxied else fw
            stamps = [tl.stamp_and_send(bus, msgs, ready) for msgs, ready in batches()]
            got = [(m.arbitration_id, bytes(m.data), timestamp_ns(m))
                   for m in iter(lambda rx=rx: rx.recv(timeout=0), None)]
            wires.append((stamps, got, tapped, batched, tl.busy_until_ns, tl.frames, tl.bits,
                          fw.sent))
        finally:
            bus.shutdown()
            fw.shutdown()
            rx.shutdown()
    assert wires[0] == wires[1]
    stamps, got, tapped, batched = wires[0][:4]
    assert [i for i, _, _ in got] == [0x181, 0x183, 0x186, 0x80, 0x701, 0x702, 0x201, 0x202]
    assert got == tapped == [(i, d, t) for b in batched for t, i, d in b]
    assert len(batched) == 4


def test_a_batch_the_lockstep_bus_cannot_take_whole_goes_frame_by_frame():
    fw, rx = open_sim_pair("plain-batch-off", "leg0", "lockstep")
    try:
        tl = BusTimeline(1_000_000)
        mixed = [can.Message(arbitration_id=0x181, data=b"\x01", is_extended_id=False),
                 can.Message(arbitration_id=0x182, data=bytearray(b"\x02"), is_extended_id=False)]
        mixed[0].data = b"\x01"
        tl.stamp_and_send(fw, mixed, 0)  # a bytearray payload: not a plain batch
        got = [rx.recv(timeout=0) for _ in range(2)]
        assert [bytes(m.data) for m in got] == [b"\x01", b"\x02"]
        fw.state = can.BusState.ERROR  # bus-off: the frame-by-frame path counts the refusals
        assert tl.stamp_and_send(fw, [mixed[0]], 10**6) == [-1]
        assert tl.send_errors == 1 and "bus-off" in tl.last_send_error
    finally:
        fw.shutdown()
        rx.shutdown()
