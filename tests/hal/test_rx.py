"""hal/rx.py, hal/health.py: every bad frame is rejected and counted by kind; exact timeouts."""

import can
import numpy as np
import pytest

from hal.bus import open_sim_pair
from hal.codec import load_protocol
from hal.hal_config import load_hal_config
from hal.rx import BodyBusRx, LegBusRx

PROTO = load_protocol()
CFG = load_hal_config()
PERIOD = 3_000_000
TPDO = [PROTO.node_message(n, "TPDO") for n in PROTO.cylinders]


@pytest.fixture
def buses(request):
    fw, dev = open_sim_pair(f"rx-{request.node.name}", "leg0")
    yield fw, dev
    fw.shutdown()
    dev.shutdown()


def _send(bus, codec, data, t_ns):
    bus.send(
        can.Message(
            arbitration_id=codec.frame_id, data=data, is_extended_id=False, timestamp=t_ns / 1e9
        )
    )


def _value(i):
    """Strut i's (length, velocity, force): constant, so no rate limit is ever near."""
    return (0.9 + 0.01 * i, 0.001 * i, 100.0 + i)


def _cycle(dev, k, counters, skip=(), values=None, t0=None):
    """All six TPDOs of cycle k with the given counters (t = k * period + 100 us)."""
    t = (t0 if t0 is not None else k * PERIOD) + 100_000
    for i, c in enumerate(TPDO):
        if i in skip:
            continue
        v = values[i] if values is not None else _value(i)
        _send(dev, c, c.encode(v, counters[i]), t)
    return t


def _run_good_cycles(rx, fw, dev, n, start=0):
    for k in range(start, start + n):
        _cycle(dev, k, [k % 15] * 6)
        rx.poll(fw, k * PERIOD + 500_000)


def test_good_frames_give_valid_quantised_readings_with_age(buses):
    fw, dev = buses
    rx = LegBusRx(PROTO, CFG, PERIOD)
    t = _cycle(dev, 0, [0] * 6, values=[(1.0000004, 0.12345, -12.34)] * 6)
    rx.poll(fw, 600_000)
    enc = rx.encoder.read(700_000)
    assert enc.valid.all()
    assert enc.lengths_m == pytest.approx(np.full(6, 1.0), abs=1e-12)  # 1 um quantum
    assert enc.velocities_mps == pytest.approx(np.full(6, 0.1234), abs=1e-12)  # 0.2 mm/s quantum
    assert (enc.t_ns == t).all() and (enc.age_ns == 700_000 - t).all()
    frc = rx.force_sensor.read(700_000)
    q = PROTO.message("CYL1_TPDO").spec.signal("strut_force").scale
    assert frc.valid.all() and frc.forces_n == pytest.approx(np.full(6, round(-12.34 / q) * q),
                                                              abs=1e-9)  # the DBC's quantum
    assert all(h.frames_ok == 1 and h.rejected == 0 for h in rx.health.values())
    assert rx.encoder.read(800_000) is enc  # preallocated, updated in place


@pytest.mark.parametrize("compiled", [True, False])
def test_the_readings_live_in_the_callers_buffer(buses, compiled):
    fw, dev = buses
    block = np.zeros((2, 3, 6))  # a caller's stacked per-leg buffer; this receiver is row 1
    rx = LegBusRx(PROTO, CFG, PERIOD, compiled=compiled, readings=block[1])
    _cycle(dev, 0, [0] * 6)
    rx.poll(fw, 600_000)
    enc, frc = rx.encoder.read(700_000), rx.force_sensor.read(700_000)
    assert enc.valid.all() and frc.valid.all()
    assert np.array_equal(block[1], [enc.lengths_m, enc.velocities_mps, frc.forces_n])
    assert block[1, 0, 0] == pytest.approx(_value(0)[0], abs=1e-6) and not block[0].any()
    with pytest.raises(ValueError, match="readings"):
        LegBusRx(PROTO, CFG, PERIOD, compiled=compiled, readings=np.zeros((6, 3)))


def test_nothing_valid_before_the_first_frame(buses):
    fw, _ = buses
    rx = LegBusRx(PROTO, CFG, PERIOD)
    rx.poll(fw, 0)
    assert not rx.encoder.read(0).valid.any() and not rx.force_sensor.read(0).valid.any()


