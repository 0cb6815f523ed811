"""hal/e2e.py: the profile 1 CRC arithmetic and the alive-counter check."""

import pytest

from hal.e2e import (
    SEQ_INITIAL,
    SEQ_OK,
    SEQ_REPEATED,
    SEQ_SKIPPED,
    CounterCheck,
    crc8,
    data_id_seed,
    e2e_crc,
    next_counter,
)


def test_crc8_matches_the_catalogue_check_value():
    # CRC-8/GSM-A: poly 0x1D, init 0x00, no reflection, no final XOR
    assert crc8(b"123456789") == 0x37
    # SAE J1850 proper (init 0xFF, xorout 0xFF) from the same table, as AUTOSAR's Crc_CalculateCRC8
    assert crc8(b"123456789", 0xFF) ^ 0xFF == 0x4B


def test_e2e_crc_skips_the_crc_byte_and_starts_from_the_data_id():
    data = bytes([0xAA, 0x01, 0x02, 0x03])
    seed = data_id_seed(0x1234)
    assert seed == crc8(bytes([0x34, 0x12]))
    assert e2e_crc(data, seed, 0) == crc8(bytes([0x34, 0x12, 0x01, 0x02, 0x03]))
    assert e2e_crc(data, seed, 2) == crc8(bytes([0x34, 0x12, 0xAA, 0x01, 0x03]))


def test_counter_wraps_at_14():
    assert [next_counter(c) for c in (0, 13, 14)] == [1, 14, 0]


def test_counter_check_classifies_and_resynchronises():
    c = CounterCheck(max_delta=1)
    assert c.check(5) == SEQ_INITIAL
    assert c.check(6) == SEQ_OK
    assert c.check(6) == SEQ_REPEATED
    assert c.check(8) == SEQ_SKIPPED
    assert c.check(9) == SEQ_OK  # reference moved to 8: one loss costs one frame
    assert c.check(14) == SEQ_SKIPPED
    assert c.check(0) == SEQ_OK  # 14 -> 0 is one step
    c.reset()
    assert c.check(11) == SEQ_INITIAL


def test_counter_check_tolerates_configured_losses():
    c = CounterCheck(max_delta=2)
    c.check(0)
    assert c.check(2) == SEQ_OK
    assert c.check(5) == SEQ_SKIPPED
    with pytest.raises(ValueError):
        CounterCheck(max_delta=0)


@pytest.mark.parametrize("dlc", [1, 2, 3, 4, 5, 8])
def test_the_table_crc_equals_the_byte_loop_for_every_layout(dlc):
    import random

    from hal.e2e import crc_chunks, crc_seed_term

    rng = random.Random(dlc)
    for crc_byte in range(dlc):
        chunks = crc_chunks(dlc, crc_byte)
        for _ in range(300):
            seed = rng.randrange(256)
            data = bytes(rng.randrange(256) for _ in range(dlc))
            v = int.from_bytes(data, "little")
            crc = crc_seed_term(seed, dlc)
            for first, n, table in chunks:
                crc ^= table[(v >> 8 * first) & ((1 << 8 * n) - 1)]
            assert crc == e2e_crc(data, seed, crc_byte), (crc_byte, data.hex())
