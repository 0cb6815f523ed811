"""Benchmark group `can`: codec cost per frame (ours vs cantools), a leg's batch of six TPDOs
(compiled kernel, with its reference ratio), one lockstep cycle of frames.

The cycle case runs the real drivers and plant devices over the in-process buses: per leg
1 SYNC + 6 TPDO + 6 RPDO (sent, received, checked, decoded) x 4 legs, plus the IMU's 2 frames,
through the bus timelines; once per backend of `hal.bus.SIM_INTERFACES` (the first is the one
the 100 µs budget is for; `virtual` is python-can's, for comparison). `plant_devices_median_us`
is the plant devices' share of a cycle (the rest is the firmware's drivers and the buses).
"""

from __future__ import annotations

import itertools
import time

import cantools
import numpy as np

from hal.batch_codec import BatchEncoder
from hal.bus import SIM_INTERFACES, open_sim_pair
from hal.codec import load_protocol
from hal.hal_config import load_hal_config
from hal.rx import BodyBusRx, LegBusRx
from hal.timeline import BusTimeline
from hal.tx import Actuator, SyncSender
from plant.devices import PlantGateway
from tools.benchmarks.timing import measure

NAME = "can"
HELP = "CAN codec encode/decode per frame (ours vs cantools) and one 4-leg cycle of frames"

PERIOD_NS = 3_000_000


class _Plant:
    """Just enough plant for the devices: constant samples, commands stored."""

    def __init__(self) -> None:
        self.n_legs = 4
        self.t_ns = 0
        self.imu_period_ns = PERIOD_NS  # one IMU sample per cycle, as the cycle case counts
        self.lengths = np.full(6, 1.0) + 0.001 * np.arange(6)
        self.zeros = np.zeros(6)

    def command_strut(self, leg, strut, force_n, mode, t_apply_ns) -> None:
        pass

    def sample_struts(self, leg):
        return self.lengths, self.zeros, self.zeros

    def sample_imu(self):
        return (0.01, 0.02, 0.03), (0.0, 0.0, 9.81)


def _codec_cases(repeat: int) -> dict:
    proto = load_protocol()
    db = cantools.database.load_file(proto.path)
    tpdo = proto.message("CYL1_TPDO")
    frame = tpdo.encode((1.0, 0.1, -100.0), 3)
    values = {
        "e2e_crc": 0,
        "e2e_counter": 3,
        "strut_length": 1.0,
        "strut_velocity": 0.1,
        "strut_force": -100.0,
    }
    fid = tpdo.frame_id
    return {
        "encode TPDO (ours, incl. E2E CRC)": measure(
            lambda: tpdo.encode((1.0, 0.1, -100.0), 3), repeat=repeat
        ),
        "encode TPDO (cantools, no CRC)": measure(
            lambda: db.encode_message(fid, values), repeat=repeat
        ),
        "decode TPDO (ours, range-checked)": measure(
            lambda: tpdo.decode_payload(frame), repeat=repeat
        ),
        "check CRC TPDO (ours, byte loop)": measure(lambda: tpdo.crc_ok(frame), repeat=repeat),
        "unpack TPDO (ours: CRC by tables, counter, decode, range)": measure(
            lambda: tpdo.unpack(frame), repeat=repeat
        ),
        "decode TPDO (cantools)": measure(lambda: db.decode_message(fid, frame), repeat=repeat),
        **_batch_case(proto, repeat),
    }


def _batch_case(proto, repeat: int) -> dict:
    """A leg's six TPDOs encoded by the compiled batch kernel and by its reference."""
    batch = BatchEncoder([proto.node_message(n, "TPDO") for n in proto.cylinders])
    batch.values[:] = np.array([[1.0], [0.1], [-100.0]]) + 0.001 * np.arange(6)
    fig = measure(batch.encode, repeat=repeat)
    ref = measure(batch.encode_reference, repeat=repeat)
    fig["reference_median_us"] = ref["median_us"]
    fig["reference_ratio"] = ref["median_us"] / fig["median_us"]
    return {"encode 6 TPDO (batch kernel; reference: the generated codecs)": fig}


def _cycle_case(repeat: int, interface: str) -> dict:
    proto = load_protocol()
    cfg = load_hal_config()
    plant = _Plant()
    names = [f"leg{i}" for i in range(4)] + ["body"]
    run = f"bench-{id(plant)}"
    pairs = {n: open_sim_pair(run, n, interface) for n in names}
    fw = {n: p[0] for n, p in pairs.items()}
    dev = {n: p[1] for n, p in pairs.items()}
    tl = {n: BusTimeline(cfg.bitrate_bps) for n in names}
    gw = PlantGateway(plant, dev, proto, cfg, tl)
    sync = SyncSender(proto)
    legs = [LegBusRx(proto, cfg, PERIOD_NS, f"leg{i}") for i in range(4)]
    acts = [Actuator(proto) for _ in range(4)]
    body = BodyBusRx(proto, cfg, PERIOD_NS)
    forces = np.full(6, 10.0)
    ticks = itertools.count()
    plant_side_ns: list[int] = []  # the plant devices' share of each cycle (gateway services)
    clock = time.perf_counter_ns

    def cycle() -> None:
        t = next(ticks) * PERIOD_NS
        for i in range(4):
            sync.send(fw[names[i]], t, tl[names[i]])
        t0 = clock()
        gw.service(t)
        dt = clock() - t0
        t_rx = t + 1_000_000
        for i in range(4):
            legs[i].poll(fw[names[i]], t_rx)
            legs[i].encoder.read(t_rx)
            legs[i].force_sensor.read(t_rx)
            acts[i].write(fw[names[i]], forces, 1, t_rx, tl[names[i]])
        body.poll(fw["body"], t_rx)
        body.imu.read(t_rx)
        t0 = clock()
        gw.service(t_rx + 500_000)
        plant_side_ns.append(dt + clock() - t0)

    try:
        fig = measure(cycle, repeat=repeat, warmup=20)
        bad = sum(h.rejected for rx in legs for h in rx.health.values())
        fig["frames"] = 4 * 13 + 2
        fig["plant_devices_median_us"] = float(np.median(plant_side_ns[-repeat:])) / 1e3
        fig["rejected"] = bad
        return {f"one cycle, {interface}: 4 legs x (SYNC+6 TPDO+6 RPDO) + IMU": fig}
    finally:
        for d in (fw, dev):
            for b in d.values():
                b.shutdown()


def run(quick: bool = False) -> dict:
    out = _codec_cases(200 if quick else 5000)
    for interface in SIM_INTERFACES:
        out.update(_cycle_case(50 if quick else 1000, interface))
    return out
