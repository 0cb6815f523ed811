"""Fault injection on python-can ends (tools/faults): each kind does what its spec says."""

from __future__ import annotations

import itertools

import can
import jsonschema
import numpy as np
import pytest

from hal.bus import open_bus
from hal.codec import load_protocol
from hal.timeline import BusTimeline
from tools.faults import FaultInjector, parse_faults
from tools.faults.fault_spec import FaultError
from tools.faults.inject import CAN_ERR_BUSOFF, FAULT_SCHEMA, FAULTS_TOPIC

P = load_protocol()
NODE3 = P.cylinders[2]
TPDO3 = P.node_message(NODE3, "TPDO")
RPDO3 = P.node_message(NODE3, "RPDO")
_IDS = itertools.count()
MS = 1_000_000


_OPEN: list = []


class Net:
    """A network of one bus, leg0, as tools.harness.BusNetwork holds it."""

    def __init__(self) -> None:
        ch = f"faults-test-{next(_IDS)}"
        self.firmware = {"leg0": open_bus("leg0", "virtual", ch)}
        self.plant = {"leg0": open_bus("leg0", "virtual", ch)}
        _OPEN.append(self)


@pytest.fixture(autouse=True)
def _shutdown():
    yield
    while _OPEN:
        net = _OPEN.pop()
        for end in (net.firmware, net.plant):
            for bus in end.values():
                bus.shutdown()


class Sink:
    def __init__(self) -> None:
        self.msgs: list[tuple[str, int, dict]] = []

    def declare(self, topic, schema, nondeterministic_fields=()):
        self.schema = schema

    def publish(self, topic, t_ns, msg):
        self.msgs.append((topic, t_ns, dict(msg)))


def setup(*specs, seed=1):
    net = Net()
    inj = FaultInjector(parse_faults(specs, P, ["leg0"]), P, seed)
    inj.install(net)
    now = [0]
    sink = Sink()
    inj.bind(lambda: now[0], sink)
    return net, inj, now, sink


def tpdo(k: int, length=1.0, vel=0.0, force=100.0) -> can.Message:
    return can.Message(arbitration_id=TPDO3.frame_id, is_extended_id=False, dlc=8,
                       data=TPDO3.encode((length, vel, force), k % 15), timestamp=k * 3e-3)


def cycle(net, now, k, **kw) -> list[can.Message]:
    """The plant sends node 3's TPDO of cycle k; the firmware polls at k*3 ms + 1 ms."""
    net.plant["leg0"].raw.send(tpdo(k, **kw)) if hasattr(net.plant["leg0"], "raw") else None
    now[0] = k * 3 * MS + MS
    out = []
    while (m := net.firmware["leg0"].recv(0)) is not None:
        out.append(m)
    return out


@pytest.mark.parametrize("text, what", [
    ("nope:leg0@1s", "unknown kind"),
    ("drop:leg9@1s", "no bus"),
    ("drop:leg0.9@1s", "no node 9"),
    ("stuck:leg0.3@1s", "targets BUS.NODE.SIGNAL"),
    ("stuck:leg0.3.nope@1s", "no signal"),
    ("delay:leg0.3@1s", "needs by"),
    ("drop:leg0.3@soon", "expected a number"),
    ("drop:leg0.3@1s,colour=red", "unknown option"),
    ("drop:leg0.3@1s,p=2", "out of range"),
    ("babble:leg0@1s", "needs a duration"),
    ("babble:leg0@1s+1ms,ends=plant", "ends all|fw"),
    ("drop:leg0.3@1e400s", "too large"),
    ("imu_loss:leg0@1s", "body bus"),
    ("leg0.3", "expected KIND"),
])
def test_bad_specs_are_one_line_errors(text, what):
    with pytest.raises(FaultError) as e:
        parse_faults([text], P, ["leg0"])
    assert what in str(e.value) and "\n" not in str(e.value)


