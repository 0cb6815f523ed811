"""plant/devices.py: the plant's cylinder drives and IMU on the buses, with a small fake plant."""

import itertools

import can
import numpy as np
import pytest

from hal.bus import open_bus, sim_channel, timestamp_ns
from hal.codec import load_protocol
from hal.errors import BusError
from hal.hal_config import load_hal_config
from hal.rx import BodyBusRx, LegBusRx
from hal.timeline import BusTimeline
from hal.tx import Actuator, SyncSender
from plant.devices import PlantGateway

PROTO = load_protocol()
CFG = load_hal_config()
PERIOD = 3_000_000
LATENCY = 400_000


class FakePlant:
    """The plant interface of DESIGN.md with trivial, deterministic 'physics'."""

    def __init__(self, n_legs=4, imu=True, imu_period_ns=1_000_000):
        self.n_legs = n_legs
        self.t_ns = 0
        self.imu_period_ns = imu_period_ns
        self._imu = imu
        self.lengths = np.full((n_legs, 6), 1.0) + 0.001 * np.arange(6)
        self.force = np.zeros((n_legs, 6))
        self.mode = np.zeros((n_legs, 6), dtype=int)
        self.commands = []

    def command_strut(self, leg, strut, force_n, mode, t_apply_ns):
        self.commands.append((leg, strut, force_n, mode, t_apply_ns))
        self.force[leg, strut] = force_n
        self.mode[leg, strut] = mode

    def sample_struts(self, leg):
        return self.lengths[leg].copy(), 1e-4 * self.force[leg], self.force[leg].copy()

    def sample_imu(self):
        if not self._imu:
            return None
        return np.array([0.01, 0.02, 1e-12 * self.t_ns]), np.array([0.0, 0.1, 9.81])

    def advance(self, t_ns):
        self.lengths += 1e-7 * self.force * self.mode
        self.t_ns = t_ns


class Rig:
    """Firmware-side drivers, plant gateway and a listening endpoint on every bus of one run."""

    def __init__(self, run_id, plant, cfg=CFG, interface="virtual"):
        names = [f"leg{i}" for i in range(plant.n_legs)] + (
            ["body"] if plant.sample_imu() is not None else []
        )
        ch = {n: sim_channel(run_id, n) for n in names}
        self.fw = {n: open_bus(n, interface, ch[n]) for n in names}
        self.dev = {n: open_bus(n, interface, ch[n]) for n in names}
        self.tap = {n: open_bus(n, interface, ch[n]) for n in names}
        self.tl = {n: BusTimeline(cfg.bitrate_bps) for n in names}
        self.plant = plant
        self.gw = PlantGateway(plant, self.dev, PROTO, cfg, self.tl)
        self.sync = SyncSender(PROTO)
        self.legs = [LegBusRx(PROTO, cfg, PERIOD, f"leg{i}") for i in range(plant.n_legs)]
        self.act = [Actuator(PROTO) for _ in range(plant.n_legs)]
        self.body = BodyBusRx(PROTO, cfg, PERIOD) if "body" in names else None

    def cycle(self, k, target=1.0):
        t = k * PERIOD
        for i in range(self.plant.n_legs):
            self.sync.send(self.fw[f"leg{i}"], t, self.tl[f"leg{i}"])
        self.gw.service(t)
        # the firmware reads once every TPDO has arrived, and computes for LATENCY after that
        t_rx = max(tl.busy_until_ns for tl in self.tl.values())
        t_tx = t_rx + LATENCY
        for i, rx in enumerate(self.legs):
            rx.poll(self.fw[f"leg{i}"], t_rx)
            enc = rx.encoder.read(t_rx)
            forces = np.where(enc.valid, -1000.0 * (enc.lengths_m - target), 0.0)
            self.act[i].write(self.fw[f"leg{i}"], forces, 1, t_tx, self.tl[f"leg{i}"])
        if self.body is not None:
            self.body.poll(self.fw["body"], t_rx)
        self.gw.service(t_tx)
        self.plant.advance(t + PERIOD)

    def tapped(self):
        out = []
        for name, bus in self.tap.items():
            while (m := bus.recv(timeout=0)) is not None:
                out.append((name, m.arbitration_id, bytes(m.data), timestamp_ns(m)))
        return out

    def close(self):
        for d in (self.fw, self.dev, self.tap):
            for b in d.values():
                b.shutdown()


