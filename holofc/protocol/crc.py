"""CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final xor).

Check value: crc16(b"123456789") == 0x29B1. This is what avr-libc's
``_crc_xmodem_update`` computes when started at 0xFFFF, so the AVR boards and
this module agree without a table on the AVR side.

``crc16`` is the one the codec calls: CPython's ``binascii.crc_hqx`` computes
exactly this CRC (table-driven, in C), far cheaper than a pure-Python table loop
(its cost in the codec's: tools/bench_codec.py). ``crc16_table`` is the same algorithm
written out table-driven in Python, as the C codec writes it; the tests check
that the two agree.
"""

from __future__ import annotations

from binascii import crc_hqx

POLY = 0x1021
INIT = 0xFFFF
CHECK = 0x29B1  # crc16(b"123456789")


def _make_table() -> tuple[int, ...]:
    """256-entry table: CRC of each byte value shifted into the top of the register."""
    table = []
    for byte in range(256):
        reg = byte << 8
        for _ in range(8):
            reg = ((reg << 1) ^ POLY) if reg & 0x8000 else (reg << 1)
        table.append(reg & 0xFFFF)
    return tuple(table)


TABLE: tuple[int, ...] = _make_table()


def crc16(data: bytes | bytearray | memoryview, init: int = INIT) -> int:
    """CRC-16/CCITT-FALSE of ``data``; pass a previous result as ``init`` to continue."""
    return crc_hqx(data, init)


def crc16_table(data: bytes | bytearray | memoryview, init: int = INIT) -> int:
    """Reference table-driven implementation (same result as ``crc16``, slower)."""
    reg = init
    table = TABLE
    for byte in bytes(data):
        reg = ((reg << 8) & 0xFFFF) ^ table[(reg >> 8) ^ byte]
    return reg


__all__ = ["CHECK", "INIT", "POLY", "TABLE", "crc16", "crc16_table"]