def test_stuck_value_arrives_in_a_valid_frame_with_its_own_counter():
    net, _inj, now, _ = setup("stuck:leg0.3.strut_length@6ms")
    seen = [cycle(net, now, k, length=1.0 + 0.001 * k)[0] for k in range(6)]
    lengths = [TPDO3.decode_payload(m.data)[0][0] for m in seen]
    assert lengths[:2] == pytest.approx([1.0, 1.001])
    assert lengths[2:] == pytest.approx([1.002] * 4)  # frozen at onset (k = 2 -> 6 ms)
    assert all(TPDO3.crc_ok(m.data) for m in seen)
    assert [TPDO3.counter(m.data) for m in seen] == list(range(6))


def test_out_of_range_value_is_out_of_the_dbc_range_with_a_good_crc():
    net, _inj, now, sink = setup("range:leg0.3.strut_force@3ms")
    m0, m1 = cycle(net, now, 0)[0], cycle(net, now, 1)[0]
    assert TPDO3.decode_payload(m0.data)[1] == 0
    assert TPDO3.decode_payload(m1.data)[1] != 0 and TPDO3.crc_ok(m1.data)
    frames = [m for _t, _s, m in sink.msgs if m["event"] == "frame"]
    assert len(frames) == 1  # the invalid reading is reported at the poll it reaches


def test_drop_count_drops_exactly_that_many_inside_the_window():
    net, inj, now, _ = setup("drop:leg0.3@3ms+30ms,count=2")
    got = [len(cycle(net, now, k)) for k in range(8)]
    assert got == [1, 0, 0, 1, 1, 1, 1, 1]
    assert inj.states[0].frames == 2


def test_drop_probability_is_seeded():
    def pattern(seed):
        net, _i, now, _ = setup("drop:leg0.3@0s,p=0.5", seed=seed)
        return [len(cycle(net, now, k)) for k in range(40)]

    assert pattern(1) == pattern(1)
    assert pattern(1) != pattern(2)
    assert 5 < sum(pattern(1)) < 35


def test_delay_holds_a_frame_until_its_stamp_plus_the_delay():
    net, _i, now, _ = setup("delay:leg0.3@3ms+6ms,by=6ms")
    assert len(cycle(net, now, 0)) == 1
    assert cycle(net, now, 1) == []  # sent at 3 ms, due at 9 ms
    assert cycle(net, now, 2) == []  # sent at 6 ms, due at 12 ms
    late = cycle(net, now, 3)  # poll at 10 ms: the held frame, then cycle 3's own
    assert [round(m.timestamp * 1e3) for m in late] == [3, 9]


def test_crc_and_bits_corruption_fail_the_crc_counter_freezes():
    net, _i, now, _ = setup("corrupt:leg0.3@0s+6ms,what=crc", "corrupt:leg0.3@6ms,what=counter")
    ms = [cycle(net, now, k)[0] for k in range(5)]
    assert not TPDO3.crc_ok(ms[0].data) and not TPDO3.crc_ok(ms[1].data)
    assert all(TPDO3.crc_ok(m.data) for m in ms[2:])
    assert [TPDO3.counter(m.data) for m in ms[2:]] == [2, 2, 2]
    net, _i, now, _ = setup("corrupt:leg0.3@0s,what=bits,bits=2")
    assert not any(TPDO3.crc_ok(cycle(net, now, k)[0].data) for k in range(20))


def test_bus_off_drops_both_directions_and_reports_an_error_frame():
    net, _inj, now, _ = setup("bus_off:leg0@3ms")
    assert len(cycle(net, now, 0)) == 1
    got = cycle(net, now, 1)
    assert len(got) == 1 and got[0].is_error_frame and got[0].arbitration_id & CAN_ERR_BUSOFF
    cmd = can.Message(arbitration_id=RPDO3.frame_id, is_extended_id=False, dlc=4,
                      data=RPDO3.encode((1, 10.0), 0), timestamp=5e-3)
    net.firmware["leg0"].send(cmd)
    assert net.plant["leg0"].recv(0) is None


def test_drive_brake_rewrites_the_mode_with_a_valid_crc():
    net, _i, _now, _ = setup("drive_brake:leg0.3@0s")
    cmd = can.Message(arbitration_id=RPDO3.frame_id, is_extended_id=False, dlc=4,
                      data=RPDO3.encode((1, 10.0), 4), timestamp=5e-3)
    net.firmware["leg0"].send(cmd)
    got = net.plant["leg0"].recv(0)
    assert RPDO3.crc_ok(got.data) and RPDO3.counter(got.data) == 4
    assert RPDO3.decode_payload(got.data)[0] == pytest.approx([0, 10.0])