@pytest.mark.parametrize(
    ("kind", "mangle"),
    [
        ("crc", lambda c, f: bytes([f[0] ^ 0x01]) + f[1:]),
        ("crc", lambda c, f: f[:5] + bytes([f[5] ^ 0x80]) + f[6:]),
        ("length", lambda c, f: f[:7]),
        ("out_of_range", lambda c, f: _with_counter(c, f, 15)),
    ],
)
def test_a_corrupted_frame_is_rejected_counted_and_invalidates_only_its_strut(buses, kind, mangle):
    fw, dev = buses
    rx = LegBusRx(PROTO, CFG, PERIOD)
    _run_good_cycles(rx, fw, dev, 2)
    t = 2 * PERIOD + 100_000
    for i, c in enumerate(TPDO):
        frame = c.encode(_value(i), 2)
        _send(dev, c, mangle(c, frame) if i == 3 else frame, t)
    rx.poll(fw, t + 400_000)
    enc = rx.encoder.read(t + 400_000)
    assert enc.valid.tolist() == [True, True, True, False, True, True]
    assert not rx.force_sensor.read(t + 400_000).valid[3]
    h = rx.health[4]
    assert getattr(h, kind) == 1 and h.rejected == 1
    assert sum(x.rejected for x in rx.health.values()) == 1


def _with_counter(codec, frame, counter):
    # re-protect with an invalid counter value, so only the counter is wrong (CRC is right)
    v = int.from_bytes(frame, "little") & ~(0xF << 8) | (counter << 8)
    data = bytearray(v.to_bytes(8, "little"))
    from hal.e2e import e2e_crc

    data[0] = e2e_crc(data, codec.seed, 0)
    return bytes(data)


def test_repeated_and_skipped_counters_are_rejected_then_resynchronised(buses):
    fw, dev = buses
    rx = LegBusRx(PROTO, CFG, PERIOD)
    _run_good_cycles(rx, fw, dev, 2)  # counters 0, 1
    _cycle(dev, 2, [1, 3, 2, 2, 2, 2])  # node 1 repeats 1, node 2 skips 2
    rx.poll(fw, 2 * PERIOD + 500_000)
    assert rx.encoder.read(0).valid.tolist() == [False, False, True, True, True, True]
    assert rx.health[1].repeated == 1 and rx.health[2].skipped == 1
    _cycle(dev, 3, [2, 4, 3, 3, 3, 3])  # both continue correctly from where they are
    rx.poll(fw, 3 * PERIOD + 500_000)
    assert rx.encoder.read(0).valid.all()
    assert rx.health[1].rejected == 1 and rx.health[2].rejected == 1


def test_a_late_frame_is_rejected(buses):
    fw, dev = buses
    rx = LegBusRx(PROTO, CFG, PERIOD)
    _run_good_cycles(rx, fw, dev, 1)
    # node 6's frame of cycle 1 arrives only at cycle 2's poll: older than one period
    _cycle(dev, 1, [1] * 6, skip=(0, 1, 2, 3, 4))
    rx.poll(fw, 2 * PERIOD + 500_000)
    assert rx.health[6].late == 1
    assert not rx.encoder.read(0).valid[5]


def test_unknown_and_foreign_identifiers_are_counted_per_bus(buses):
    fw, dev = buses
    rx = LegBusRx(PROTO, CFG, PERIOD)
    dev.send(can.Message(arbitration_id=0x123, data=b"\0" * 8, is_extended_id=False))
    dev.send(can.Message(arbitration_id=0x181, data=b"\0" * 8, is_extended_id=True))
    dev.send(
        can.Message(arbitration_id=0x190, data=b"\0" * 8, is_extended_id=False)
    )  # IMU: other bus
    dev.send(can.Message(arbitration_id=0x201, data=b"\0" * 4, is_extended_id=False))  # an RPDO
    rx.poll(fw, 0)
    assert rx.bus_health.unknown_id == 3 and rx.bus_health.not_for_us == 1
    assert all(h.rejected == 0 for h in rx.health.values())


def test_an_out_of_range_value_invalidates_the_whole_frame_and_keeps_the_last_good_one(buses):
    fw, dev = buses
    rx = LegBusRx(PROTO, CFG, PERIOD)
    _run_good_cycles(rx, fw, dev, 1)
    top = PROTO.message("CYL6_TPDO").spec.signal("strut_force").maximum
    values = [_value(i) for i in range(5)] + [(0.95, 0.005, top + 30.0)]  # beyond the DBC range
    _cycle(dev, 1, [1] * 6, values=values)
    rx.poll(fw, PERIOD + 500_000)
    enc, frc = rx.encoder.read(PERIOD + 500_000), rx.force_sensor.read(PERIOD + 500_000)
    assert enc.valid.tolist() == frc.valid.tolist() == [True] * 5 + [False]
    assert rx.health[6].out_of_range == 1 and rx.health[6].last_reject == "out_of_range"
    # the rejected payload never reaches the reading: the last accepted one is kept
    assert frc.forces_n[5] == pytest.approx(105.0) and enc.lengths_m[5] == pytest.approx(0.95)


