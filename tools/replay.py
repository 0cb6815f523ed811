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
ticks) at tick k+1's.

A deployed run's log (`wheelleg deploy`: real buses, the firmware on the monotonic clock) has
neither sim time nor lockstep order; it has, per cycle, a `/rt/cycle` record
(tools/cycle_record.py): every clock reading the firmware made in that cycle, the deadlines
skipped and the safe stop asked for before it, written in file order after the cycle's frames.
Its replay is tick by tick as the firmware saw it: the frames received in a cycle (those logged
since the previous record, stamped with their logged receive times) are in the bus's queue
before the compute phase reads it; the firmware's clock hands out the recorded readings in
order; skips and stops are re-applied where the runner made them. "Identical" then means what it
means in lockstep: the same frames (bus, id, bytes) in every cycle; the wall-clock jitter of the
run is in the inputs, not a tolerance. Not reproduced: a frame whose send failed (not logged: a
divergence, logged "(none)") and an error frame (the frame log keeps no error flag: it replays
as a data frame).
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
from tools.cycle_record import CYCLE_TOPIC, ReplayClock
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


@dataclass
class LoggedTick:
    """One cycle of the log: frames for its poll [(bus, t_ns, id, bytes)], the frames the firmware
    sent, and (deploy logs) its `/rt/cycle` record."""

    poll: list = field(default_factory=list)
    sent: list = field(default_factory=list)
    clock_ns: list[int] | None = None
    skipped: int = 0
    stop: str = ""


def logged_ticks(log: Path) -> tuple[dict, list[LoggedTick]]:
    with open_log(log) as lg:
        meta = lg.run_metadata()
        topics = [t for t in lg.topics() if t.startswith("/can/")]
        if not topics or "/can/leg0" not in topics:
            raise UsageError(f"{log}: no CAN frames of leg0: not a wheelleg run log")
        if meta.get("clock_source", "sim") == "sim":
            return meta, _lockstep_ticks(lg.decoded(topics))
        if CYCLE_TOPIC not in lg.topics():
            raise UsageError(f"{log}: a {meta.get('run_kind', 'deploy')} log without {CYCLE_TOPIC}"
                             " records (the clock the firmware read): cannot be replayed")
        try:
            offset = int(meta.get("epoch_offset_ns", "0"))
        except ValueError as e:
            raise UsageError(f"{log}: run metadata epoch_offset_ns: {e}") from None
        return meta, _deploy_ticks(lg.decoded([*topics, CYCLE_TOPIC]), offset)


def _frame(m: dict, offset: int = 0) -> tuple:
    return m["bus"], int(m["t_ns"]) - offset, int(m["id"]), bytes.fromhex(m["data"])


def _lockstep_ticks(messages) -> list[LoggedTick]:
    """Ticks opened by leg0's SYNC; a frame received before the tick's first command is its poll's,
    one received after it the next tick's (the lockstep order, module docstring)."""
    ticks: list[LoggedTick] = []
    pending_next: list = []
    wrote = True
    for _ch, _t, m in messages:
        frame = _frame(m)
        if m["dir"] == "tx":
            if m["bus"] == "leg0" and frame[2] == 0x080:  # SYNC on leg0 opens a tick
                ticks.append(LoggedTick(poll=pending_next))
                pending_next = []
                wrote = False
            elif frame[2] != 0x080:
                wrote = True
            if ticks:
                ticks[-1].sent.append(frame)
        elif not ticks or wrote:
            pending_next.append(frame)
        else:
            ticks[-1].poll.append(frame)
    return ticks


def _deploy_ticks(messages, offset: int) -> list[LoggedTick]:
    """A cycle = the frames since the previous `/rt/cycle` record, closed by its own record; frame
    times back on the firmware clock (log time - epoch offset)."""
    ticks: list[LoggedTick] = []
    cur = LoggedTick()
    for ch, _t, m in messages:
        if ch.topic == CYCLE_TOPIC:
            cur.clock_ns = [int(x) for x in m["clock_ns"]]
            cur.skipped, cur.stop = int(m["skipped"]), str(m["stop"])
            ticks.append(cur)
            cur = LoggedTick()
        elif m["dir"] == "tx":
            cur.sent.append(_frame(m, offset))
        else:
            cur.poll.append(_frame(m, offset))
    return ticks


def _scenario_options(meta: dict) -> list[str]:
    opts = json.loads(meta.get("scenario_options", "{}"))
    return [f"{k}={json.dumps(v)}" for k, v in opts.items()]