def test_a_continuous_babble_holds_lower_priority_frames_until_it_ends():
    net, inj, _now, _ = setup("babble:leg0@1ms+2ms,id=0x001")
    timelines = {"leg0": BusTimeline(1_000_000)}
    inj.install(Net(), timelines)
    tl = timelines["leg0"]
    m = can.Message(arbitration_id=0x080, is_extended_id=False, dlc=0, data=b"")
    assert tl.stamp_and_send(net.firmware["leg0"], [m], 1_500_000)[0] > 3 * MS
    m2 = can.Message(arbitration_id=0x080, is_extended_id=False, dlc=0, data=b"")
    t_free = tl.stamp_and_send(net.firmware["leg0"], [m2], 10 * MS)[0]
    assert t_free < 10 * MS + 100_000  # after the window the bus is free again


def test_fault_events_follow_the_declared_schema():
    net, _i, now, sink = setup("range:leg0.3.strut_force@3ms+6ms")
    for k in range(5):
        cycle(net, now, k)
    events = [m["event"] for _t, _s, m in sink.msgs]
    assert events[0] == "start" and "end" in events and "frame" in events
    for topic, _t, m in sink.msgs:
        assert topic == FAULTS_TOPIC
        jsonschema.validate(m, FAULT_SCHEMA)
    times = [t for _s, t, _m in sink.msgs]
    assert times == sorted(times)


