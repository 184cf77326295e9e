"""CRC-8/SAE-J1850 and the alive counter of the E2E protection."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from cps_controller.canio import e2e


def _bitwise_crc8(data: bytes) -> int:
    # Reference: the textbook bit-at-a-time CRC, independent of the tables.
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def test_crc_of_the_catalogue_check_string_is_0x4b() -> None:
    """The CRC of ASCII "123456789" is the catalogue check value 0x4B."""
    assert e2e.crc8_sae_j1850(b"123456789") == 0x4B == e2e.CRC8_CHECK


@given(st.binary(max_size=64))
def test_table_crc_equals_bitwise_crc(data: bytes) -> None:
    """The table-driven CRC equals the bit-at-a-time definition for any byte string."""
    assert e2e.crc8_sae_j1850(data) == _bitwise_crc8(data)


@given(st.integers(0, 0x7FF), st.binary(min_size=8, max_size=8))
def test_frame_crc_covers_id_low_high_then_bytes_1_to_7(
    arbitration_id: int, payload: bytes
) -> None:
    """The E2E CRC is the CRC of ID low byte, ID high byte and payload bytes 1..7."""
    expected = _bitwise_crc8(bytes([arbitration_id & 0xFF, arbitration_id >> 8]) + payload[1:8])
    assert e2e.e2e_crc(arbitration_id, payload) == expected


@given(st.integers(0, 0x7FF), st.binary(min_size=8, max_size=8))
def test_word_crc_equals_byte_crc(arbitration_id: int, payload: bytes) -> None:
    """The two-bytes-per-lookup word path gives the same CRC as the byte path."""
    word = int.from_bytes(payload, "little")
    state = e2e.id_crc_state(arbitration_id)
    assert e2e.e2e_crc_of_word(state, word) == e2e.e2e_crc(arbitration_id, payload)


@given(st.integers(0, 0x7FF), st.binary(min_size=8, max_size=8), st.integers(0, 15))
def test_protect_sets_counter_nibble_and_a_valid_crc(
    arbitration_id: int, payload: bytes, counter: int
) -> None:
    """protect() writes the counter into bits 8..11, keeps bits 12..63, and a matching CRC."""
    data = e2e.protect(arbitration_id, payload, counter)
    assert e2e.alive_counter(data) == counter
    assert data[1] >> 4 == payload[1] >> 4 and data[2:] == payload[2:]
    assert data[0] == e2e.e2e_crc(arbitration_id, data)


def test_counter_wraps_from_15_to_0() -> None:
    """The alive counter counts +1 mod 16; the step from 15 to 0 is one."""
    assert [e2e.next_counter(c) for c in (0, 14, 15)] == [1, 15, 0]
    assert e2e.counter_step(15, 0) == 1 and e2e.counter_step(3, 3) == 0
