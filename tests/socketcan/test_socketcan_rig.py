"""The socketcan suite's own helpers, on any host: E2E CRC, candump -L parser, bit decoders."""

from __future__ import annotations

from .rig import (
    CHAMBER_ID,
    CURRENTS_ID,
    STATES,
    STATUS_ID,
    _id_prefix,
    candump_line,
    counter_breaks,
    crc8_sae_j1850,
    currents_of,
    database,
    e2e_crc,
    parse_candump_line,
    protect,
    state_of,
)


def test_the_crc_has_the_check_value_of_crc8_sae_j1850() -> None:
    """CRC-8/SAE-J1850 of ASCII "123456789" is 0x4B (DESIGN.md)."""
    assert crc8_sae_j1850(b"123456789") == 0x4B


def test_a_protected_payload_carries_its_crc_in_byte_0() -> None:
    """protect() puts the CRC over the ID and bytes 1..7 into byte 0; one bit flip breaks it."""
    payload = protect(CHAMBER_ID, bytes(range(8)))
    assert payload[1:] == bytes(range(1, 8)) and payload[0] == e2e_crc(CHAMBER_ID, payload)
    flipped = payload[:3] + bytes((payload[3] ^ 0x01,)) + payload[4:]
    assert e2e_crc(CHAMBER_ID, flipped) != flipped[0]


def test_candump_lines_of_every_kind_are_parsed() -> None:
    """Classic, 29-bit, remote and FD lines of candump -L, and junk as None."""
    classic = parse_candump_line("(1.500000) vcan0 100#0011223344556677")
    assert classic is not None and (classic.can_id, classic.data) == (0x100, bytes.fromhex(
        "0011223344556677")) and not (classic.extended or classic.remote or classic.fd)
    extended = parse_candump_line("(1.5) vcan0 00000100#00")
    assert extended is not None and extended.extended and extended.can_id == 0x100
    remote = parse_candump_line("(1.5) vcan0 100#R")
    assert remote is not None and remote.remote and remote.data == b""
    fd = parse_candump_line("(1.5) vcan0 100##10011")
    assert fd is not None and fd.fd and fd.data == b"\x00\x11"
    assert parse_candump_line("DROPCOUNT: dropped 1 CAN frame") is None
    assert parse_candump_line("(x) vcan0 100#00") is None


def test_a_skipped_alive_counter_is_a_break() -> None:
    """Counters 14, 15, 0 are continuous; 0 then 2 is a break."""
    lines = [f"(0.{i}) vcan0 100#00{c:02X}000000000000" for i, c in enumerate((14, 15, 0, 2))]
    frames = [f for f in map(parse_candump_line, lines) if f is not None]
    assert counter_breaks(frames, [0x100]) == ["100: 0 -> 2 at 0.3"]


def test_the_bit_decoders_agree_with_the_dbc() -> None:
    """state_of and currents_of read CPS_Status and CPS_ValveCurrents as cantools does."""
    db = database()
    status = db.encode_message(STATUS_ID, {"CRC": 0, "AliveCounter": 3, "State": 4,
                                           "FaultFlags": 0x2001, "LoadForce": -12.5,
                                           "Metering": 0.5, "Overruns": 7})
    frame = parse_candump_line(candump_line(STATUS_ID, bytes(status)))
    assert frame is not None and state_of(frame) == STATES[4] == "III"
    currents = db.encode_message(CURRENTS_ID, {"CRC": 0, "AliveCounter": 9, "CurrentPA": 1600,
                                               "CurrentAT": 0, "CurrentPB": 733,
                                               "CurrentBT": 2999})
    frame = parse_candump_line(candump_line(CURRENTS_ID, bytes(currents)))
    assert frame is not None and currents_of(frame) == (1600, 0, 733, 2999)


def test_the_id_prefix_of_a_line_is_what_first_filters_on() -> None:
    """_id_prefix gives "ID#" for 11- and 29-bit lines (FD and remote too), "" for junk."""
    assert _id_prefix("(1.5) vcan0 300#0011") == "300#"
    assert _id_prefix("(1.5) vcan0 1ABCDE00#00") == "1ABCDE00#"
    assert _id_prefix("(1.5) vcan0 100##10011") == "100#"
    assert _id_prefix("(1.5) vcan0 100#R") == "100#"
    assert _id_prefix("interface down") == ""
