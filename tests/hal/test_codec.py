"""hal/codec.py and hal/spec.py: every message packs and unpacks bit for bit like cantools."""

import cantools
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hal.codec import load_protocol
from hal.e2e import crc8, e2e_crc
from hal.errors import ProtocolError
from hal.spec import DEFAULT_DBC

PROTO = load_protocol()
DB = cantools.database.load_file(DEFAULT_DBC)
NAMES = sorted(PROTO.messages)


def _raw_strategy(codec):
    return st.tuples(*(st.integers(s.field_min, s.field_max) for s in codec.spec.signals))


def _phys_strategy(codec, names):
    out = []
    for n in names:
        s = codec.spec.signal(n)
        # integer multiples of the quantum inside the DBC range: exactly representable round trip
        out.append(st.integers(s.raw_min, s.raw_max).map(lambda r, s=s: r * s.scale + s.offset))
    return st.tuples(*out)


@pytest.mark.parametrize("name", NAMES)
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_raw_pack_and_decode_equal_cantools(name, data):
    codec = PROTO.message(name)
    raws = data.draw(_raw_strategy(codec))
    ours = codec.pack_raw(raws)
    theirs = DB.encode_message(
        name, dict(zip(codec.names, raws, strict=True)), scaling=False, strict=False
    )
    assert ours == theirs
    assert codec.decode_raw(ours) == list(raws)
    dec = DB.decode_message(name, ours, decode_choices=False, scaling=True)
    assert codec.decode(ours) == [dec[n] for n in codec.names]
    # the generated hot-path decoder agrees too, and flags exactly the implausible signals
    values, bad = codec.decode_payload(ours)
    assert values == [dec[n] for n in codec.payload_names]
    for i, n in enumerate(codec.payload_names):
        s = codec.spec.signal(n)
        assert bool(bad >> i & 1) == (not s.minimum - 1e-9 <= dec[n] <= s.maximum + 1e-9)


@pytest.mark.parametrize("name", NAMES)
@settings(max_examples=60, deadline=None)
@given(data=st.data())
def test_physical_pack_equals_cantools(name, data):
    codec = PROTO.message(name)
    values = data.draw(_phys_strategy(codec, codec.names))
    ours = codec.pack(values)
    assert ours == DB.encode_message(name, dict(zip(codec.names, values, strict=True)))


@pytest.mark.parametrize("name", [n for n in NAMES if PROTO.message(n).e2e])
@settings(max_examples=60, deadline=None)
@given(data=st.data(), counter=st.integers(0, 14))
def test_e2e_encode_places_counter_and_profile1_crc(name, data, counter):
    codec = PROTO.message(name)
    payload = data.draw(_phys_strategy(codec, codec.payload_names))
    frame = codec.encode(payload, counter)
    dec = DB.decode_message(name, frame, decode_choices=False)
    assert frame == DB.encode_message(name, dec)  # the generated encoder lays out like cantools
    assert dec["e2e_counter"] == counter
    assert [dec[n] for n in codec.payload_names] == list(payload)
    # the CRC recomputed independently: data ID low, high, then every byte but the CRC byte
    did = codec.spec.data_id
    body = bytes(b for i, b in enumerate(frame) if i != codec.crc_byte)
    assert dec["e2e_crc"] == crc8(bytes((did & 0xFF, did >> 8)) + body)
    assert codec.crc_ok(frame)
    values, bad = codec.decode_payload(frame)
    assert bad == 0 and values == list(payload)


