"""Checksums and CRCs the devices use.  Each takes bytes, returns an int."""
from __future__ import annotations

import binascii
from functools import reduce
from operator import xor


def xor8(data: bytes) -> int:
    """NMEA 0183 checksum: XOR of every byte between '$' and '*' (NMEA 0183 v4.10 §5.3.1)."""
    return reduce(xor, data, 0)


def sum8(data: bytes) -> int:
    """Byte sum modulo 256."""
    return sum(data) & 0xFF


def sum16(data: bytes) -> int:
    """Byte sum modulo 65536 (additive checksum of many IMU frames)."""
    return sum(data) & 0xFFFF


def _crc16_table(poly: int) -> list[int]:
    t = []
    for i in range(256):
        c = i << 8
        for _ in range(8):
            c = ((c << 1) ^ poly) if c & 0x8000 else (c << 1)
        t.append(c & 0xFFFF)
    return t


_T1021 = _crc16_table(0x1021)


def crc16_ccitt(data: bytes, init: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection, no xorout.
    Check value of b"123456789" is 0x29B1 (Williams, "A painless guide to CRC")."""
    return binascii.crc_hqx(data, init)     # the same CRC (poly 0x1021, MSB first), in C


def _crc16_ccitt_table(data: bytes, init: int = 0xFFFF) -> int:
    """The table-driven reference of crc16_ccitt (tests compare the two)."""
    c = init
    t = _T1021
    for b in data:
        c = ((c << 8) & 0xFFFF) ^ t[((c >> 8) ^ b) & 0xFF]
    return c


def crc16_xmodem(data: bytes) -> int:
    """CRC-16/XMODEM: as CCITT-FALSE with init 0x0000.  Check value 0x31C3."""
    return crc16_ccitt(data, 0x0000)


# name -> (function, width in bytes)
ALGORITHMS = {
    "xor8": (xor8, 1),
    "nmea": (xor8, 1),
    "sum8": (sum8, 1),
    "sum16": (sum16, 2),
    "crc16_ccitt": (crc16_ccitt, 2),
    "crc16_xmodem": (crc16_xmodem, 2),
}
