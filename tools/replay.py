"""Replay a log's firmware-received frames into a freshly built firmware, open loop, and compare.

`replay(log, sets)` rebuilds the firmware exactly as the run did (`tools.assembly.plan_run`
with the log's scenario, controller, overrides and final scenario options, then the same
`FirmwareConfig`), re-applies the log's fault specs on the firmware's side of each bus (the log
keeps frames as their sender put them on the wire, tools/faults/inject.py), and steps it tick by
tick in sim time on buses that deliver the logged frames. It then compares what the firmware
sends with the logged frames: "identical", or the first divergence (tick, bus, id, bytes), and the
size of the change per command signal over the whole run (max |Δ force_cmd| per strut, drive-mode
changes), which is what `--set` is for: the regression of a firmware change against recorded runs.

Which poll a logged frame reaches: the recorder writes every frame in the order it went on the
wire in lockstep (one stream, file order). A frame the plant sent after tick k's SYNC and before
the firmware's first command of tick k (the answers to the SYNC, the IMU sample due then) was
read at tick k's poll; a frame sent after those commands (heartbeats, IMU samples between
ticks) at tick k+1's. A deployed run's log (real bus, firmware monotonic clock) has neither that
order nor sim-time stamps: it is refused with one line (not supported yet).
"""

from __future__ import annotations

import json
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import can

from firmware.app import Firmware
from firmware.clock import SimClock
from firmware.telemetry import NullTelemetry
from hal.codec import load_protocol
from tools.assembly import plan_run
from tools.errors import UsageError
from tools.faults import FaultInjector, parse_faults
from tools.logtools.reader import open_log


class ReplayBus(can.BusABC):
    """A bus end that delivers queued frames and records what is sent."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.rx: deque[can.Message] = deque()
        self.sent: list[tuple[str, int, bytes]] = []
        super().__init__(channel=name)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.sent.append((self.name, msg.arbitration_id, bytes(msg.data)))

    def _recv_internal(self, timeout):
        return (self.rx.popleft() if self.rx else None), False


@dataclass
class Divergence:
    tick: int
    bus: str
    can_id: int
    logged: str  # hex, "" = no frame
    replayed: str


@dataclass
class ReplayResult:
    ticks: int
    frames_compared: int
    divergence: Divergence | None
    changes: dict[str, float] = field(default_factory=dict)  # per command signal, max |Δ|
    mode_changes: int = 0  # commands whose drive mode differs

    @property
    def identical(self) -> bool:
        return self.divergence is None


def _frames(log: Path):
    """Per tick: rx frames for its poll [(bus, t_ns, id, bytes)] and the tx frames logged."""
    with open_log(log) as lg:
        meta = lg.run_metadata()
        topics = [t for t in lg.topics() if t.startswith("/can/")]
        if not topics or "/can/leg0" not in topics:
            raise UsageError(f"{log}: no CAN frames of leg0: not a wheelleg run log")
        polls: list[list] = []
        txs: list[list] = []
        pending_next: list = []
        wrote = True
        for _ch, _t, m in lg.decoded(topics):
            frame = (m["bus"], int(m["t_ns"]), int(m["id"]), bytes.fromhex(m["data"]))
            if m["dir"] == "tx":
                if m["bus"] == "leg0" and frame[2] == 0x080:  # SYNC on leg0 opens a tick
                    polls.append(pending_next)
                    txs.append([])
                    pending_next = []
                    wrote = False
                elif frame[2] != 0x080:
                    wrote = True
                if txs:
                    txs[-1].append(frame)
            elif not txs or wrote:
                pending_next.append(frame)
            else:
                polls[-1].append(frame)
    return meta, polls, txs


def _scenario_options(meta: dict) -> list[str]:
    opts = json.loads(meta.get("scenario_options", "{}"))
    return [f"{k}={json.dumps(v)}" for k, v in opts.items()]


def build_firmware(meta: dict, sets: Sequence[str], buses: dict):
    """The firmware of the log's run (plus `sets`), on `buses`; returns (fw, clock, profile)."""
    try:
        scenario, controller = meta["scenario"], meta.get("controller", "mpc")
        overrides = json.loads(meta.get("overrides", "[]"))
    except (KeyError, ValueError) as e:
        raise UsageError(f"log metadata incomplete for replay: {e}") from None
    for s in sets:
        if s.split("=", 1)[0].strip().startswith("plant."):
            raise UsageError(f"--set {s}: the plant is not run in a replay (open loop)")
    plan = plan_run(scenario, controller, [*overrides, *sets], None, _scenario_options(meta))
    clock = SimClock(0)
    fw = Firmware(plan.params, plan.protocol, plan.hal, buses, clock, NullTelemetry(),
                  plan.firmware_config())
    return fw, clock, plan.profile, plan.protocol