@pytest.fixture(params=["virtual", "lockstep"])
def rig(request):
    # lockstep: the gateway drains a bus in one call; virtual: it polls recv(0) frame by frame
    r = Rig(f"dev-{request.node.name}", FakePlant(), interface=request.param)
    yield r
    r.close()


def test_one_cycle_is_arbitration_ordered_with_serialisation_spacing(rig):
    rig.cycle(0)
    frames = [f for f in rig.tapped() if f[0] == "leg1"]
    ids = [f[1] for f in frames]
    # SYNC, six TPDOs, six RPDOs, then the heartbeats due at t = 0 (lowest priority, so last)
    assert ids == [0x080, *range(0x181, 0x187), *range(0x201, 0x207), *range(0x701, 0x707)]
    t = [f[3] for f in frames]
    assert t[0] == 52_000  # SYNC: 55 bits minus the 3-bit interframe space
    gaps = [b - a for a, b in itertools.pairwise(t)]
    assert gaps[:6] == [135_000] * 6  # each TPDO: 135 bits at 1 Mbit/s
    assert t[7] == t[6] + 3_000 + LATENCY + 92_000 and gaps[7:12] == [95_000] * 5
    assert gaps[12:] == [65_000] * 6


def test_tpdos_carry_the_plant_sample_taken_at_the_sync(rig):
    rig.cycle(0)
    enc = rig.legs[2].encoder.read(LATENCY)
    assert enc.valid.all()
    assert enc.lengths_m == pytest.approx(1.0 + 0.001 * np.arange(6), abs=1e-12)
    assert (enc.t_ns == 52_000 + 135_000 * np.arange(1, 7)).all()  # end of each TPDO frame
    assert (rig.legs[2].force_sensor.read(LATENCY).forces_n == 0.0).all()


def test_polling_before_the_frames_arrived_rejects_them_as_early(rig):
    rig.sync.send(rig.fw["leg0"], 0, rig.tl["leg0"])
    rig.gw.service(0)
    rx = rig.legs[0]
    rx.poll(rig.fw["leg0"], 460_000)  # TPDO k ends at 52 + 135 k us: 4..6 have not arrived
    assert rx.encoder.read(460_000).valid.tolist() == [True] * 3 + [False] * 3
    assert [rx.health[n].early for n in range(1, 7)] == [0, 0, 0, 1, 1, 1]


def test_commands_are_applied_at_their_frame_time(rig):
    rig.cycle(0)
    cmds = [c for c in rig.plant.commands if c[0] == 3]
    assert [c[1] for c in cmds] == list(range(6))
    t_tx = 52_000 + 3_000 + 6 * 135_000 + LATENCY  # after the TPDO burst and the compute time
    assert [c[4] for c in cmds] == [t_tx + 92_000 + 95_000 * i for i in range(6)]
    expected = -1000.0 * (0.001 * np.arange(6))
    assert [c[2] for c in cmds] == pytest.approx(expected, abs=0.05)
    assert all(c[3] == 1 for c in cmds)


def _rpdo(strut, counter, mode=1, force=10.0):
    c = PROTO.node_message(PROTO.cylinders[strut], "RPDO")
    return c, c.encode((mode, force), counter)


def test_a_bad_command_frame_is_ignored_and_counted(rig):
    bus = rig.fw["leg0"]

    def send(c, data, t):
        bus.send(
            can.Message(
                arbitration_id=c.frame_id, data=data, is_extended_id=False, timestamp=t / 1e9
            )
        )

    c, good = _rpdo(0, 0)
    send(c, good, 10)
    send(c, bytes([good[0] ^ 0xFF]) + good[1:], 20)  # CRC
    send(c, good, 30)  # repeated counter
    send(c, good[:3], 40)  # short
    c, bad_mode = _rpdo(0, 1, mode=7)
    send(c, bad_mode, 50)
    c, good2 = _rpdo(0, 2, force=20.0)
    send(c, good2, 60)
    rig.gw.service(100)
    assert [(x[2], x[4]) for x in rig.plant.commands] == [(10.0, 10), (20.0, 60)]
    h = rig.gw.legs[0].health[1]
    assert (h.crc, h.repeated, h.length, h.out_of_range) == (1, 1, 1, 1)


def test_a_drive_without_commands_brakes_after_the_timeout(rig):
    n = CFG.missed_command_syncs
    for k in range(n):
        rig.sync.send(rig.fw["leg0"], k * PERIOD, rig.tl["leg0"])
        rig.gw.service(k * PERIOD)
        brakes = [c for c in rig.plant.commands if c[0] == 0]
        assert len(brakes) == (6 if k == n - 1 else 0)
    assert all(c[2] == 0.0 and c[3] == 0 for c in brakes)
    assert rig.gw.legs[0].health[4].timeouts == 1


