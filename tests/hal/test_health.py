"""hal/health.py, hal/rx.py: invalid is never fresh, plausibility (range, rate), NMT and EMCY per
node, bus-off / error-passive, the faults() summary, and no invalid reading ever handed out."""

import dataclasses
import random

import can
import pytest

from hal.bus import open_sim_pair
from hal.codec import load_protocol
from hal.e2e import e2e_crc
from hal.hal_config import load_hal_config
from hal.health import NodeHealth, RxStream
from hal.rx import LegBusRx

PROTO = load_protocol()
CFG = load_hal_config()
PERIOD = 3_000_000
TPDO = [PROTO.node_message(n, "TPDO") for n in PROTO.cylinders]
NMT = {n: v for v, n in PROTO.message("CYL1_HB").spec.signal("nmt_state").choices}


@pytest.fixture
def buses(request):
    fw, dev = open_sim_pair(f"health-{request.node.name}", "leg0")
    yield fw, dev
    fw.shutdown()
    dev.shutdown()


def _send(bus, codec, data, t_ns):
    bus.send(can.Message(arbitration_id=codec.frame_id, data=data, is_extended_id=False,
                         timestamp=t_ns / 1e9))


def _heartbeats(dev, t_ns, state="operational", nodes=PROTO.cylinders):
    for n in nodes:
        hb = PROTO.node_message(n, "HB")
        _send(dev, hb, hb.encode((NMT[state],)), t_ns)


def _good(i):
    return (0.9 + 0.01 * i, 0.0, 100.0 + i)


def _cycle(rx, fw, dev, k, values=None, skip=()):
    t = k * PERIOD + 100_000
    for i, c in enumerate(TPDO):
        if i not in skip:
            _send(dev, c, c.encode(values[i] if values else _good(i), k % 15), t)
    rx.poll(fw, k * PERIOD + 500_000)
    return k * PERIOD + 500_000


def _healthy_rx(fw, dev, cycles=2, config=CFG):
    rx = LegBusRx(PROTO, config, PERIOD)
    _heartbeats(dev, 0)
    for k in range(cycles):
        _cycle(rx, fw, dev, k)
    assert rx.healthy and rx.faults() == () and all(rx.nodes_ok)
    return rx


# -- invalid is never fresh --------------------------------------------------------------------
@pytest.mark.parametrize("garbage", ["crc", "out_of_range", "implausible"])
def test_a_node_sending_only_invalid_frames_times_out_like_a_silent_one(buses, garbage):
    fw, dev = buses
    rx = _healthy_rx(fw, dev)
    n = CFG.timeout_cycles
    for k in range(2, 2 + n):
        t = k * PERIOD + 100_000
        for i, c in enumerate(TPDO):
            if i != 2:
                _send(dev, c, c.encode(_good(i), k), t)
            elif garbage == "crc":
                frame = bytearray(c.encode(_good(i), k))
                frame[4] ^= 0x10
                _send(dev, c, bytes(frame), t)
            elif garbage == "out_of_range":
                _send(dev, c, c.encode((2.05, 0.0, 100.0), k), t)  # length above the 2 m range
            else:
                _send(dev, c, c.encode((1.2, 0.0, 100.0), k), t)  # +0.28 m in 3 ms: implausible
        rx.poll(fw, k * PERIOD + 500_000)
        h = rx.health[3]
        assert not rx.encoder.read(k * PERIOD + 500_000).valid[2]
        assert h.timed_out == (k - 1 == n) and h.missed_cycles == k - 1
        assert h.last_reject == garbage and getattr(h, garbage) == k - 1
    assert rx.health[3].timeouts == 1 and not rx.healthy
    (line,) = rx.faults()
    assert line == (f"leg0 CYL3 (node 3): timed out ({n} cycles without a valid frame, "
                    f"last rejected: {garbage})")
    # the other five nodes never noticed
    assert all(rx.health[i].ok for i in (1, 2, 4, 5, 6))


def test_a_single_spike_costs_one_frame_and_the_value_never_reaches_the_reading(buses):
    fw, dev = buses
    rx = _healthy_rx(fw, dev)
    spike = [_good(i) for i in range(6)]
    dt = PERIOD * 1e-9
    lim = dict(CFG.rate_limits)
    spike[0] = (0.9, 0.0, 100.0 + min(0.9 * lim["strut_force"] * dt, 1400.0))  # inside its limit
    spike[1] = (0.91 + 1.1 * lim["strut_length"] * dt, 0.0, 101.0)  # just beyond it
    now = _cycle(rx, fw, dev, 2, values=spike)
    enc, frc = rx.encoder.read(now), rx.force_sensor.read(now)
    assert enc.valid.tolist() == [True, False, True, True, True, True]
    assert enc.lengths_m[1] == pytest.approx(0.91) and rx.health[2].implausible == 1
    half_q = 0.5 * TPDO[0].spec.signal("strut_force").scale  # to the DBC's quantum
    assert frc.forces_n[0] == pytest.approx(spike[0][2], abs=half_q)  # within the limit: accepted
    now = _cycle(rx, fw, dev, 3)  # back to normal: compared with the last accepted frame
    assert rx.encoder.read(now).valid.all() and rx.health[2].implausible == 1


