"""Frame identities: standard (11-bit) and extended (29-bit) IDs, and J1939 PGN matching.

Every message of the contract has one integer *key*: its 11-bit ID for a standard frame, its
29-bit ID with :data:`EXTENDED_FLAG` set for an extended one (so 0x100 and 0x00000100 never
meet). A received frame maps to a key through :meth:`FrameMatcher.key_of`; a J1939 message
matches by its PGN whatever the frame's priority bits (26..28), from any source address
(bits 0..7) or from the one configured for that message. Address claiming and the transport
protocol (multi-packet messages) are not implemented (docs/can-mapping.md says what they
would need). Pure, stdlib only; :meth:`FrameMatcher.key_of` is real-time safe.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

#: Set in the key of an extended frame: above every 29-bit ID.
EXTENDED_FLAG: Final = 1 << 29
ID_MASK_29: Final = (1 << 29) - 1
#: The J1939 ID without priority (bits 26..28) and source address (bits 0..7): data page,
#: PDU format and PDU specific (the PGN, with a PDU1 message's destination address).
J1939_PGN_BITS: Final = 0x03FFFF00
J1939_SA_MASK: Final = 0xFF


def frame_key(arbitration_id: int, is_extended: bool) -> int:
    """The key of a frame with this ID: the ID, or the ID with :data:`EXTENDED_FLAG`."""
    return (arbitration_id | EXTENDED_FLAG) if is_extended else arbitration_id


def describe_key(key: int) -> str:
    """A key as a user reads it: ``0x100`` or ``0x18FDD621 (29-bit)``."""
    if key & EXTENDED_FLAG:
        return f"0x{key & ID_MASK_29:08X} (29-bit)"
    return f"0x{key:03X}"


def j1939_pgn(arbitration_id: int) -> int:
    """The PGN of a 29-bit J1939 ID (PDU1: destination address bits zero)."""
    pgn = (arbitration_id >> 8) & 0x3FFFF
    if (pgn >> 8) & 0xFF < 240:  # PDU1: PS is a destination address, not part of the PGN
        pgn &= 0x3FF00
    return pgn


@dataclass(frozen=True, slots=True)
class J1939Match:
    """One J1939 message of the contract: its key, PGN bits and the accepted source address."""

    key: int
    pgn_bits: int
    source_address: int | None  # None: any


class FrameMatcher:
    """Maps received frames to contract keys: exact keys first, then J1939 PGN matches."""

    def __init__(self, keys: set[int], j1939: list[J1939Match]) -> None:
        self._keys = frozenset(keys)
        self._j1939: dict[int, tuple[J1939Match, ...]] = {}
        for match in j1939:
            self._j1939[match.pgn_bits] = (*self._j1939.get(match.pgn_bits, ()), match)
        self.has_extended = any(k & EXTENDED_FLAG for k in keys) or bool(j1939)

    def j1939_filters(self) -> list[dict[str, int | bool]]:
        """Kernel receive filters (python-can ``can_filters``) for the J1939 messages: their
        PGN bits under the PGN mask, any priority, and the source address where configured."""
        filters: list[dict[str, int | bool]] = []
        for matches in self._j1939.values():
            for match in matches:
                sa = match.source_address
                filters.append({
                    "can_id": match.pgn_bits | (0 if sa is None else sa),
                    "can_mask": J1939_PGN_BITS | (0 if sa is None else J1939_SA_MASK),
                    "extended": True,
                })
        return filters

    def key_of(self, arbitration_id: int, is_extended: bool) -> int | None:
        """The contract key of a received frame, or None when no message of the contract
        matches. A J1939 frame from another source address than configured is None."""
        if not is_extended:
            return arbitration_id if arbitration_id in self._keys else None
        matches = self._j1939.get(arbitration_id & J1939_PGN_BITS)
        if matches is not None:
            source = arbitration_id & J1939_SA_MASK
            for match in matches:
                if match.source_address is None or match.source_address == source:
                    return match.key
            return None
        key = arbitration_id | EXTENDED_FLAG
        return key if key in self._keys else None