def build_firmware(meta: dict, sets: Sequence[str], buses: dict, clock):
    """The firmware of the log's run (plus `sets`) on `buses` and `clock`; (fw, profile,
    protocol)."""
    try:
        scenario, controller = meta["scenario"], meta.get("controller", "mpc")
        overrides = json.loads(meta.get("overrides", "[]"))
    except (KeyError, ValueError) as e:
        raise UsageError(f"log metadata incomplete for replay: {e}") from None
    for s in sets:
        if s.split("=", 1)[0].strip().startswith("plant."):
            raise UsageError(f"--set {s}: the plant is not run in a replay (open loop)")
    plan = plan_run(scenario, controller, [*overrides, *sets], None, _scenario_options(meta))
    fw = Firmware(plan.params, plan.protocol, plan.hal, buses, clock, NullTelemetry(),
                  plan.firmware_config())
    return fw, plan.profile, plan.protocol


def replay(log: str | Path, sets: Sequence[str] = ()) -> ReplayResult:
    log = Path(log)
    meta, ticks = logged_ticks(log)
    deployed = meta.get("clock_source", "sim") != "sim"
    names = sorted({f[0] for tick in ticks for f in tick.sent}, key=lambda b: (b == "body", b))
    protocol = load_protocol()
    try:
        fault_texts = json.loads(meta.get("faults", "[]"))
        seed = int(meta.get("seed", "1"))
    except ValueError as e:
        raise UsageError(f"{log}: run metadata: {e}") from None
    inj = FaultInjector(parse_faults(fault_texts, protocol, names), protocol, seed)
    raw = {b: ReplayBus(b) for b in names}
    net = _Ends(dict(raw), {b: ReplayBus(b) for b in names})
    if not deployed:
        inj.install(net)  # the firmware reads through the faults the run had
    try:
        if deployed:
            return _run_deployed(meta, sets, raw, ticks)
        return _run(meta, sets, net, raw, inj, ticks)
    finally:
        for b in (*net.firmware.values(), *net.plant.values()):
            b.shutdown()


def _run(meta, sets, net, raw, inj, ticks: list[LoggedTick]) -> ReplayResult:
    clock = SimClock(0)
    fw, profile, protocol = build_firmware(meta, sets, net.firmware, clock)
    inj.bind(clock.now_ns)
    T, sw, cl = profile.period_ns, profile.sensor_window_ns, profile.compute_latency_ns
    cmp = _Comparison(protocol)
    for k, tick in enumerate(ticks):
        t = k * T
        clock.set(t)
        fw.run_phase("sync")
        _deliver(raw, tick.poll)
        clock.set(t + sw)
        fw.run_phase("compute")
        clock.set(t + sw + cl)
        fw.run_phase("write")
        fw.end_tick()
        cmp.tick(k, tick.sent, raw)
    return cmp.result(len(ticks))


def _run_deployed(meta, sets, raw, ticks: list[LoggedTick]) -> ReplayResult:
    """Tick by tick as the deployed firmware saw it (module docstring)."""
    clock = ReplayClock()
    if ticks:
        clock.load(ticks[0].clock_ns)  # its construction's readings lead the first record
    fw, _profile, protocol = build_firmware(meta, sets, raw, clock)
    cmp = _Comparison(protocol)
    for k, tick in enumerate(ticks):
        if k:
            clock.load(tick.clock_ns)
        if tick.skipped:
            fw.skip_ticks(tick.skipped)
        if tick.stop:
            fw.request_safe_stop(tick.stop)
        fw.run_phase("sync")
        _deliver(raw, tick.poll)
        fw.run_phase("compute")
        fw.run_phase("write")
        fw.end_tick()
        cmp.tick(k, tick.sent, raw)
    return cmp.result(len(ticks))


def _deliver(raw: dict, poll: list) -> None:
    for bus, t_ns, fid, data in poll:
        raw[bus].rx.append(can.Message(arbitration_id=fid, data=data, is_extended_id=False,
                                       timestamp=t_ns / 1e9))


class _Comparison:
    """Logged vs replayed frames, tick by tick: the first divergence and the change per command."""

    def __init__(self, protocol) -> None:
        self.rpdo = {protocol.node_message(n, "RPDO").frame_id:
                     (n.strut, protocol.node_message(n, "RPDO")) for n in protocol.cylinders}
        self.first: Divergence | None = None
        self.changes: dict[str, float] = {}
        self.mode_changes = self.compared = 0

    def tick(self, k: int, logged: list, raw: dict) -> None:
        got = sorted(f for b in raw.values() for f in b.sent)
        for b in raw.values():
            b.sent.clear()
        want = sorted((b, i, d) for b, _t, i, d in logged)
        self.compared += len(want)
        if got != want and self.first is None:
            self.first = _first_difference(k, want, got)
        self.mode_changes += _compare_commands(want, got, self.rpdo, self.changes)

    def result(self, ticks: int) -> ReplayResult:
        return ReplayResult(ticks, self.compared, self.first, self.changes, self.mode_changes)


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
