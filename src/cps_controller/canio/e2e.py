"""End-to-end protection of a CAN frame: CRC-8/SAE-J1850 and the 4-bit alive counter.

The contract (docs/architecture.md): byte 0 of every 8-byte frame is a CRC-8/SAE-J1850
(poly 0x1D, init 0xFF, xorout 0xFF, not reflected; check value of ``b"123456789"`` is 0x4B)
computed over the 11-bit CAN ID as two bytes (low byte first) followed by payload bytes 1..7.
Bits 8..11 (the low nibble of byte 1) are an alive counter that grows by one, mod 16, with
every transmission.

Two ways in: byte-oriented functions for tools and tests (:func:`crc8_sae_j1850`,
:func:`e2e_crc`), and a word-oriented path for the hot loop (:func:`id_crc_state` once at
start-up, then :func:`e2e_crc_of_word` per frame), which reads the payload as one little-endian
integer and eats two bytes per table lookup. Pure functions, stdlib only, real-time safe.
"""

from __future__ import annotations

from collections.abc import Iterable

CRC8_POLY = 0x1D
CRC8_INIT = 0xFF
CRC8_XOROUT = 0xFF
CRC8_CHECK = 0x4B  # CRC of b"123456789", the catalogue check value

COUNTER_MODULO = 16
COUNTER_SHIFT = 8  # bit position of the alive counter in the payload (low nibble of byte 1)
COUNTER_MASK = 0xF
E2E_FRAME_LENGTH = 8  # the CRC covers bytes 1..7, so protected frames have exactly 8 bytes


def _build_table() -> bytes:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ CRC8_POLY) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return bytes(table)


# The tables are ``bytes``, one byte per entry: the pair table takes 64 KiB, where a tuple of
# ints would take 512 KiB of pointers. Between two cycles of the live loop the caches go cold;
# the smaller table is what still sits in L2 when the next frame is checked.
CRC8_TABLE: bytes = _build_table()


def _build_pair_table(table: bytes) -> bytes:
    # Index = first byte | second byte << 8 (the order the bytes have in a little-endian word),
    # value = register after both bytes. The register XORs into the first byte only, so a
    # caller computes PAIR[register ^ (word & 0xFFFF)].
    return bytes(table[table[index & 0xFF] ^ (index >> 8)] for index in range(1 << 16))


CRC8_PAIR_TABLE: bytes = _build_pair_table(CRC8_TABLE)


def crc8_update(register: int, data: Iterable[int]) -> int:
    """Feed bytes into a CRC-8/SAE-J1850 register (0..255, no final XOR applied)."""
    table = CRC8_TABLE
    for byte in data:
        register = table[register ^ byte]
    return register


def crc8_sae_j1850(data: bytes | bytearray | Iterable[int]) -> int:
    """CRC-8/SAE-J1850 of ``data`` (0..255); ``crc8_sae_j1850(b"123456789") == 0x4B``."""
    return crc8_update(CRC8_INIT, data) ^ CRC8_XOROUT


def id_crc_state(arbitration_id: int, extended: bool = False) -> int:
    """CRC register after the ID bytes, low byte first: two of an 11-bit ID (0..0x7FF), four
    of a 29-bit ID (``extended``; our layout over a 29-bit ID, docs/can-mapping.md)."""
    count = 4 if extended else 2
    return crc8_update(CRC8_INIT, arbitration_id.to_bytes(8, "little")[:count])


def j1939_checksum(id_sum: int, word: int, length: int) -> int:
    """The J1939-71 style 4-bit message checksum (as TSC1's): the sum of the payload bytes
    (checksum bits zero, counter in place) plus ``id_sum`` (the four ID bytes' sum), folded:
    ``((sum >> 4) + sum) & 0xF``. ``word`` is the payload as a little-endian integer."""
    total = id_sum + sum(word.to_bytes(length, "little"))
    return ((total >> 4) + total) & 0xF


def e2e_crc(arbitration_id: int, payload: bytes | bytearray) -> int:
    """E2E CRC of a frame: over the ID (2 bytes, low first) and ``payload[1:8]``.

    ``payload`` must have at least 8 bytes; byte 0 (where the CRC goes) is not covered.
    """
    return crc8_update(id_crc_state(arbitration_id), payload[1:E2E_FRAME_LENGTH]) ^ CRC8_XOROUT


def e2e_crc_of_word(id_state: int, word: int) -> int:
    """E2E CRC from the ID's register and the 8-byte payload as a little-endian integer.

    Same value as :func:`e2e_crc`; four table lookups instead of seven.
    """
    pair = CRC8_PAIR_TABLE
    register = pair[id_state ^ ((word >> 8) & 0xFFFF)]
    register = pair[register ^ ((word >> 24) & 0xFFFF)]
    register = pair[register ^ ((word >> 40) & 0xFFFF)]
    return CRC8_TABLE[register ^ ((word >> 56) & 0xFF)] ^ CRC8_XOROUT


def e2e_crc_of_payload(id_state: int, payload: bytes | bytearray) -> int:
    """E2E CRC from the ID's register and the bytes 1..7 of an 8-byte ``payload`` (byte 0,
    where the CRC goes, is not read); the same value as :func:`e2e_crc_of_word`.

    Byte by byte, for a payload already in a buffer (the live service's reused frame,
    ``FrameSender.reused_frame_of``): every value on the way is 0..255, an int CPython
    never allocates, where the word path allocates about nine ints per frame.
    """
    table = CRC8_TABLE
    register = table[id_state ^ payload[1]]
    register = table[register ^ payload[2]]
    register = table[register ^ payload[3]]
    register = table[register ^ payload[4]]
    register = table[register ^ payload[5]]
    register = table[register ^ payload[6]]
    return table[register ^ payload[7]] ^ CRC8_XOROUT


def alive_counter(payload: bytes | bytearray) -> int:
    """The alive counter of a payload (0..15): low nibble of byte 1."""
    return payload[1] & COUNTER_MASK


def next_counter(counter: int) -> int:
    """The counter of the next transmission: +1 mod 16."""
    return (counter + 1) % COUNTER_MODULO


def counter_step(previous: int, current: int) -> int:
    """How far the counter advanced from ``previous`` to ``current``, mod 16 (0 = repeated)."""
    return (current - previous) % COUNTER_MODULO


def protect(arbitration_id: int, payload: bytes | bytearray, counter: int) -> bytes:
    """Return ``payload`` (8 bytes) with ``counter`` in bits 8..11 and the CRC in byte 0."""
    data = bytearray(payload[:E2E_FRAME_LENGTH])
    data[1] = (data[1] & 0xF0) | (counter & COUNTER_MASK)
    data[0] = e2e_crc(arbitration_id, data)
    return bytes(data)