def test_without_syncs_the_drive_device_never_brakes(rig):
    # the SYNC-counted watchdog needs a bus master: a silent one is the plant's time watchdog
    # (robot.toml actuator.silence_timeout_s, tests/plant/test_actuator.py)
    for k in range(10 * CFG.missed_command_syncs):
        rig.gw.service(k * PERIOD)
    assert not [c for c in rig.plant.commands if c[0] == 0]
    assert rig.gw.legs[0].health[4].timeouts == 0


def test_imu_and_heartbeats_at_their_rates(rig):
    for k in range(40):  # 120 ms
        rig.cycle(k)
    frames = rig.tapped()
    body = [f for f in frames if f[0] == "body"]
    gyro = [f for f in body if f[1] == 0x190]
    # service() runs at t and t + ~1.27 ms each 3 ms cycle: samples due at t and t + 1 ms get
    # out, the one due at t + 2 ms cannot (the plant is not sampled then): one overrun a cycle
    assert [f[3] for f in gyro[:4]] == [132_000, 1_132_000, 3_132_000, 4_132_000]
    assert len(gyro) == 80 and rig.gw.imu.overruns == 39
    assert len([f for f in body if f[1] == 0x710]) == 2  # at 0 and 100 ms
    assert len([f for f in frames if f[0] == "leg0" and f[1] == 0x704]) == 2
    assert rig.body.imu.read(40 * PERIOD).valid
    assert rig.body.health[PROTO.imu.node_id].heartbeats == 2
    assert rig.body.health[PROTO.imu.node_id].rejected == 0
    assert all(h.rejected == 0 and not h.timed_out for rx in rig.legs for h in rx.health.values())


def test_imu_at_full_rate_when_serviced_every_substep(rig):
    for k in range(12):
        rig.gw.service(k * 250_000)
    gyro = [f for f in rig.tapped() if f[1] == 0x190]
    assert [f[3] for f in gyro] == [k * 1_000_000 + 132_000 for k in range(3)]
    assert rig.gw.imu.overruns == 0


def test_two_identical_runs_exchange_identical_frames():
    runs = []
    for r in ("det-a", "det-b"):
        rig = Rig(r, FakePlant())
        try:
            for k in range(20):
                rig.cycle(k, target=1.002)
            runs.append(rig.tapped())
        finally:
            rig.close()
    assert len(runs[0]) > 20 * (13 * 4 + 2)
    assert runs[0] == runs[1]


class _ListImuPlant(FakePlant):
    """The same plant, handing out its IMU sample as plain lists."""

    def sample_imu(self):
        return [v.tolist() for v in super().sample_imu()]


def test_imu_frames_carry_the_sample_whatever_its_container():
    """IMU frames are the codec's encoding of the sample's floats: array and list samples give
    the same frames, and a gyro frame decodes to the sample within the DBC resolution."""
    runs = []
    for r, plant in (("imu-arr", FakePlant()), ("imu-list", _ListImuPlant())):
        rig = Rig(r, plant)
        try:
            for k in range(6):
                rig.cycle(k)
            runs.append([f for f in rig.tapped() if f[0] == "body"])
        finally:
            rig.close()
    assert runs[0] == runs[1] and len(runs[0]) > 6
    gyro = PROTO.node_message(PROTO.imu, "GYRO")
    first = next(f for f in runs[0] if f[1] == gyro.frame_id)
    values, bad = gyro.decode_payload(first[2])
    assert bad == 0
    np.testing.assert_allclose(values[:2], [0.01, 0.02], atol=gyro.payload_specs[0].scale)


def test_single_leg_rig_has_no_body_bus_and_a_missing_bus_is_an_error():
    rig = Rig("dev-rig", FakePlant(n_legs=1, imu=False))
    try:
        rig.cycle(0)
        assert set(rig.gw.buses) == {"leg0"} and rig.gw.imu is None
    finally:
        rig.close()
    with pytest.raises(BusError, match="no bus for leg1, body"):
        PlantGateway(FakePlant(n_legs=2), {"leg0": None}, PROTO, CFG)