def test_after_a_timeout_a_new_level_is_accepted_as_the_new_reference(buses):
    fw, dev = buses
    rx = _healthy_rx(fw, dev)
    moved = [_good(i) for i in range(6)]
    moved[4] = (1.3, 0.0, 104.0)  # the strut "jumped" 0.36 m: implausible until timed out
    for k in range(2, 2 + CFG.timeout_cycles):
        now = _cycle(rx, fw, dev, k, values=moved)
        assert not rx.encoder.read(now).valid[4]
    assert rx.health[5].timed_out
    now = _cycle(rx, fw, dev, k + 1, values=moved)
    enc = rx.encoder.read(now)
    assert enc.valid[4] and enc.lengths_m[4] == pytest.approx(1.3)
    assert rx.health[5].implausible == CFG.timeout_cycles


def test_a_rate_limit_for_a_signal_nobody_receives_is_a_config_error():
    cfg = dataclasses.replace(CFG, rate_limits=(("strut_lenght", 2.0),))
    with pytest.raises(Exception, match="'plausibility' names no received signal: strut_lenght"):
        LegBusRx(PROTO, cfg, PERIOD)


def test_the_consumer_timeout_must_exceed_the_heartbeat_period():
    with pytest.raises(Exception, match="consumer_timeout_ms' must exceed period_ms"):
        load_hal_config(overrides=["heartbeat.consumer_timeout_ms=100"])


# -- NMT, heartbeat, EMCY ------------------------------------------------------------------------
@pytest.mark.parametrize(("state", "words"), [("stopped", "NMT stopped"),
                                              ("pre_operational", "NMT pre_operational"),
                                              ("boot_up", "NMT boot_up")])
def test_a_node_that_leaves_operational_is_not_ok(buses, state, words):
    fw, dev = buses
    rx = _healthy_rx(fw, dev)
    _heartbeats(dev, 2 * PERIOD, state, nodes=PROTO.cylinders[5:])
    _cycle(rx, fw, dev, 2)
    assert rx.health[6].nmt_state == NMT[state] and not rx.health[6].ok
    assert rx.faults() == (f"leg0 CYL6 (node 6): {words}",)
    assert rx.nodes_ok == (True,) * 5 + (False,)
    _heartbeats(dev, 3 * PERIOD, nodes=PROTO.cylinders[5:])
    _cycle(rx, fw, dev, 3)
    assert rx.healthy


def test_a_heartbeat_older_than_the_consumer_timeout_is_lost(buses):
    fw, dev = buses
    rx = _healthy_rx(fw, dev)
    timeout_cycles = CFG.heartbeat_timeout_ns // PERIOD
    k = 2
    for k in range(2, timeout_cycles + 3):
        _heartbeats(dev, k * PERIOD, nodes=PROTO.cylinders[1:])  # node 1 stops its heartbeat
        _cycle(rx, fw, dev, k)
        lost = k * PERIOD + 500_000 > CFG.heartbeat_timeout_ns
        assert rx.health[1].hb_lost == lost, k
    assert rx.faults() == ("leg0 CYL1 (node 1): heartbeat lost",)
    assert rx.health[1].hb_timeouts == 1 and rx.health[1].heard  # its TPDOs still come


def test_emcy_is_decoded_kept_and_reset_by_the_no_error_code(buses):
    fw, dev = buses
    rx = _healthy_rx(fw, dev)
    emcy = PROTO.node_message(PROTO.cylinders[3], "EMCY")
    _send(dev, emcy, emcy.encode((0x8611, 0x81, 0x1234)), 2 * PERIOD)
    _cycle(rx, fw, dev, 2)
    h = rx.health[4]
    assert h.emcy_active and h.last_emcy_code == 0x8611 and h.last_emcy_register == 0x81
    assert h.last_emcy_t_ns == 2 * PERIOD and not h.ok
    assert rx.faults() == ("leg0 CYL4 (node 4): EMCY 0x8611 (error register 0x81)",)
    _send(dev, emcy, emcy.encode((0x0000, 0, 0)), 3 * PERIOD)
    _cycle(rx, fw, dev, 3)
    assert not h.emcy_active and h.emcy == 2 and rx.healthy