def test_every_single_bit_flip_breaks_the_crc():
    codec = PROTO.message("CYL3_TPDO")
    frame = codec.encode((1.0123, -0.25, 512.35), 7)
    for bit in range(64):
        bad = bytearray(frame)
        bad[bit // 8] ^= 1 << (bit % 8)
        assert not codec.crc_ok(bytes(bad)), bit


def test_data_id_separates_messages_with_the_same_payload():
    a, b = PROTO.message("CYL1_TPDO"), PROTO.message("CYL2_TPDO")
    frame = a.encode((1.0, 0.0, 0.0), 0)
    assert a.crc_ok(frame) and not b.crc_ok(frame)


def test_out_of_range_values_are_flagged_per_signal():
    c = PROTO.message("CYL1_TPDO")
    # 2.05 m is representable in 21 bits but beyond the plausible 2.0 m; force saturates the field
    force = c.spec.signal("strut_force")
    frame = c.encode((2.05, 0.0, 2 * force.maximum), 0)
    values, bad = c.decode_payload(frame)
    assert bad == 0b101
    # saturated at the bit field (raw 2^15 - 1), not wrapped
    assert values[2] == pytest.approx((2 ** (force.length - 1) - 1) * force.scale)
    _, bad = c.decode_payload(c.encode((1.0, 0.0, force.maximum), 0))
    assert bad == 0


def test_generated_encoder_saturates_like_the_reference_packer():
    c = PROTO.message("IMU_ACCEL")
    for v in ((100.0, -100.0, 0.0005), (-65.6, 65.535, -0.0005), (0.0, 1e9, -1e9)):
        ref = c.pack((0, 4, *v))
        assert c.encode(v, 4)[1:] == ref[1:]


def test_frame_ids_follow_canopen_and_specs_are_frozen():
    assert PROTO.sync.frame_id == 0x080
    for n in PROTO.cylinders:
        assert PROTO.node_message(n, "TPDO").frame_id == 0x180 + n.node_id
        assert PROTO.node_message(n, "RPDO").frame_id == 0x200 + n.node_id
        assert PROTO.node_message(n, "HB").frame_id == 0x700 + n.node_id
        assert PROTO.node_message(n, "EMCY").frame_id == 0x080 + n.node_id
    assert PROTO.by_id[0x190].name == "IMU_GYRO"
    with pytest.raises(AttributeError):
        PROTO.sync.spec.dlc = 3  # type: ignore[misc]
    assert load_protocol() is PROTO  # parsed once


def test_bad_dbc_is_one_protocol_error(tmp_path):
    p = tmp_path / "bad.dbc"
    text = DEFAULT_DBC.read_text()
    p.write_text(
        text.replace("e2e_counter : 8|4@1+ (1,0) [0|14]", "e2e_counter : 8|4@1+ (1,0) [0|15]", 1)
    )
    with pytest.raises(ProtocolError, match=r"CYL1_TPDO.*0\.\.14"):
        load_protocol(p)
    p.write_text(text.replace('BA_ "WlBus" BO_ 385 "leg";', 'BA_ "WlBus" BO_ 385 "lag";'))
    with pytest.raises(ProtocolError, match="WlBus"):
        load_protocol(p)
    with pytest.raises(ProtocolError, match="cannot read"):
        load_protocol(tmp_path / "missing.dbc")
    p.write_text("BO_ this is not a dbc")
    with pytest.raises(ProtocolError):
        load_protocol(p)


def test_encode_dict_refuses_unknown_signals():
    c = PROTO.message("CYL1_RPDO")
    assert c.encode_dict({"drive_mode": 1, "force_cmd": 10.0}, 3) == c.encode((1, 10.0), 3)
    with pytest.raises(ProtocolError, match="unknown"):
        c.encode_dict({"drive_mode": 1, "force_cmd": 10.0, "forse": 1.0})


@pytest.mark.parametrize("name", [n for n in NAMES if PROTO.message(n).e2e])
@settings(max_examples=40, deadline=None)
@given(data=st.data(), counter=st.integers(0, 15))
def test_unpack_is_crc_counter_and_decode_in_one_call(name, data, counter):
    codec = PROTO.message(name)
    raws = data.draw(_raw_strategy(codec))
    raws = [counter if n == "e2e_counter" else r for n, r in zip(codec.names, raws, strict=True)]
    frame = bytearray(codec.pack_raw(raws))
    # the reference CRC in place: unpack must agree with the loop-based pieces
    frame[codec.crc_byte] = e2e_crc(frame, codec.seed, codec.crc_byte)
    got = codec.unpack(bytes(frame))
    assert got is not None and codec.crc_ok(frame)
    assert got[0] == codec.counter(frame) == counter
    assert (got[1], got[2]) == codec.decode_payload(frame)
    # any single flipped bit anywhere is a CRC failure
    bit = data.draw(st.integers(0, 8 * codec.dlc - 1))
    frame[bit // 8] ^= 1 << (bit % 8)
    assert codec.unpack(bytes(frame)) is None and not codec.crc_ok(frame)
