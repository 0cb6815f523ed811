"""hal/busload.py: load from the DBC timing, checked against a hand calculation."""

import pytest

from hal.busload import all_bus_loads, bus_load
from hal.codec import load_protocol

PROTO = load_protocol()


def test_leg_bus_at_the_hardware_profile_matches_the_hand_calculation():
    b = bus_load(PROTO, "leg", "leg0", 0.003, 1_000_000)
    # per 3 ms: SYNC 55 + 6 TPDO x 135 + 6 RPDO x 95 bits; 6 heartbeats x 65 bits per 100 ms
    per_s = (55 + 6 * 135 + 6 * 95) / 0.003 + 6 * 65 / 0.1
    assert b.bits_per_s == pytest.approx(per_s)
    assert b.load_pct == pytest.approx(100 * per_s / 1e6)
    assert b.load_pct <= 60.0 and b.status == "ok"
    assert {f.name for f in b.frames} >= {"SYNC", "CYL1_TPDO", "CYL6_RPDO", "CYL3_HB"}
    assert not any("EMCY" in f.name for f in b.frames)  # event frames: not cyclic


def test_paper_profile_overloads_the_leg_buses_but_not_the_body_bus():
    loads = {b.bus: b for b in all_bus_loads(PROTO, 0.0005, 1_000_000)}
    assert set(loads) == {"leg0", "leg1", "leg2", "leg3", "body"}
    assert loads["leg2"].load_pct > 100.0 and loads["leg2"].status == "cannot be carried"
    assert loads["body"].load_pct < 60.0
    body_per_s = 55 / 0.0005 + 2 * 135 / 0.001 + 65 / 0.1
    assert loads["body"].bits_per_s == pytest.approx(body_per_s)