def test_before_anything_is_heard_every_node_says_why(buses):
    fw, _ = buses
    rx = LegBusRx(PROTO, CFG, PERIOD)
    rx.poll(fw, 0)
    assert not rx.healthy and len(rx.faults()) == 6
    assert rx.faults()[0] == "leg0 CYL1 (node 1): not heard yet; no heartbeat yet"


# -- bus state -------------------------------------------------------------------------------------
def test_bus_off_and_error_passive_from_the_lockstep_bus_state(buses):
    fw, dev = buses
    rx = _healthy_rx(fw, dev)
    fw.set_state(can.BusState.PASSIVE, 2 * PERIOD / 1e9)
    _cycle(rx, fw, dev, 2)
    assert rx.bus_health.error_passive and not rx.bus_health.bus_off
    assert rx.faults() == ("leg0: error-passive",) and rx.encoder.read(0).valid.any()
    fw.state = can.BusState.ERROR
    _cycle(rx, fw, dev, 3)  # nothing arrives in bus-off
    assert rx.bus_health.bus_off and rx.bus_health.bus_off_events == 1
    assert rx.faults()[0] == "leg0: bus-off"
    assert rx.bus_health.error_frames == 2
    fw.state = can.BusState.ACTIVE
    _cycle(rx, fw, dev, 4)
    assert not rx.bus_health.bus_off and rx.healthy


class _Proxy(can.BusABC):
    """A bus wrapper that forwards frames but not the state (as a fault proxy might)."""

    def __init__(self, inner):
        self.inner = inner
        super().__init__(channel="proxy")

    def send(self, msg, timeout=None):
        self.inner.send(msg)

    def _recv_internal(self, timeout):
        return self.inner.recv(0), True


def test_bus_off_is_seen_from_the_error_frame_alone(buses):
    fw, dev = buses
    rx = _healthy_rx(fw, dev)
    proxy = _Proxy(fw)
    fw.state = can.BusState.ERROR
    rx.poll(proxy, 2 * PERIOD + 500_000)
    assert proxy.state is can.BusState.ACTIVE  # the proxy does not know
    assert rx.bus_health.bus_off and "leg0: bus-off" in rx.faults()
    proxy.shutdown()


# -- the generated accept is the reference ------------------------------------------------------
def _corpus(rng, codec, n):
    """Frames of one node: good ones and every kind of bad one, in a random order."""
    t, k, x = 0, 0, [1.0, 0.0, 0.0]
    for _ in range(n):
        t += PERIOD
        kind = rng.choice(["good"] * 5 + ["crc", "len", "ctr15", "repeat", "skip", "late",
                                          "early", "range", "jump"])
        if kind != "repeat":
            k = (k + (3 if kind == "skip" else 1)) % 15
        x = [x[0] + rng.uniform(-1e-3, 1e-3), rng.uniform(-0.3, 0.3), rng.uniform(-500, 500)]
        vals = list(x)
        if kind == "range":
            vals[0] = 2.05
        if kind == "jump":
            vals[0] = x[0] + 0.5  # 0.5 m in a period: far beyond 2 m/s, inside the range
        data = bytearray(codec.encode(vals, k))
        if kind == "crc":
            data[rng.randrange(8)] ^= 1 << rng.randrange(8)
        if kind == "len":
            data = data[:7]
        if kind == "ctr15":
            data[1] |= 0x0F
            data[0] = e2e_crc(data, codec.seed, 0)
        stamp = t - 2 * PERIOD if kind == "late" else t + 10_000 if kind == "early" else t
        yield can.Message(arbitration_id=codec.frame_id, data=bytes(data), dlc=len(data),
                          is_extended_id=False, timestamp=stamp / 1e9), t


@pytest.mark.parametrize("form", ["message", "frame"])
def test_the_generated_accept_decides_exactly_as_the_reference(form):
    """Both receive forms: a can.Message, and the lockstep bus's plain frame (time stamp and
    payload, no can.Message)."""
    rng = random.Random(7 if form == "message" else 11)
    codec = TPDO[0]
    limits = [2.0, None, 2.0e6]
    fast, ref = (RxStream(codec, NodeHealth("CYL1", 1), timeout_cycles=3, late_ns=PERIOD,
                          max_counter_delta=1, rate_limits=limits) for _ in range(2))
    for msg, now in _corpus(rng, codec, 3000):
        got = (fast.accept(msg, now) if form == "message"
               else fast.accept_frame(msg.timestamp, bytes(msg.data), now))
        assert got == ref.accept_reference(msg, now)
        assert (fast.values, fast.t_ns, fast.ok, fast.check.last) == (
            ref.values, ref.t_ns, ref.ok, ref.check.last)
        if rng.random() < 0.3:
            fast.end_cycle()
            ref.end_cycle()
    assert fast.health == ref.health
    assert all(getattr(fast.health, r) > 0 for r in
               ("crc", "length", "out_of_range", "repeated", "skipped", "late", "early",
                "implausible", "frames_ok"))


