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
    """Whether a signal name marks the E2E CRC (``CRC``, ``Crc8``, ``E2E_CRC`` ...): ``auto``."""
    return "crc" in name.lower()


def is_counter_signal(name: str) -> bool:
    """Whether a name marks the alive counter (``AliveCounter``, ``MsgCnt`` ...): ``auto``."""
    lowered = name.lower()
    return "alive" in lowered or lowered.endswith(("counter", "cnt"))


@dataclass(frozen=True, slots=True)
class E2ESpec:
    """How one message is protected, as configured (``[can.messages.<Name>]``).

    ``kind``: ``auto`` (our layout when signals named like a CRC and a counter sit at bits
    0..7 and 8..11, else none; signals in ``exclude`` - the ones roles use - never count),
    ``none``, ``ours`` or ``j1939``. The signal names are the DBC's.
    """

    kind: str = "auto"
    crc_signal: str | None = None
    counter_signal: str | None = None
    checksum_signal: str | None = None
    exclude: frozenset[str] = frozenset()


# Module names: inside MessageCodec the field ``e2e`` hides the module.
_OUR_COUNTER_SHIFT = e2e.COUNTER_SHIFT
_OUR_COUNTER_MASK = e2e.COUNTER_MASK


@dataclass(frozen=True, slots=True)
class MessageCodec:
    """A DBC message precompiled: ID, length, period, E2E layout and every signal's codec.

    ``e2e_kind`` is how the frames are protected: ``ours`` (``e2e`` true: a CRC signal at bits
    0..7 and an alive counter at bits 8..11, little-endian), ``j1939`` (a counter and a 4-bit
    checksum at the DBC's positions, Intel) or ``none``; E2E signals are filled by the codec.
    ``counter_shift``/``counter_mask`` place the counter (ours: 8, 0xF), ``checksum_shift`` the
    J1939 checksum. ``cycle_time_s`` is the GenMsgCycleTime (None when the DBC gives none).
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
    e2e_kind: str = "none"
    checksum_signal: str | None = None
    counter_shift: int = _OUR_COUNTER_SHIFT
    counter_mask: int = _OUR_COUNTER_MASK
    checksum_shift: int = 0
    id_sum: int = 0  # J1939 checksum: the sum of the ID's four bytes

    @property
    def data_signals(self) -> tuple[SignalCodec, ...]:
        """The signals a caller provides (all but CRC/checksum and counter)."""
        e2e_names = (self.crc_signal, self.counter_signal, self.checksum_signal)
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
        return self.protect(word, counter).to_bytes(self.length, "little")

    def protect(self, word: int, counter: int) -> int:
        """The payload word (little-endian int, E2E fields zero) with counter and CRC/checksum."""
        if self.e2e:
            word |= (counter & e2e.COUNTER_MASK) << e2e.COUNTER_SHIFT
            word |= e2e.e2e_crc_of_word(self.id_state, word)
        elif self.e2e_kind == "j1939":
            word |= (counter & self.counter_mask) << self.counter_shift
            word |= e2e.j1939_checksum(self.id_sum, word, self.length) << self.checksum_shift
        return word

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


def build_message(message: Any, spec: E2ESpec | None = None) -> MessageCodec:
    """Precompile a cantools message protected as ``spec`` says (default ``auto``);
    ContractError naming the message if it is unsupported or the E2E layout does not fit."""
    spec = spec or E2ESpec()
    name = str(message.name)
    if getattr(message, "is_fd", False):
        raise ContractError(f"message {name}: CAN FD frames are not supported (classic only)")
    if getattr(message, "is_multiplexed", lambda: False)():
        raise ContractError(f"message {name}: multiplexed messages are not supported")
    length = int(message.length)
    signals = tuple(build_signal(s, name, length) for s in message.signals)
    extended = bool(message.is_extended_frame)
    frame_id = int(message.frame_id)
    cycle_ms = message.cycle_time
    common: dict[str, Any] = {
        "name": name, "frame_id": frame_id, "length": length, "is_extended_id": extended,
        "cycle_time_s": None if not cycle_ms else float(cycle_ms) / 1000.0,
        "senders": tuple(str(s) for s in (message.senders or ())), "signals": signals,
    }
    if spec.kind == "j1939":
        return _j1939_message(common, spec)
    if spec.kind == "none":
        return MessageCodec(**common, e2e=False, crc_signal=None, counter_signal=None,
                            id_state=0)
    crc, counter = _ours_signals(name, signals, spec)
    if crc is None or counter is None:
        return MessageCodec(**common, e2e=False, crc_signal=None, counter_signal=None,
                            id_state=0)
    crc_ok = crc.little_endian and crc.start == 0 and crc.length == 8
    counter_ok = counter.little_endian and counter.start == 8 and counter.length == 4
    if not (crc_ok and counter_ok) or length != e2e.E2E_FRAME_LENGTH:
        raise ContractError(
            f"message {name}: E2E layout must be {crc.name} at bits 0..7, "
            f"{counter.name} at bits 8..11 (Intel) in an 8-byte frame; found "
            f"{crc.name} {crc.start}|{crc.length}, {counter.name} "
            f"{counter.start}|{counter.length}, length {length}"
        )
    return MessageCodec(**common, e2e=True, crc_signal=crc.name, counter_signal=counter.name,
                        id_state=e2e.id_crc_state(frame_id, extended), e2e_kind="ours")


def _named(name: str, signals: tuple[SignalCodec, ...], wanted: str, what: str) -> SignalCodec:
    for sig in signals:
        if sig.name == wanted:
            return sig
    raise ContractError(f"message {name}: no {what} signal {wanted!r}; its signals are "
                        f"{[s.name for s in signals]}")


def _ours_signals(name: str, signals: tuple[SignalCodec, ...],
                  spec: E2ESpec) -> tuple[SignalCodec | None, SignalCodec | None]:
    """The CRC and counter signals of ``ours`` (named in the spec) or ``auto`` (by pattern)."""
    if spec.kind == "ours":
        return (_named(name, signals, spec.crc_signal or "CRC", "CRC"),
                _named(name, signals, spec.counter_signal or "AliveCounter", "counter"))
    free = [s for s in signals if s.name not in spec.exclude]
    crc = [s for s in free if is_crc_signal(s.name)]
    counter = [s for s in free if is_counter_signal(s.name) and not is_crc_signal(s.name)]
    if len(crc) > 1 or len(counter) > 1:
        raise ContractError(
            f"message {name}: more than one CRC or alive-counter signal "
            f"({[s.name for s in crc + counter]}); name them in [can.messages.{name}]"
        )
    if bool(crc) != bool(counter):
        raise ContractError(
            f"message {name}: has {'a CRC' if crc else 'an alive counter'} signal but not "
            f"the other; E2E needs both (CRC at bits 0..7, counter at bits 8..11), or set "
            f"[can.messages.{name}] e2e = \"none\""
        )
    return (crc[0], counter[0]) if crc else (None, None)


def _j1939_message(common: dict[str, Any], spec: E2ESpec) -> MessageCodec:
    name = common["name"]
    signals = common["signals"]
    counter = _named(name, signals, spec.counter_signal or "", "counter")
    checksum = _named(name, signals, spec.checksum_signal or "", "checksum")
    if not (counter.little_endian and checksum.little_endian) or checksum.length != 4 \
            or not 1 <= counter.length <= 8 or counter.signed or checksum.signed:
        raise ContractError(
            f"message {name}: a J1939 counter (1..8 bits) and checksum (4 bits) must be "
            f"unsigned Intel signals; found {counter.name} {counter.start}|{counter.length}, "
            f"{checksum.name} {checksum.start}|{checksum.length}"
        )
    frame_id = common["frame_id"]
    return MessageCodec(
        **common, e2e=False, crc_signal=None, counter_signal=counter.name, id_state=0,
        e2e_kind="j1939", checksum_signal=checksum.name, counter_shift=counter.shift,
        counter_mask=counter.mask, checksum_shift=checksum.shift,
        id_sum=sum(frame_id.to_bytes(4, "little")),
    )
