"""Precompiled per-message codecs built once from a cantools message.

cantools stays the reference (and the DBC parser); these codecs turn each signal's start bit,
length, byte order, sign, scale and offset into a shift and a mask on the payload read as one
integer, so that the hot path does integer arithmetic only. Equality with cantools is proved by
a hypothesis test (``tests/test_canio_codec.py``).

Supported: classic frames, integer signals of either byte order, no multiplexing. Float
signals, multiplexed messages and CAN FD frames fail at build time with a ContractError.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from cps_controller.canio import e2e
from cps_controller.errors import ContractError


@dataclass(frozen=True, slots=True)
class SignalCodec:
    """One integer signal as a shift and mask on the payload integer.

    ``shift`` counts from the least significant bit of the payload read little-endian (Intel
    signals) or big-endian (Motorola signals). Physical = raw * scale + offset. ``raw_low`` and
    ``raw_high`` are the raw limits the DBC's min/max allow (intersected with what the bits can
    hold); ``low`` and ``high`` the matching physical values (low <= high even for scale < 0).
    """

    name: str
    unit: str
    start: int
    length: int
    little_endian: bool
    signed: bool
    scale: float
    offset: float
    shift: int
    mask: int
    sign_threshold: int  # raw >= this is negative (two's complement); 2**length if unsigned
    full_range: int  # 2**length
    raw_low: int
    raw_high: int
    low: float
    high: float
    raw_default: int  # DBC initial value, else the raw of 0 physical clamped into range

    def to_raw(self, value: float) -> int:
        """Physical value (DBC units) to raw, clamped into the signal's range; NaN -> default."""
        if value != value:
            return self.raw_default
        if value < self.low:
            value = self.low
        elif value > self.high:
            value = self.high
        raw = round((value - self.offset) / self.scale)
        # Float rounding at the edges must not step outside the raw limits.
        return min(max(raw, self.raw_low), self.raw_high)

    def to_physical(self, raw: int) -> float:
        """Raw (already sign-extended) to physical value in DBC units."""
        return raw * self.scale + self.offset