# -- no invalid reading is ever handed out as valid ------------------------------------------------
def test_under_injected_garbage_no_invalid_reading_is_handed_out_as_valid(buses):
    """A seeded injector corrupts a quarter of the frames in every detectable way; an oracle
    that knows which frames were clean checks every reading the HAL calls valid."""
    fw, dev = buses
    rng = random.Random(12)
    rx = LegBusRx(PROTO, CFG, PERIOD)
    _heartbeats(dev, 0)
    counters = [0] * 6
    truth = [None] * 6  # per strut: (t_ns, length, velocity, force) of its last clean frame
    pos = [1.0 + 0.01 * i for i in range(6)]
    previous = [None] * 6  # the bytes each node sent last (a "repeat" replays them)
    last_valid = [None] * 6  # (t_ns, length) of the last reading handed out as valid
    lim = CFG.rate_limit("strut_length")
    f_top = TPDO[0].spec.signal("strut_force").maximum + 35.0  # beyond the DBC's plausible range
    served_valid = checked = 0
    for k in range(1500):
        t = k * PERIOD + 100_000 + 13_500
        now = k * PERIOD + 500_000
        clean_now = [False] * 6
        heard = [rx.health[n.node_id].heard for n in PROTO.cylinders]
        for i, c in enumerate(TPDO):
            pos[i] += rng.uniform(-2e-3, 2e-3)  # <= 0.67 m/s: plausible
            vals = [pos[i], rng.uniform(-0.5, 0.5), rng.uniform(-600, 600)]
            kind = rng.choice(["clean"] * 3 + ["crc", "range", "spike", "repeat", "late",
                                               "silent", "short", "counter15"])
            if kind != "repeat":
                counters[i] = (counters[i] + 1) % 15
            if kind == "silent":
                continue
            if kind == "range":
                j = rng.randrange(3)
                vals[j] = rng.choice([(0.1, 2.06), (3.25, -3.25), (f_top, -f_top)][j])
            if kind == "spike":
                vals[0] += rng.choice([-1, 1]) * rng.uniform(0.05, 0.3)  # > 2 m/s over 4 periods
            data = bytearray(c.encode(vals, counters[i]))
            if kind == "crc":
                data[rng.randrange(8)] ^= 1 << rng.randrange(8)
            if kind == "short":
                data = data[: rng.randrange(8)]
            if kind == "counter15":
                data[1] |= 0x0F
                data[0] = e2e_crc(data, c.seed, 0)
            if kind == "repeat" and previous[i] is not None:
                data = previous[i]
            previous[i] = bytes(data)
            stamp = t - 2 * PERIOD if kind == "late" else t
            _send(dev, c, bytes(data), stamp)
            # a spike or a replay is detectable only against a reference: there is none before
            # the node is heard or after a timeout (documented: the first frame resynchronises);
            # and a spike within the rate limit of the last accepted value is plausible
            if kind == "spike" and heard[i]:
                t0, x0 = last_valid[i]
                legit = abs(c.decode_payload(bytes(data))[0][0] - x0) <= lim * (t - t0) * 1e-9
            else:
                legit = kind == "clean" or (kind in ("spike", "repeat") and not heard[i])
            if legit:
                truth[i] = (t, *c.decode_payload(bytes(data))[0])
                clean_now[i] = True
        if k % 33 == 0:
            _heartbeats(dev, t)
        rx.poll(fw, now)
        enc, frc = rx.encoder.read(now), rx.force_sensor.read(now)
        for i in range(6):
            if enc.valid[i] != frc.valid[i]:
                pytest.fail("encoder and force validity differ for one frame")
            if not enc.valid[i]:
                continue
            served_valid += 1
            last_valid[i] = (int(enc.t_ns[i]), float(enc.lengths_m[i]))
            ok = (clean_now[i] and truth[i] is not None and truth[i][0] == enc.t_ns[i]
                  and (enc.lengths_m[i], enc.velocities_mps[i], frc.forces_n[i])
                  == tuple(truth[i][1:]))
            checked += ok
    assert served_valid > 1000  # the test exercised the valid path a lot
    assert checked == served_valid  # every valid reading is exactly this cycle's clean frame
    assert rx.served_invalid == 0
    assert sum(h.rejected for h in rx.health.values()) > 3000
