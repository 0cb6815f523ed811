"""The supervision detectors (firmware/supervision.py) run on what the firmware read in a log.

`firmware_view(log)` yields, per control cycle, the frames the firmware's HAL read at its poll:
the log's frames in lockstep order (tools/replay.py) through the run's own faults. `detector_run`
decodes each leg's strut lengths and velocities from the TPDOs that pass the E2E checks and runs
the stuck-encoder and length/velocity consistency detectors on them, so their false-alarm margin
on fault-free runs and their detection time on faulted runs are measured on exactly the data the
firmware would give them, before the firmware calls them. `oscillation_track` runs the
oscillation monitor's own measure on the firmware's IMU readings and on the true body rates.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import can
import numpy as np

from firmware.params import load_params
from firmware.supervision import ForceTracking, LengthRateConsistency, StuckSignal
from hal.codec import load_protocol
from tools.faults.fault_spec import parse_faults
from tools.faults.inject import FaultInjector
from tools.profiles import load_profile
from tools.replay import ReplayBus, _Ends, logged_ticks


@dataclass(frozen=True)
class DetectorConfig:
    """Thresholds (SI): stuck = `cycles` frozen cycles at >= `arm_quanta` quanta per cycle;
    consistency tolerance `tol_m` on |ΔL - ½(v_k + v_{k-1}) T|; force tracking: |f - f̂| beyond
    `force_tol_n` + `force_tol_rel`·|f̂| for `force_cycles` cycles, not judged for `force_settle_s`
    after activation, f̂ through the firmware's own `control.actuator_lag_s` and one cycle of
    transport. The firmware's own `[supervision]` values by default (`from_firmware`)."""

    arm_quanta: float
    cycles: int
    tol_m: float
    force_tol_n: float
    force_tol_rel: float
    force_cycles: int
    force_settle_s: float
    force_delay_cycles: int

    @classmethod
    def from_firmware(cls, overrides: Sequence[str] = ()) -> DetectorConfig:
        """The thresholds firmware/params.toml `[supervision]` gives the firmware itself."""
        s = load_params(None, list(overrides)).supervision
        return cls(arm_quanta=s.stuck_arm_quanta, cycles=s.stuck_cycles,
                   tol_m=s.consistency_tol_m, force_tol_n=s.force_tol_n,
                   force_tol_rel=s.force_tol_rel, force_cycles=s.force_cycles,
                   force_settle_s=s.force_settle_s, force_delay_cycles=s.force_delay_cycles)


@dataclass
class DetectorRun:
    ticks: int
    period_ns: int
    stuck_max_run: dict[str, int] = field(default_factory=dict)  # per leg, fault-free margin
    residual_max_m: dict[str, float] = field(default_factory=dict)
    first_stuck_tick: int = -1
    first_inconsistent_tick: int = -1
    force_max_run: dict[str, int] = field(default_factory=dict)
    force_residual_max_n: dict[str, float] = field(default_factory=dict)
    first_force_tick: int = -1


def firmware_view(log: str | Path) -> Iterator[tuple[int, int, dict[str, list[can.Message]]]]:
    """(tick, poll time ns, {bus: frames read}) of every control cycle of the log."""
    meta, ticks = logged_ticks(Path(log))
    names = sorted({f[0] for tick in ticks for f in tick.sent})
    protocol = load_protocol()
    inj = FaultInjector(parse_faults(json.loads(meta.get("faults", "[]")), protocol, names),
                        protocol, int(meta.get("seed", "1")))
    raw = {b: ReplayBus(b) for b in names}
    ends = _Ends(dict(raw), {b: ReplayBus(b) for b in names})
    inj.install(ends)
    profile = load_profile(meta.get("profile", "hardware"))
    now = [0]
    inj.bind(lambda: now[0])
    try:
        for k, tick in enumerate(ticks):
            for bus, t_ns, fid, data in tick.poll:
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


def detector_run(log: str | Path, cfg: DetectorConfig | None = None,
                 onset_ns: int = 0) -> DetectorRun:
    """Run the detectors on every leg bus of `log`; first detections counted from `onset_ns`."""
    cfg = cfg if cfg is not None else DetectorConfig.from_firmware()
    protocol = load_protocol()
    meta, ticks = logged_ticks(Path(log))
    txs = [t.sent for t in ticks]
    T_ns = load_profile(meta.get("profile", "hardware")).period_ns
    T = T_ns * 1e-9
    lag_s = load_params(None, [], period_s=T).controllers.control.actuator_lag_s
    tpdo = {protocol.node_message(n, "TPDO").frame_id: (n.strut, protocol.node_message(n, "TPDO"))
            for n in protocol.cylinders}
    rpdo = {protocol.node_message(n, "RPDO").frame_id: (n.strut, protocol.node_message(n, "RPDO"))
            for n in protocol.cylinders}
    quantum = tpdo[min(tpdo)][1].spec.signal("strut_length").scale
    legs: dict[str, dict] = {}
    res = DetectorRun(0, T_ns)
    for k, now, frames in firmware_view(log):
        res.ticks = k + 1
        for bus, msgs in frames.items():
            if bus == "body":
                continue
            st = legs.get(bus)
            if st is None:
                st = legs[bus] = _leg_detectors(cfg, quantum, T, lag_s)
            _read_tpdos(msgs, tpdo, st)
            # the commands the firmware sent last cycle (FORCE on all six, or not forcing)
            forcing = k > 0 and _commands(txs[k - 1], bus, rpdo, st["cmd"])
            if not st["seen"].all():
                continue  # a cycle the firmware would not control on (HAL: reading invalid)
            _update_leg(res, st, bus, k, now >= onset_ns, forcing)
    return res


