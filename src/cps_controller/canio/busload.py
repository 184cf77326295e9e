"""Worst-case bus load of a CAN contract, with worst-case bit stuffing.

A classic data frame with an 11-bit ID and ``n`` data bytes has these fields:

    SOF 1, ID 11, RTR 1, IDE 1, r0 1, DLC 4, data 8n, CRC 15    -> g + 8n bits, g = 34
    CRC delimiter 1, ACK slot 1, ACK delimiter 1, EOF 7         -> 10 bits
    intermission (IFS) 3                                         -> 3 bits

Stuffing applies from SOF to the end of the CRC sequence (the g + 8n bits): after five equal
bits the transmitter inserts a complementary one. The worst case is one stuff bit for the first
five bits and one per four bits after that, because each stuff bit starts the next run of five
together with four more bits: floor((g + 8n - 1) / 4) stuff bits. So

    bits(n) = g + 8n + 13 + floor((g + 8n - 1) / 4)

which gives 135 bits for n = 8 (64 + 47 + 24). A 29-bit ID adds the SRR, IDE and 18 more ID bits:
g = 54 (160 bits for n = 8). Load of a message = bits / (period * bitrate).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

STUFFED_HEADER_BITS_STANDARD = 34  # SOF..DLC (19) + CRC (15)
STUFFED_HEADER_BITS_EXTENDED = 54  # + SRR, IDE, 18 ID bits
UNSTUFFED_TRAILER_BITS = 13  # CRC delimiter, ACK slot, ACK delimiter, EOF 7, IFS 3
WARN_LOAD = 0.50


def worst_case_frame_bits(data_bytes: int, *, extended_id: bool = False) -> int:
    """Bits on the wire of a classic data frame (0..8 data bytes), worst-case stuffing, with IFS."""
    if not 0 <= data_bytes <= 8:
        raise ValueError(f"classic CAN carries 0..8 data bytes, not {data_bytes}")
    header = STUFFED_HEADER_BITS_EXTENDED if extended_id else STUFFED_HEADER_BITS_STANDARD
    stuffed = header + 8 * data_bytes
    return stuffed + UNSTUFFED_TRAILER_BITS + (stuffed - 1) // 4


@dataclass(frozen=True, slots=True)
class MessageLoad:
    """One message's share of the bus; ``load`` is a fraction (0.09 = 9 %), None if aperiodic."""

    name: str
    frame_id: int
    frame_bits: int
    period_s: float | None
    load: float | None


@dataclass(frozen=True, slots=True)
class BusLoad:
    """Per-message loads and their total (fraction of the bitrate)."""

    bitrate: int
    messages: tuple[MessageLoad, ...]
    total: float

    @property
    def over_limit(self) -> bool:
        """True above :data:`WARN_LOAD` (50 %)."""
        return self.total > WARN_LOAD

    def table(self) -> str:
        """A plain-text table: one line per message, then the total."""
        lines = [
            f"bus load at {self.bitrate} bit/s (worst-case stuffing, 3-bit IFS)",
            f"{'message':<28} {'id':>6} {'bits':>5} {'period ms':>10} {'load %':>7}",
        ]
        for item in self.messages:
            period = "event" if item.period_s is None else f"{item.period_s * 1e3:.3f}"
            load = "-" if item.load is None else f"{item.load * 100:.2f}"
            lines.append(
                f"{item.name:<28} {f'0x{item.frame_id:X}':>6} {item.frame_bits:>5} "
                f"{period:>10} {load:>7}"
            )
        lines.append(f"{'total':<28} {'':>6} {'':>5} {'':>10} {self.total * 100:>7.2f}")
        if self.over_limit:
            lines.append(
                f"WARNING: {self.total * 100:.1f} % exceeds {WARN_LOAD * 100:.0f} % worst case; "
                f"use a faster bitrate or longer periods"
            )
        return "\n".join(lines)


def bus_load(messages: Iterable[Any], bitrate: int) -> BusLoad:
    """Worst-case load of cantools ``messages`` at their GenMsgCycleTime and ``bitrate`` bit/s.

    Messages without a cycle time (event-driven) and CAN FD messages are listed without a load.
    """
    if bitrate <= 0:
        raise ValueError(f"bitrate must be positive, not {bitrate}")
    loads = []
    for message in messages:
        classic = not getattr(message, "is_fd", False) and int(message.length) <= 8
        bits = (
            worst_case_frame_bits(int(message.length), extended_id=bool(message.is_extended_frame))
            if classic
            else 0
        )
        period = float(message.cycle_time) / 1000.0 if message.cycle_time else None
        load = None if period is None or not classic else bits / (period * bitrate)
        loads.append(MessageLoad(str(message.name), int(message.frame_id), bits, period, load))
    total = sum(item.load for item in loads if item.load is not None)
    return BusLoad(bitrate, tuple(loads), total)


def contract_bus_load(database: Any, bitrate: int) -> BusLoad:
    """Worst-case load of every message of a cantools database (the whole contract)."""
    return bus_load(database.messages, bitrate)