def test_run_refuses_a_bad_fault_in_one_line(capsys, tmp_path):
    from tools.cli import main

    out = tmp_path / "x.mcap"
    assert main(["run", "leg-step", "--fault", "stuck:leg0.3@0.1s", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "targets BUS.NODE.SIGNAL" in err and err.count("\n") == 1
    assert not out.exists()  # nothing half-written


def test_a_run_logs_its_faults_and_is_deterministic(tmp_path):
    from tools.lockstep_runner import RunRequest, run_scenario
    from tools.logtools.series import load_series

    logs = []
    for name in ("a", "b"):
        req = RunRequest(scenario="leg-bezier", duration_s=0.1, out=tmp_path / f"{name}.mcap",
                         faults=("drop:leg0.3@0.03s+0.03s,p=0.5", "range:leg0.2.strut_force@0.05s"))
        logs.append(run_scenario(req).log_path)
    a, b = (load_series(p, [FAULTS_TOPIC, "/can/leg0"]) for p in logs)
    assert a.messages(FAULTS_TOPIC) == b.messages(FAULTS_TOPIC)
    assert a.messages("/can/leg0") == b.messages("/can/leg0")
    ev = [(m["event"], m["kind"]) for m in a.messages(FAULTS_TOPIC)]
    assert ev[:2] == [("start", "drop"), ("start", "range")] and ("end", "drop") in ev


class _PlantTime:
    """What the injector reads of a plant: its time."""

    t_ns = 0


def _flooded(ends: str):
    net = Net()
    inj = FaultInjector(parse_faults([f"babble:leg0@1ms+2ms,id=0x001,ends={ends}"], P, ["leg0"]),
                        P, 1)
    timelines = {"leg0": BusTimeline(1_000_000)}
    plant = _PlantTime()
    inj.install(net, timelines, plant)
    now = [0]
    inj.bind(lambda: now[0])
    return net, timelines["leg0"], plant, now


def _drain(bus) -> list[can.Message]:
    out = []
    while (m := bus.recv(0)) is not None:
        out.append(m)
    return out


def test_the_drives_read_a_flooded_bus_as_the_flood_leaves_it():
    net, tl, plant, now = _flooded("all")
    sync = can.Message(arbitration_id=0x080, is_extended_id=False, dlc=0, data=b"")
    (t_sync,) = tl.stamp_and_send(net.firmware["leg0"], [sync], 1_500_000)
    assert t_sync > 3 * MS  # the flood (load 1, to 3 ms) holds it back
    now[0] = 1_500_000  # the devices serviced at the SYNC's phase
    got = _drain(net.plant["leg0"])
    assert got and {m.arbitration_id for m in got} == {0x001}  # the flood, not the SYNC yet
    assert all(round(m.timestamp * 1e9) <= now[0] for m in got)
    plant.t_ns = t_sync  # the plant's substeps reach the SYNC's end on the wire
    rest = _drain(net.plant["leg0"])
    assert rest[-1].arbitration_id == 0x080 and round(rest[-1].timestamp * 1e9) == t_sync
    flood = [m for m in got + rest if m.arbitration_id == 0x001]
    stamps = [round(m.timestamp * 1e9) for m in got + rest]
    assert stamps == sorted(stamps) and min(stamps) > 1 * MS
    assert len(flood) == 2 * MS // round(flood[1].timestamp * 1e9 - flood[0].timestamp * 1e9)


def test_a_flood_seen_by_the_firmware_end_only_leaves_the_drives_their_frames_at_once():
    net, tl, _plant, now = _flooded("fw")
    sync = can.Message(arbitration_id=0x080, is_extended_id=False, dlc=0, data=b"")
    tl.stamp_and_send(net.firmware["leg0"], [sync], 1_500_000)
    now[0] = 1_500_000
    assert [m.arbitration_id for m in _drain(net.plant["leg0"])] == [0x080]


def test_after_a_flood_its_backlog_still_holds_frames_then_the_bus_is_plain_again():
    net, tl, plant, now = _flooded("all")
    fw = net.firmware["leg0"]
    syncs = [can.Message(arbitration_id=0x080, is_extended_id=False, dlc=8, data=bytes(8))
             for _ in range(40)]
    for k, m in enumerate(syncs[:30]):  # 30 frames ready during the flood: a backlog after it
        tl.stamp_and_send(fw, [m], 1 * MS + k * 60_000)
    late = tl.stamp_and_send(fw, [syncs[30]], 3 * MS + 10_000)[0]  # ready after, behind them
    free = tl.stamp_and_send(fw, [syncs[31]], 20 * MS)[0]  # the bus idle again
    assert late > 5 * MS  # 30 frames of ~0.13 ms each after the window
    now[0] = plant.t_ns = 4 * MS
    seen = [round(m.timestamp * 1e9) for m in _drain(net.plant["leg0"])
            if m.arbitration_id == 0x080]
    assert seen and late not in seen and max(seen) <= now[0]  # the backlog frame waits
    now[0] = plant.t_ns = late
    seen = [round(m.timestamp * 1e9) for m in _drain(net.plant["leg0"])
            if m.arbitration_id == 0x080]
    # once the backlog is through, a frame is read at once, as without faults (before its end)
    assert late in seen and free in seen and free > now[0]


def test_drives_on_a_flooded_bus_never_apply_a_command_the_flood_held_as_if_on_time(tmp_path):
    # the rig under a 30 ms flood: its drives stop hearing SYNC and commands, brake on their own
    # silence watchdog, and stay braked; seen from the firmware's end only, the backlog's stale
    # FORCE commands reached them before the bus had delivered them and drove the struts again
    from tools.lockstep_runner import RunRequest, run_scenario
    from tools.logtools.series import load_series
    from tools.truth import TRUTH_TOPIC

    refs = {}
    for ends in ("all", "fw"):
        res = run_scenario(RunRequest(
            scenario="leg-bezier", duration_s=0.6, out=tmp_path / f"{ends}.mcap",
            faults=(f"babble:leg0@0.5s+30ms,id=0x001,ends={ends}",)))
        s = load_series(res.log_path, [TRUTH_TOPIC])
        t = s.field(TRUTH_TOPIC, "t_ns") / 1e9  # plant time
        modes = s.field(TRUTH_TOPIC, "legs.*.drive_modes")[:, 0]
        braked = np.flatnonzero((t > 0.5) & (modes.max(axis=1) == 0))
        refs[ends] = modes[braked[0]:].max()  # any strut in FORCE after the first full brake
    assert refs["all"] == 0 and refs["fw"] == 1