def _leg_detectors(cfg: DetectorConfig, quantum: float, T: float, lag_s: float) -> dict:
    """One leg's last readings (SI), its detectors and the commands last sent to it."""
    return {
        "L": np.zeros(6), "V": np.zeros(6), "F": np.zeros(6), "seen": np.zeros(6, bool),
        "stuck": StuckSignal(6, quantum, T, cfg.arm_quanta, cfg.cycles),
        "cons": LengthRateConsistency(6, T, cfg.tol_m),
        "force": ForceTracking(6, T, lag_s, cfg.force_delay_cycles, cfg.force_tol_n,
                               cfg.force_tol_rel, cfg.force_cycles,
                               round(cfg.force_settle_s / T)),
        "cmd": np.zeros(6), "forcing": False,
    }


def _read_tpdos(msgs: list[can.Message], tpdo: dict, st: dict) -> None:
    """Length, velocity, force of every strut whose TPDO passed the E2E and range checks."""
    L, V, F, seen = st["L"], st["V"], st["F"], st["seen"]
    seen[:] = False
    for m in msgs:
        e = tpdo.get(m.arbitration_id)
        if e is None or not e[1].crc_ok(m.data):
            continue
        (length, vel, force), bad = e[1].decode_payload(m.data)
        if bad:
            continue
        L[e[0]], V[e[0]], F[e[0]] = length, vel, force
        seen[e[0]] = True


def _update_leg(res: DetectorRun, st: dict, bus: str, k: int, after: bool, forcing: bool) -> None:
    """One control cycle of a leg's detectors; margins and first detections into `res`."""
    L, V, F = st["L"], st["V"], st["F"]
    s = st["stuck"].update(L, V)
    c = st["cons"].update(L, V)
    if forcing and not st["forcing"]:
        st["force"].reset(F)
    elif forcing:
        f = st["force"].update(F, st["cmd"])
        if after and f.any() and res.first_force_tick < 0:
            res.first_force_tick = k
        res.force_max_run[bus] = int(st["force"].max_run.max())
        if not st["force"].settling:
            res.force_residual_max_n[bus] = max(res.force_residual_max_n.get(bus, 0.0),
                                                float(st["force"].residual.max()))
    st["forcing"] = forcing
    if after and s.any() and res.first_stuck_tick < 0:
        res.first_stuck_tick = k
    if after and c.any() and res.first_inconsistent_tick < 0:
        res.first_inconsistent_tick = k
    res.stuck_max_run[bus] = int(st["stuck"].max_run.max())
    res.residual_max_m[bus] = max(res.residual_max_m.get(bus, 0.0),
                                  float(st["cons"].residual.max()))


def _commands(tx, bus: str, rpdo, out: np.ndarray) -> bool:
    """Fill `out` with the force commands of `bus` in one tick's tx frames; True if all FORCE."""
    n = 0
    for b, _t, fid, data in tx:
        e = rpdo.get(fid)
        if b != bus or e is None:
            continue
        (mode, force), _bad = e[1].decode_payload(data)
        if int(mode) != 1:
            return False
        out[e[0]] = force
        n += 1
    return n == 6


@dataclass
class OscillationTrack:
    """The oscillation monitor's measure over a run's ACTIVE cycles (rad/s, per cycle): from
    the firmware's IMU gyro (what the monitor saw) and from the plant's true body rates (is the
    body really oscillating?), with `limit` the firmware's own threshold."""

    t_s: np.ndarray
    imu_radps: np.ndarray
    truth_radps: np.ndarray
    limit: float

    @property
    def margin(self) -> float:
        """Worst IMU band RMS over the threshold (< 1: never degrades)."""
        return float(self.imu_radps.max()) / self.limit if self.imu_radps.size else 0.0


def oscillation_track(log: str | Path, overrides: Sequence[str] = ()) -> OscillationTrack:
    """`firmware.supervisor.BandRms` (the monitor's own filter, `[supervision]` thresholds) on the
    log's /fw/imu gyro and /plant/truth body rates, from activation to the first mode after it."""
    from firmware.supervisor import BandRms
    from tools.logtools.reader import open_log
    from tools.truth import TRUTH_TOPIC

    with open_log(log) as lg:
        meta = lg.run_metadata()
        T = load_profile(meta.get("profile", "hardware")).period_s
        modes = [(t, m["mode"]) for _, t, m in lg.decoded(["/fw/mode"])]
        t_on = next((t for t, m in modes if m == "ACTIVE"), None)
        if t_on is None:
            return OscillationTrack(np.zeros(0), np.zeros(0), np.zeros(0), math.nan)
        t_off = next((t for t, m in modes if t > t_on and m != "ACTIVE"), 1 << 62)
        imu = [(t, m["gyro"]) for _, t, m in lg.decoded(["/fw/imu"])
               if t_on <= t < t_off]
        truth = [m["body_twist"][3:5] for _, t, m in lg.decoded([TRUTH_TOPIC])
                 if t_on <= t < t_off]  # one per cycle, at its end: cycle by cycle with the IMU's
    s = load_params(None, list(overrides), period_s=T).supervision
    fw, tr = (BandRms(s.oscillation_band_hz, s.oscillation_window_s, T) for _ in range(2))
    ts, a, b = [], [], []
    for (t, g), w in zip(imu, truth, strict=False):
        ts.append((t - modes[0][0]) * 1e-9)
        a.append(fw.update(g[0], g[1]))
        b.append(tr.update(w[0], w[1]))
    return OscillationTrack(np.array(ts), np.array(a), np.array(b), s.oscillation_limit_radps)