@pytest.mark.parametrize("n", [1, 3, 5])
def test_a_silent_node_times_out_after_exactly_n_cycles(buses, n):
    fw, dev = buses
    cfg = load_hal_config(overrides=[f"rx.timeout_cycles={n}"])
    rx = LegBusRx(PROTO, cfg, PERIOD)
    _run_good_cycles(rx, fw, dev, 2)
    for k in range(2, 2 + n):
        _cycle(dev, k, [k] * 6, skip=(1,))  # node 2 goes silent
        rx.poll(fw, k * PERIOD + 500_000)
        h = rx.health[2]
        enc = rx.encoder.read(k * PERIOD + 500_000)
        assert not enc.valid[1] and enc.age_ns[1] > PERIOD  # stale is never valid
        if k - 2 + 1 < n:
            assert not h.timed_out and h.missed_cycles == k - 1
        else:
            assert h.timed_out and h.timeouts == 1
    assert not any(rx.health[i].timed_out for i in (1, 3, 4, 5, 6))
    # it comes back with any counter (resynchronised), valid again at once
    k = 2 + n
    _cycle(dev, k, [k % 15, 9, k % 15, k % 15, k % 15, k % 15])
    rx.poll(fw, k * PERIOD + 500_000)
    assert not rx.health[2].timed_out and rx.encoder.read(0).valid.all()
    assert rx.health[2].timeouts == 1 and rx.health[2].skipped == 0


def test_heartbeat_and_emcy_are_recorded(buses):
    fw, dev = buses
    rx = LegBusRx(PROTO, CFG, PERIOD)
    node = PROTO.cylinders[2]
    hb, emcy = PROTO.node_message(node, "HB"), PROTO.node_message(node, "EMCY")
    _send(dev, hb, hb.encode((5,)), 0)
    _send(dev, emcy, emcy.encode((0x2310, 1, 0)), 0)
    _send(dev, hb, hb.encode((200,)), 0)  # not an NMT state
    rx.poll(fw, 0)
    h = rx.health[3]
    assert h.heartbeats == 1 and h.nmt_state == 5
    assert h.emcy == 1 and h.last_emcy_code == 0x2310
    assert h.out_of_range == 1
    assert rx.as_dict()["nodes"][3]["nmt_state"] == 5


def test_imu_is_valid_only_while_both_its_frames_are():
    fw, dev = open_sim_pair("rx-imu", "body")
    try:
        rx = BodyBusRx(PROTO, CFG, PERIOD)
        g, a = PROTO.message("IMU_GYRO"), PROTO.message("IMU_ACCEL")
        for k in range(3):
            t = k * PERIOD + 50_000
            _send(dev, g, g.encode((0.01, -0.02, 0.5), k), t)
            if k < 1:
                _send(dev, a, a.encode((0.1, 0.0, 9.81), k), t + 135_000)
            rx.poll(fw, k * PERIOD + 500_000)
            r = rx.imu.read(k * PERIOD + 500_000)
            if k == 0:
                assert r.valid and r.t_ns == t
                assert r.gyro_radps == pytest.approx([0.01, -0.02, 0.5], abs=1e-12)
                assert r.accel_mps2 == pytest.approx([0.1, 0.0, 9.81], abs=1e-12)
        # accel silent: stale at once (invalid), timed out at the third poll
        assert not r.valid and rx.health[PROTO.imu.node_id].timeouts == 0
        _send(dev, g, g.encode((0.0, 0.0, 0.0), 3), 3 * PERIOD)
        rx.poll(fw, 3 * PERIOD + 500_000)
        assert not rx.imu.read(3 * PERIOD + 500_000).valid
        assert rx.health[PROTO.imu.node_id].timeouts == 1
    finally:
        fw.shutdown()
        dev.shutdown()


class _Queue:
    """A bus holding a poll's frames: lockstep-style plain tuples (`drain_frames`) or
    python-can messages (`recv`), with a settable controller state."""

    def __init__(self, plain):
        self.frames, self.state, self.channel_id = [], can.BusState.ACTIVE, "leg0"
        if plain:
            self.drain_frames = self._drain

    def _drain(self):
        out, self.frames = self.frames, []
        return out

    def recv(self, timeout=None):
        return self.frames.pop(0) if self.frames else None


