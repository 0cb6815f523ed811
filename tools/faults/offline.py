"""The supervision detectors (firmware/supervision.py) run on what the firmware read in a log.

`firmware_view(log)` yields, per control cycle, the frames the firmware's HAL read at its poll:
the log's frames in lockstep order (tools/replay.py) through the run's own faults. `detector_run`
decodes each leg's strut lengths and velocities from the TPDOs that pass the E2E checks and runs
the stuck-encoder and length/velocity consistency detectors on them, so their false-alarm margin
on fault-free runs and their detection time on faulted runs are measured on exactly the data the
firmware would give them, before the firmware calls them.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import can
import numpy as np

from firmware.supervision import LengthRateConsistency, StuckSignal
from hal.codec import load_protocol
from tools.faults.inject import FaultInjector
from tools.faults.spec import parse_faults
from tools.profiles import load_profile
from tools.replay import ReplayBus, _Ends, _frames


@dataclass(frozen=True)
class DetectorConfig:
    """Thresholds (SI): stuck = `cycles` frozen cycles at >= `arm_quanta` quanta per cycle;
    consistency tolerance `tol_m` on |ΔL - ½(v_k + v_{k-1}) T|."""

    arm_quanta: float = 2.0
    cycles: int = 3
    tol_m: float = 2.0e-4


@dataclass
class DetectorRun:
    ticks: int
    period_ns: int
    stuck_max_run: dict[str, int] = field(default_factory=dict)  # per leg, fault-free margin
    residual_max_m: dict[str, float] = field(default_factory=dict)
    first_stuck_tick: int = -1
    first_inconsistent_tick: int = -1


def firmware_view(log: str | Path) -> Iterator[tuple[int, int, dict[str, list[can.Message]]]]:
    """(tick, poll time ns, {bus: frames read}) of every control cycle of the log."""
    meta, polls, txs = _frames(Path(log))
    names = sorted({f[0] for tick in txs for f in tick})
    protocol = load_protocol()
    raw = {b: ReplayBus(b) for b in names}
    ends = _Ends(dict(raw), {b: ReplayBus(b) for b in names})
    inj = FaultInjector(parse_faults(json.loads(meta.get("faults", "[]")), protocol, names),
                        protocol, int(meta.get("seed", "1")))
    inj.install(ends)
    profile = load_profile(meta.get("profile", "hardware"))
    now = [0]
    inj.bind(lambda: now[0])
    try:
        for k, poll in enumerate(polls):
            for bus, t_ns, fid, data in poll:
                raw[bus].rx.append(can.Message(arbitration_id=fid, data=data,
                                               is_extended_id=False, timestamp=t_ns / 1e9))
            now[0] = k * profile.period_ns + profile.sensor_window_ns
            out = {}
            for b, end in ends.firmware.items():
                got = []
                while (m := end.recv(0)) is not None:
                    got.append(m)
                out[b] = got
            yield k, now[0], out
    finally:
        for b in (*ends.firmware.values(), *ends.plant.values()):
            b.shutdown()


def detector_run(log: str | Path, cfg: DetectorConfig = DetectorConfig(),
                 onset_ns: int = 0) -> DetectorRun:
    protocol = load_protocol()
    meta = _frames(Path(log))[0]
    T_ns = load_profile(meta.get("profile", "hardware")).period_ns
    T = T_ns * 1e-9
    tpdo = {protocol.node_message(n, "TPDO").frame_id: (n.strut, protocol.node_message(n, "TPDO"))
            for n in protocol.cylinders}
    quantum = tpdo[min(tpdo)][1].spec.signal("strut_length").scale
    legs: dict[str, tuple] = {}
    res = DetectorRun(0, T_ns)
    for k, now, frames in firmware_view(log):
        res.ticks = k + 1
        for bus, msgs in frames.items():
            if bus == "body":
                continue
            st = legs.setdefault(bus, (np.zeros(6), np.zeros(6),
                                       StuckSignal(6, quantum, T, cfg.arm_quanta, cfg.cycles),
                                       LengthRateConsistency(6, T, cfg.tol_m), np.zeros(6, bool)))
            L, V, stuck, cons, seen = st
            seen[:] = False
            for m in msgs:
                e = tpdo.get(m.arbitration_id)
                if e is None or not e[1].crc_ok(m.data):
                    continue
                (length, vel, _f), bad = e[1].decode_payload(m.data)
                if bad:
                    continue
                L[e[0]], V[e[0]] = length, vel
                seen[e[0]] = True
            if not seen.all():
                continue  # a cycle the firmware would not control on (HAL: reading invalid)
            s = stuck.update(L, V)
            c = cons.update(L, V)
            after = now >= onset_ns
            if after and s.any() and res.first_stuck_tick < 0:
                res.first_stuck_tick = k
            if after and c.any() and res.first_inconsistent_tick < 0:
                res.first_inconsistent_tick = k
            res.stuck_max_run[bus] = int(stuck.max_run.max())
            res.residual_max_m[bus] = max(res.residual_max_m.get(bus, 0.0),
                                          float(cons.residual.max()))
    return res