def _corpus_frames(rng, counters):
    """One service pass worth of frames for one leg bus: commands to random drives, most in
    sequence (`counters`: each drive's next alive counter), some corrupted (CRC, length, DLC,
    counter repeated or skipped, mode or force out of the DBC range), SYNCs between them,
    unknown, remote and foreign frames; payloads as `bytes` (plain frames on a lockstep bus) or
    `bytearray` (a `can.Message` there)."""
    out = []
    for _ in range(int(rng.integers(0, 14))):
        kind = rng.random()
        if kind < 0.11:
            fid = (PROTO.sync.frame_id, 0x7FF, 0x181, 0x201)[int(kind * 100) % 4]
            out.append(can.Message(arbitration_id=fid, data=bytes(0 if fid == 0x80 else 4),
                                   is_remote_frame=fid == 0x201, is_extended_id=False))
            continue
        strut = int(rng.integers(0, 6))
        c = PROTO.node_message(PROTO.cylinders[strut], "RPDO")
        mode = 3 if rng.random() < 0.03 else int(rng.integers(0, 2))
        force = float(rng.uniform(-7000.0, 7000.0) if rng.random() < 0.05 else
                      rng.uniform(-6000.0, 6000.0))
        r = rng.random()
        step = 0 if r < 0.05 else int(rng.integers(2, 6)) if r < 0.1 else 1
        counters[strut] = (counters[strut] + step) % 15
        data = c.encode((mode, force), counters[strut])
        r = rng.random()
        if r < 0.04:
            data = bytes([data[0] ^ 0x5A]) + data[1:]
        elif r < 0.07:
            data = data[:3]
        msg = can.Message(arbitration_id=c.frame_id, is_extended_id=False,
                          data=bytearray(data) if rng.random() < 0.3 else data)
        if rng.random() < 0.02:
            msg.dlc = len(data) + 1  # a DLC that disagrees with the payload
        out.append(msg)
    return out


@pytest.mark.parametrize("interface", ["lockstep", "virtual"])
def test_compiled_command_checks_are_the_reference_frame_for_frame(interface):
    """The drives' compiled command path (one checked batch per service pass, `check_commands`)
    against the RxStream path it stands for, on a seeded corpus of good and bad frames with
    SYNCs in between: the same commands to the plant in the same order, the same brakes, the
    same health, the same frames back on the wire."""
    rng = np.random.default_rng(17)
    names = [f"leg{i}" for i in range(4)] + ["body"]
    runs = []
    for compiled in (True, False):
        ch = {n: sim_channel(f"cmp-{compiled}-{interface}", n) for n in names}
        ends = {n: open_bus(n, interface, ch[n]) for n in names}
        dev = {n: open_bus(n, interface, ch[n]) for n in names}
        plant = FakePlant()
        gw = PlantGateway(plant, dev, PROTO, CFG,
                          {n: BusTimeline(CFG.bitrate_bps) for n in names}, compiled=compiled)
        assert (gw.legs[0].batch is not None) == compiled
        runs.append((plant, ends, dev, gw, []))
    counters = [[0] * 6 for _ in range(4)]
    t = 0
    try:
        for _ in range(400):
            frames = [_corpus_frames(rng, counters[i]) for i in range(4)]
            t += int(rng.integers(1, 2_000_000))
            for _, ends, _, gw, seen in runs:
                for i, fr in enumerate(frames):
                    for k, m in enumerate(fr):
                        ends[f"leg{i}"].send(can.Message(
                            arbitration_id=m.arbitration_id, data=m.data, dlc=m.dlc,
                            is_extended_id=False, is_remote_frame=m.is_remote_frame,
                            timestamp=(t - 1000 + k) / 1e9))
                gw.service(t)
                for n, b in ends.items():
                    while (m := b.recv(timeout=0)) is not None:
                        seen.append((n, m.arbitration_id, bytes(m.data), m.timestamp))
        (pa, _, _, ga, seen_a), (pb, _, _, gb, seen_b) = runs
        assert len(pa.commands) > 1000
        assert pa.commands == pb.commands
        assert ga.health() == gb.health()
        assert seen_a == seen_b
        nodes = [n for v in ga.health().values() if "nodes" in v for n in v["nodes"].values()]
        counts = {k: sum(n[k] for n in nodes)
                  for k in ("crc", "length", "repeated", "skipped", "out_of_range", "timeouts")}
        assert all(counts.values()), counts  # every kind of reject and a brake exercised
        bus = ga.legs[0].bus_health
        assert bus.unknown_id and bus.not_for_us
    finally:
        for _, ends, dev, _, _ in runs:
            for b in (*ends.values(), *dev.values()):
                b.shutdown()