def _corpus_cycle(rng, k, counters, silent, now):
    """One poll's frames of a random cycle: mostly good TPDOs, each kind of bad frame now and
    then, heartbeats / EMCYs / foreign identifiers; returns [(t_ns, id, data)]."""
    out = []
    mid = [(1.0, 0.0, 0.0)] * 6
    for i, c in enumerate(TPDO):
        if i in silent or rng.random() < 0.04:  # a missing frame
            continue
        x = list(mid[i])
        x[0] += 0.002 * np.sin(0.1 * k + i) + (0.5 if rng.random() < 0.03 else 0.0)  # implausible
        x[1] = float(rng.uniform(-0.5, 0.5))
        x[2] = float(rng.uniform(-1500.0, 1500.0))
        if rng.random() < 0.03:
            x[2] = 1e5  # beyond the DBC range
        kind = rng.random()
        ctr = counters[i]
        counters[i] = (ctr + 1) % 15
        if kind < 0.03:
            ctr = (ctr + 14) % 15  # repeated
        elif kind < 0.06:
            ctr = (ctr + 3) % 15  # skipped
        data = c.encode(x, ctr)
        t = now - 400_000
        if kind > 0.97:
            data = _with_counter(c, data, 15)
        elif kind > 0.94:
            data = bytes([data[0] ^ (1 << int(rng.integers(8)))]) + data[1:]  # crc
        elif kind > 0.92:
            data = data[: int(rng.integers(0, 8))]  # length
        elif kind > 0.90:
            t = now + 1  # early
        elif kind > 0.88:
            t = now - 4_000_000  # late
        elif kind > 0.86:
            t = now - CFG.late_age_cycles * PERIOD - int(rng.integers(2))  # the late boundary
        out.append((t, c.frame_id, data))
        if rng.random() < 0.02:  # a duplicate of the frame
            out.append((t, c.frame_id, data))
    for node in PROTO.cylinders:
        if rng.random() < 0.05:
            hb = PROTO.node_message(node, "HB")
            state = 5 if rng.random() < 0.8 else int(rng.choice([4, 127, 200]))
            out.append((now - 300_000, hb.frame_id, hb.encode((state,))))
        if rng.random() < 0.01:
            em = PROTO.node_message(node, "EMCY")
            code = int(rng.choice([0, 0x2310]))
            out.append((now - 300_000, em.frame_id, em.encode((code, 1, 0))))
    if rng.random() < 0.02:
        out.append((now - 300_000, 0x7FF, b"\x01"))
    rng.shuffle(out) if rng.random() < 0.2 else None  # now and then out of arbitration order
    return out


@pytest.mark.parametrize("plain", [True, False], ids=["lockstep-tuples", "python-can"])
def test_the_compiled_leg_receiver_equals_the_reference_on_a_seeded_corpus(plain):
    rng = np.random.default_rng(5)
    fast, ref = LegBusRx(PROTO, CFG, PERIOD), LegBusRx(PROTO, CFG, PERIOD, compiled=False)
    buses = _Queue(plain), _Queue(plain)
    counters, silent = [0] * 6, set()
    seen = set()
    for k in range(1500):
        now = k * PERIOD + 500_000
        if rng.random() < 0.01:  # a node falls silent for a few cycles (timeout, resync)
            silent = {int(rng.integers(6))} if not silent else set()
        state = can.BusState.ACTIVE
        if rng.random() < 0.01:
            state = can.BusState.ERROR if rng.random() < 0.5 else can.BusState.PASSIVE
        frames = _corpus_cycle(rng, k, counters, silent, now)
        for b in buses:
            b.state = state
            b.frames = [(t / 1e9, fid, d) if plain else can.Message(
                arbitration_id=fid, data=d, dlc=len(d), is_extended_id=False, timestamp=t / 1e9)
                for t, fid, d in frames]
        assert fast.poll(buses[0], now) == ref.poll(buses[1], now)
        late = CFG.late_age_cycles * PERIOD  # a read may find the data stale (or just not)
        at = now + int(rng.choice([0, 100_000, late - 400_000, late - 399_999, 3_500_000]))
        for a, b in ((fast.encoder.read(at), ref.encoder.read(at)),
                     (fast.force_sensor.read(at), ref.force_sensor.read(at))):
            for name in a.__dataclass_fields__:
                assert np.array_equal(getattr(a, name), getattr(b, name)), (k, name)
        assert fast.healthy == ref.healthy and fast.faults() == ref.faults(), k
        assert fast.as_dict() == ref.as_dict() and fast.nodes_ok == ref.nodes_ok, k
        assert fast.served_invalid == ref.served_invalid == 0
        seen.update(r for h in ref.health.values() for r in (h.last_reject,) if r)
        seen.update("timeout" for h in ref.health.values() if h.timed_out)
        seen.update("hb_lost" for h in ref.health.values() if h.hb_lost)
    # every kind of bad frame and state occurred in the corpus
    assert seen >= {"length", "crc", "out_of_range", "repeated", "skipped", "late", "early",
                    "implausible", "timeout"}, seen


