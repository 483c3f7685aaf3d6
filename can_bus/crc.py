"""CRC-8 SAE J1850 and the end-to-end protection CRC of the frames.

The CRC itself is crccheck's CRC-8/SAE-J1850 (width 8, poly 0x1D, init 0xFF, xorout
0xFF, not reflected; crccheck comes with cantools). What stays here is what the frames
make of it: the data id mixed in ahead of the payload. cantools' AUTOSAR E2E helpers
(cantools.autosar.end_to_end) compute other CRCs: profile 2 is CRC-8/AUTOSAR (poly 0x2F)
over the payload after byte 0 plus a one-byte data id, written into byte 0, and profile
5 is a CRC-16; our frames carry a J1850 CRC over the 16-bit id and the payload in their
last byte (the committed DBC and every logged frame).
"""

from __future__ import annotations

from crccheck.crc import Crc8SaeJ1850


def crc8_sae_j1850(data: bytes) -> int:
    """CRC-8 SAE J1850 (poly 0x1D, init 0xFF, xorout 0xFF, not reflected)."""
    return Crc8SaeJ1850.calc(data)


def e2e_crc(data_id: int, payload_without_crc: bytes) -> int:
    """CRC over the data id (low byte, then high byte) followed by the payload.

    Mixing the data id in, as AUTOSAR E2E profiles 1 and 2 do, makes a frame that is
    valid for one id fail the check when it turns up under another id (a masquerading
    or misrouted frame), although the id itself is not sent in the payload.
    """
    if not 0 <= data_id <= 0xFFFF:
        raise ValueError(f"data id must fit 16 bits, got {data_id:#x}")
    return Crc8SaeJ1850.calc(bytes((data_id & 0xFF, data_id >> 8)) + bytes(payload_without_crc))