def _signal_shift(signal: Any, length_bytes: int) -> int:
    if signal.byte_order == "little_endian":
        return int(signal.start)
    # DBC Motorola start bit is the MSB, numbered byte * 8 + bit-in-byte (bit 7 = MSB of the
    # byte). In the payload read big-endian, counted from its MSB, that bit sits at
    # byte * 8 + (7 - bit); the signal's LSB is length - 1 further on.
    msb_from_top = (signal.start // 8) * 8 + (7 - signal.start % 8)
    return int(8 * length_bytes - msb_from_top - signal.length)


def build_signal(signal: Any, message_name: str, length_bytes: int) -> SignalCodec:
    """Precompile one cantools signal; ContractError if it is a float signal or does not fit."""
    where = f"{message_name}.{signal.name}"
    if signal.is_float:
        raise ContractError(f"signal {where}: float signals are not supported by the codec")
    if signal.scale == 0:
        raise ContractError(f"signal {where}: scale 0 cannot be inverted")
    length = int(signal.length)
    shift = _signal_shift(signal, length_bytes)
    if shift < 0 or shift + length > 8 * length_bytes:
        raise ContractError(
            f"signal {where}: start {signal.start}, length {length} does not fit "
            f"{length_bytes} bytes"
        )
    full = 1 << length
    if signal.is_signed:
        bits_low, bits_high, threshold = -(full >> 1), (full >> 1) - 1, full >> 1
    else:
        bits_low, bits_high, threshold = 0, full - 1, full
    scale = float(signal.scale)
    offset = float(signal.offset)
    raw_low, raw_high = bits_low, bits_high
    limits = [v for v in (signal.minimum, signal.maximum) if v is not None]
    if len(limits) == 2:
        # Raw bounds of the DBC's physical [min, max]; a tiny slack absorbs decimal scales.
        ends = sorted(((limits[0] - offset) / scale, (limits[1] - offset) / scale))
        raw_low = max(raw_low, math.ceil(ends[0] - 1e-9))
        raw_high = min(raw_high, math.floor(ends[1] + 1e-9))
        if raw_low > raw_high:
            raise ContractError(f"signal {where}: range [{limits[0]}, {limits[1]}] holds no value")
    phys = sorted((raw_low * scale + offset, raw_high * scale + offset))
    initial = signal.raw_initial
    if initial is not None and raw_low <= int(initial) <= raw_high:
        raw_default = int(initial)
    else:
        zero_clamped = min(max(0.0, phys[0]), phys[1])
        raw_default = min(max(round((zero_clamped - offset) / scale), raw_low), raw_high)
    return SignalCodec(
        name=str(signal.name),
        unit=str(signal.unit or ""),
        start=int(signal.start),
        length=length,
        little_endian=signal.byte_order == "little_endian",
        signed=bool(signal.is_signed),
        scale=scale,
        offset=offset,
        shift=shift,
        mask=full - 1,
        sign_threshold=threshold,
        full_range=full,
        raw_low=raw_low,
        raw_high=raw_high,
        low=phys[0],
        high=phys[1],
        raw_default=raw_default,
    )


def is_crc_signal(name: str) -> bool:
    """Whether a signal name marks the E2E CRC (``CRC``, ``Crc8``, ``E2E_CRC`` ...)."""
    return "crc" in name.lower()


def is_counter_signal(name: str) -> bool:
    """Whether a signal name marks the alive counter (``AliveCounter``, ``MsgCnt`` ...)."""
    lowered = name.lower()
    return "alive" in lowered or lowered.endswith(("counter", "cnt"))


@dataclass(frozen=True, slots=True)
class MessageCodec:
    """A DBC message precompiled: ID, length, period, E2E layout and every signal's codec.

    ``e2e`` is true when the message carries a CRC signal at bits 0..7 and an alive counter at
    bits 8..11 (little-endian), the contract's layout; such signals are filled by the codec.
    ``cycle_time_s`` is the GenMsgCycleTime (None when the DBC gives none).
    """

    name: str
    frame_id: int
    length: int
    is_extended_id: bool
    cycle_time_s: float | None
    senders: tuple[str, ...]
    signals: tuple[SignalCodec, ...]
    e2e: bool
    crc_signal: str | None
    counter_signal: str | None
    id_state: int  # CRC register after the ID bytes

    @property
    def data_signals(self) -> tuple[SignalCodec, ...]:
        """The signals a caller provides (all but CRC and counter)."""
        e2e_names = (self.crc_signal, self.counter_signal)
        return tuple(s for s in self.signals if s.name not in e2e_names)

    def signal(self, name: str) -> SignalCodec:
        """The codec of one signal; KeyError if the message has none of that name."""
        for codec in self.signals:
            if codec.name == name:
                return codec
        raise KeyError(name)

    def encode(self, values: Mapping[str, float], counter: int = 0) -> bytes:
        """Payload from physical values by signal name (missing -> default), counter and CRC.

        Values are clamped into range. Not the hot path (see FrameSender); used by tools/tests.
        """
        little = 0
        big = 0
        for sig in self.data_signals:
            value = values.get(sig.name)
            raw = sig.raw_default if value is None else sig.to_raw(float(value))
            bits = (raw & sig.mask) << sig.shift
            if sig.little_endian:
                little |= bits
            else:
                big |= bits
        word = little | int.from_bytes(big.to_bytes(self.length, "big"), "little")
        if self.e2e:
            word |= (counter & e2e.COUNTER_MASK) << e2e.COUNTER_SHIFT
            word |= e2e.e2e_crc_of_word(self.id_state, word)
        return word.to_bytes(self.length, "little")

    def decode(self, data: bytes | bytearray) -> dict[str, float]:
        """Every signal's physical value (E2E signals as raw numbers); no checks at all."""
        little = int.from_bytes(data, "little")
        big = int.from_bytes(data, "big")
        result: dict[str, float] = {}
        for sig in self.signals:
            raw = ((little if sig.little_endian else big) >> sig.shift) & sig.mask
            if raw >= sig.sign_threshold:
                raw -= sig.full_range
            result[sig.name] = sig.to_physical(raw)
        return result


def build_message(message: Any) -> MessageCodec:
    """Precompile a cantools message; ContractError naming the message if it is unsupported."""
    name = str(message.name)
    if getattr(message, "is_fd", False):
        raise ContractError(f"message {name}: CAN FD frames are not supported (classic only)")
    if getattr(message, "is_multiplexed", lambda: False)():
        raise ContractError(f"message {name}: multiplexed messages are not supported")
    length = int(message.length)
    signals = tuple(build_signal(s, name, length) for s in message.signals)
    crc = [s for s in signals if is_crc_signal(s.name)]
    counter = [s for s in signals if is_counter_signal(s.name)]
    if len(crc) > 1 or len(counter) > 1:
        raise ContractError(
            f"message {name}: more than one CRC or alive-counter signal "
            f"({[s.name for s in crc + counter]})"
        )
    protected = bool(crc or counter)
    if protected:
        if not (crc and counter):
            raise ContractError(
                f"message {name}: has {'a CRC' if crc else 'an alive counter'} signal but not "
                f"the other; E2E needs both (CRC at bits 0..7, counter at bits 8..11)"
            )
        crc_ok = crc[0].little_endian and crc[0].start == 0 and crc[0].length == 8
        counter_ok = counter[0].little_endian and counter[0].start == 8 and counter[0].length == 4
        if not (crc_ok and counter_ok) or length != e2e.E2E_FRAME_LENGTH:
            raise ContractError(
                f"message {name}: E2E layout must be {crc[0].name} at bits 0..7, "
                f"{counter[0].name} at bits 8..11 (Intel) in an 8-byte frame; found "
                f"{crc[0].name} {crc[0].start}|{crc[0].length}, {counter[0].name} "
                f"{counter[0].start}|{counter[0].length}, length {length}"
            )
        if message.is_extended_frame:
            raise ContractError(f"message {name}: E2E covers an 11-bit ID; this one is 29-bit")
    cycle_ms = message.cycle_time
    return MessageCodec(
        name=name,
        frame_id=int(message.frame_id),
        length=length,
        is_extended_id=bool(message.is_extended_frame),
        cycle_time_s=None if not cycle_ms else float(cycle_ms) / 1000.0,
        senders=tuple(str(s) for s in (message.senders or ())),
        signals=signals,
        e2e=protected,
        crc_signal=crc[0].name if crc else None,
        counter_signal=counter[0].name if counter else None,
        id_state=e2e.id_crc_state(int(message.frame_id)) if protected else 0,
    )