def test_the_imu_audit_of_one_reading_counts_as_the_general_audit():
    body = BodyBusRx(PROTO, CFG, PERIOD)
    audit = body.imu._audit_g
    rng = np.random.default_rng(5)
    (lo, hi) = audit._limits[0]
    late = body.late_ns
    picks = [0.0, lo, hi, lo - 1.0, hi + 1.0, np.nan, np.inf, -np.inf]
    for _ in range(2000):
        values = [float(rng.choice(picks)) if rng.random() < 0.3 else float(rng.uniform(lo, hi))
                  for _ in range(3)]
        now = 10 * PERIOD
        t = int(now - rng.choice([0, 1, late, late + 1, -1, PERIOD]))
        body.served_invalid = 0
        audit.count([[x] for x in values], [t], [True], now)
        general = body.served_invalid
        body.served_invalid = 0
        audit.count_one(values, t, now)
        assert body.served_invalid == general, (values, now - t)


def test_the_legs_readings_in_one_call_equal_each_receivers_own_reads():
    from hal.rx import LegReadings

    n = 2
    rng = np.random.default_rng(8)
    block = np.zeros((n, 3, 6))
    banked = [LegBusRx(PROTO, CFG, PERIOD, readings=block[i]) for i in range(n)]
    legs = LegReadings(banked, block)
    plain = [LegBusRx(PROTO, CFG, PERIOD) for _ in range(n)]
    queues = [(_Queue(True), _Queue(True)) for _ in range(n)]
    counters, silent = [[0] * 6 for _ in range(n)], [set() for _ in range(n)]
    li = TPDO[0].payload_names.index("strut_length")
    served = 0
    for k in range(800):
        now = k * PERIOD + 500_000
        for i in range(n):
            if rng.random() < 0.01:
                silent[i] = {int(rng.integers(6))} if not silent[i] else set()
            frames = [(t / 1e9, fid, d) for t, fid, d in
                      _corpus_cycle(rng, k, counters[i], silent[i], now)]
            for q in queues[i]:
                q.frames = list(frames)
            assert banked[i].poll(queues[i][0], now) == plain[i].poll(queues[i][1], now)
            if k % 97 == 13:  # a stored value out of the DBC range: the audit must count it
                for rx in (banked[i], plain[i]):
                    rx.values[k % 6, li] = 1e9
        late = CFG.late_age_cycles * PERIOD
        at = now + int(rng.choice([0, 100_000, late - 400_000, late - 399_999, 3_500_000]))
        legs.read(at)
        for i in range(n):
            a_enc, a_frc = banked[i].encoder.reading, banked[i].force_sensor.reading
            b_enc, b_frc = plain[i].encoder.read(at), plain[i].force_sensor.read(at)
            for a, b in ((a_enc, b_enc), (a_frc, b_frc)):
                for name in a.__dataclass_fields__:
                    assert np.array_equal(getattr(a, name), getattr(b, name)), (k, i, name)
            both = np.logical_and(b_enc.valid, b_frc.valid)
            assert np.array_equal(legs.both[i], both) and legs.ok[i] == both.all(), (k, i)
            assert banked[i].served_invalid == plain[i].served_invalid, (k, i)
            assert banked[i].as_dict() == plain[i].as_dict(), (k, i)
            served = max(served, plain[i].served_invalid)
            assert np.array_equal(block[i], [a_enc.lengths_m, a_enc.velocities_mps,
                                             a_frc.forces_n])
    assert served > 0  # the audit was exercised


def test_the_legs_readings_refuse_receivers_not_reading_into_the_buffer():
    from hal.rx import LegReadings

    block = np.zeros((1, 3, 6))
    with pytest.raises(ValueError, match="not row 0"):
        LegReadings([LegBusRx(PROTO, CFG, PERIOD)], block)
