"""hal/tx.py: SYNC and force commands on the wire, decoded by cantools."""

import itertools
import math

import cantools
import pytest

from hal.bus import open_sim_pair, timestamp_ns
from hal.codec import load_protocol
from hal.errors import ProtocolError
from hal.spec import DEFAULT_DBC
from hal.timeline import BusTimeline
from hal.tx import Actuator, SyncSender

PROTO = load_protocol()
DB = cantools.database.load_file(DEFAULT_DBC)


@pytest.fixture
def buses(request):
    fw, dev = open_sim_pair(f"tx-{request.node.name}", "leg0")
    yield fw, dev
    fw.shutdown()
    dev.shutdown()


def _drain(bus):
    out = []
    while (m := bus.recv(timeout=0)) is not None:
        out.append(m)
    return out


def test_sync_then_commands_in_arbitration_order_with_counters(buses):
    fw, dev = buses
    tl = BusTimeline(1_000_000)
    SyncSender(PROTO).send(fw, 0, tl)
    act = Actuator(PROTO)
    q = PROTO.message("CYL1_RPDO").spec.signal("force_cmd").scale
    forces = [10.0, -20.0, 30.0 + q, -700.0, 0.0, 700.0 - q]  # on the DBC's quantum grid
    act.write(fw, forces, 1, 1_000_000, tl)
    act.write(fw, forces, 0, 4_000_000, tl)
    frames = _drain(dev)
    assert [m.arbitration_id for m in frames] == [0x080] + list(range(0x201, 0x207)) * 2
    assert frames[0].dlc == 0 and timestamp_ns(frames[0]) == 52_000
    for k, m in enumerate(frames[1:]):
        d = DB.decode_message(m.arbitration_id, m.data, decode_choices=False)
        assert d["force_cmd"] == pytest.approx(forces[k % 6], abs=1e-9)
        assert d["drive_mode"] == (1 if k < 6 else 0)
        assert d["e2e_counter"] == k // 6
        assert PROTO.by_id[m.arbitration_id].crc_ok(m.data)
    t = [timestamp_ns(m) for m in frames[1:7]]
    assert t[0] == 1_000_000 + 92_000 and all(b - a == 95_000 for a, b in itertools.pairwise(t))


def test_forces_are_saturated_and_nonfinite_means_brake(buses):
    fw, dev = buses
    act = Actuator(PROTO)
    top = PROTO.message("CYL1_RPDO").spec.signal("force_cmd").maximum
    act.write(fw, [2 * top, -2 * top, math.nan, math.inf, 1.0, 2.0], 1, 0)
    frames = _drain(dev)
    dec = [DB.decode_message(m.arbitration_id, m.data, decode_choices=False) for m in frames]
    # saturated to the plausible range (DBC [min|max]), not to the bit field
    assert [d["force_cmd"] for d in dec[:4]] == [top, -top, 0.0, 0.0]
    assert [d["drive_mode"] for d in dec] == [1, 1, 0, 0, 1, 1]
    assert act.saturated == 2 and act.nonfinite == 2


def test_bad_mode_or_shape_is_a_protocol_error(buses):
    fw, _ = buses
    act = Actuator(PROTO)
    with pytest.raises(ProtocolError, match="drive mode"):
        act.write(fw, [0.0] * 6, 2, 0)
    with pytest.raises(ProtocolError, match="expected 6 forces"):
        act.write(fw, [0.0] * 5, 1, 0)


@pytest.mark.parametrize("with_timeline", [True, False])
def test_a_bus_off_controller_refuses_frames_and_the_drivers_count_it(buses, with_timeline):
    import can

    fw, dev = buses
    tl = BusTimeline(1_000_000) if with_timeline else None
    sync, act = SyncSender(PROTO), Actuator(PROTO)
    fw.state = can.BusState.ERROR
    sync.send(fw, 0, tl)
    act.write(fw, [1.0] * 6, 1, 100_000, tl)  # never raises out of the driver
    assert sync.send_errors == 1 and act.send_errors == 6
    assert "bus-off" in act.last_send_error and "bus-off" in sync.last_send_error
    assert _drain(dev) == []
    if tl is not None:  # refused frames take no wire time
        assert tl.busy_until_ns == 0 and tl.frames == 0 and tl.send_errors == 7
    fw.state = can.BusState.ACTIVE
    act.write(fw, [1.0] * 6, 1, 200_000, tl)
    assert act.send_errors == 6 and len(_drain(dev)) == 6


class _Sink:
    """A bus that keeps what it is sent (payload bytes and identifier)."""

    def __init__(self):
        self.frames = []

    def send(self, msg):
        self.frames.append((msg.arbitration_id, bytes(msg.data)))


def test_the_compiled_write_equals_the_reference_on_random_and_edge_forces():
    import numpy as np

    rng = np.random.default_rng(11)
    fast, ref = Actuator(PROTO), Actuator(PROTO, compiled=False)
    lo, hi = fast.force_min_n, fast.force_max_n
    edge = [lo, hi, np.nextafter(hi, np.inf), np.nextafter(lo, -np.inf), -0.0, 0.0,
            math.nan, math.inf, -math.inf, 1e300, -1e300, 0.025, -0.075, 1e-12]
    sinks = _Sink(), _Sink()
    for k in range(600):
        forces = rng.uniform(1.3 * lo, 1.3 * hi, 6)
        if k % 3 == 0:
            picks = rng.integers(0, 6, rng.integers(1, 7))
            forces[picks] = rng.choice(edge, len(picks))
        mode = int(rng.integers(0, 2))
        for act, sink in zip((fast, ref), sinks, strict=True):
            act.write(sink, forces.copy(), mode, k * 3_000_000)
    assert sinks[0].frames == sinks[1].frames and len(sinks[0].frames) == 3600
    assert (fast.saturated, fast.nonfinite) == (ref.saturated, ref.nonfinite)
    assert fast.saturated > 100 and fast.nonfinite > 50  # the edges were exercised
    assert list(fast._batch.counters) == list(ref._batch.counters)