def replay(log: str | Path, sets: Sequence[str] = ()) -> ReplayResult:
    log = Path(log)
    meta, polls, txs = _frames(log)
    if meta.get("clock_source", "sim") != "sim":
        raise UsageError(f"{log}: a {meta.get('run_kind', 'deploy')} log (clock "
                         f"{meta.get('clock_source')}): replay supports lockstep logs only")
    names = sorted({f[0] for tick in txs for f in tick}, key=lambda b: (b == "body", b))
    protocol = load_protocol()
    try:
        fault_texts = json.loads(meta.get("faults", "[]"))
        seed = int(meta.get("seed", "1"))
    except ValueError as e:
        raise UsageError(f"{log}: run metadata: {e}") from None
    inj = FaultInjector(parse_faults(fault_texts, protocol, names), protocol, seed)
    raw = {b: ReplayBus(b) for b in names}
    net = _Ends(dict(raw), {b: ReplayBus(b) for b in names})
    inj.install(net)  # the firmware reads through the faults the run had
    try:
        return _run(meta, sets, net, raw, inj, polls, txs)
    finally:
        for b in (*net.firmware.values(), *net.plant.values()):
            b.shutdown()


def _run(meta, sets, net, raw, inj, polls, txs) -> ReplayResult:
    fw, clock, profile, protocol = build_firmware(meta, sets, net.firmware)
    inj.bind(clock.now_ns)
    rpdo = {protocol.node_message(n, "RPDO").frame_id: (n.strut, protocol.node_message(n, "RPDO"))
            for n in protocol.cylinders}
    T, sw, cl = profile.period_ns, profile.sensor_window_ns, profile.compute_latency_ns
    first: Divergence | None = None
    changes: dict[str, float] = {}
    mode_changes = compared = 0
    for k, (poll, logged) in enumerate(zip(polls, txs, strict=True)):
        t = k * T
        for b in raw.values():
            b.sent.clear()
        clock.set(t)
        fw.run_phase("sync")
        for bus, t_ns, fid, data in poll:
            raw[bus].rx.append(can.Message(arbitration_id=fid, data=data,
                                           is_extended_id=False, timestamp=t_ns / 1e9))
        clock.set(t + sw)
        fw.run_phase("compute")
        clock.set(t + sw + cl)
        fw.run_phase("write")
        fw.end_tick()
        got = sorted(f for b in raw.values() for f in b.sent)
        want = sorted((b, i, d) for b, _t, i, d in logged)
        compared += len(want)
        if got != want and first is None:
            first = _first_difference(k, want, got)
        mode_changes += _compare_commands(want, got, rpdo, changes)
    return ReplayResult(len(txs), compared, first, changes, mode_changes)


@dataclass
class _Ends:
    """The two ends' bus dicts, as tools.harness.BusNetwork holds them."""

    firmware: dict
    plant: dict


def _first_difference(k: int, want, got) -> Divergence:
    for i in range(max(len(want), len(got))):
        w = want[i] if i < len(want) else None
        g = got[i] if i < len(got) else None
        if w != g:
            ref = w or g
            return Divergence(k, ref[0], ref[1], w[2].hex() if w else "", g[2].hex() if g else "")
    raise AssertionError("no difference")


def _compare_commands(want, got, rpdo, changes: dict[str, float]) -> int:
    """Accumulate max |Δ force_cmd| per leg/strut; return commands whose drive mode differs."""
    w = {(b, i): d for b, i, d in want if i in rpdo}
    g = {(b, i): d for b, i, d in got if i in rpdo}
    modes = 0
    for key in w.keys() & g.keys():
        strut, codec = rpdo[key[1]]
        (mw, fw_), _ = codec.decode_payload(w[key])
        (mg, fg), _ = codec.decode_payload(g[key])
        name = f"{key[0]}.strut{strut}.force_cmd_n"
        changes[name] = max(changes.get(name, 0.0), abs(fg - fw_))
        modes += int(mw != mg)
    return modes
