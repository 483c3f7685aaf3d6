import random

import pytest
from crccheck.crc import Crc8SaeJ1850

from fmu_setm.can_bus.crc import crc8_sae_j1850, e2e_crc


def test_check_value():
    assert crc8_sae_j1850(b"123456789") == 0x4B
    assert Crc8SaeJ1850.calc(b"123456789") == 0x4B


def test_matches_crccheck_on_random_data():
    rng = random.Random(1850)
    for _ in range(2000):
        data = rng.randbytes(rng.randrange(0, 17))
        assert crc8_sae_j1850(data) == Crc8SaeJ1850.calc(data), data.hex()


def test_e2e_crc_is_crc_over_id_low_high_then_payload():
    rng = random.Random(2)
    for _ in range(500):
        data_id = rng.randrange(0, 0x800)
        payload = rng.randbytes(rng.randrange(0, 8))
        expected = Crc8SaeJ1850.calc(bytes([data_id & 0xFF, data_id >> 8]) + payload)
        assert e2e_crc(data_id, payload) == expected


def test_e2e_crc_depends_on_data_id():
    payload = bytes(range(7))
    # Ids that differ in either byte give different CRCs: a frame moved to another id fails.
    assert e2e_crc(0x101, payload) != e2e_crc(0x102, payload)
    assert e2e_crc(0x101, payload) != e2e_crc(0x201, payload)


def test_e2e_crc_rejects_ids_wider_than_16_bits():
    with pytest.raises(ValueError):
        e2e_crc(0x10000, b"")
