"""Batched receivers and senders: the contract's checks and codecs over numpy arrays.

:class:`BatchReceiver` applies exactly the checks of
:class:`~cps_controller.canio.contract.FrameReceiver` (DLC, data length, CRC, repeated
counter, counter jump with the resynchronisation gap, raw range), in the same order and with the
same counter bookkeeping, to all frames of one message at once, and decodes the accepted ones
with the same arithmetic (``raw * scale`` plus the offset when it is not 0). Its counter state
carries over from one call to the next, so a long log can be fed in pieces.
:class:`BatchSender` encodes like :class:`~cps_controller.canio.contract.FrameSender`
(NaN -> default, clamp, ``round((v - offset) / scale)``, counter, CRC) and keeps its own alive
counter. Both are built from the :class:`~cps_controller.canio.contract.Contract`'s signal
codecs, so a customer DBC works the same; :func:`batch_supported` says when one does not fit
(payload longer than 8 bytes, signals wider than 52 bits).

For offline replay (not real-time: numpy allocates per call).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

import numpy as np
import numpy.typing as npt

from cps_controller.canio import e2e
from cps_controller.canio.codec import MessageCodec, SignalCodec
from cps_controller.canio.contract import Contract, RejectReason, fixed_payload_bits

#: Verdict codes: 0 accepted, then one per reject reason in this order.
REASONS: Final = (
    RejectReason.WRONG_DLC,
    RejectReason.DECODE_ERROR,
    RejectReason.BAD_CRC,
    RejectReason.REPEATED_COUNTER,
    RejectReason.COUNTER_JUMP,
    RejectReason.OUT_OF_RANGE,
)
ACCEPTED: Final = 0
WRONG_DLC, DECODE_ERROR, BAD_CRC, REPEATED_COUNTER, COUNTER_JUMP, OUT_OF_RANGE = range(1, 7)
MAX_SIGNAL_BITS: Final = 52  # raw values convert to float exactly, as Python's int * float does

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
U64 = npt.NDArray[np.uint64]
I8 = npt.NDArray[np.int8]

_PAIR = np.frombuffer(e2e.CRC8_PAIR_TABLE, np.uint8)
_TABLE = np.frombuffer(e2e.CRC8_TABLE, np.uint8)
_M16 = np.uint64(0xFFFF)


def crc_of_words(id_state: int, words: U64) -> U64:
    """:func:`~cps_controller.canio.e2e.e2e_crc_of_word` of every payload word."""
    register = _PAIR[((words >> np.uint64(8)) & _M16) ^ np.uint64(id_state)]
    register = _PAIR[register ^ ((words >> np.uint64(24)) & _M16)]
    register = _PAIR[register ^ ((words >> np.uint64(40)) & _M16)]
    crc: U64 = (_TABLE[register ^ ((words >> np.uint64(56)) & np.uint64(0xFF))]
                ^ np.uint8(e2e.CRC8_XOROUT)).astype(np.uint64)
    return crc


def batch_supported(contract: Contract, group: str) -> bool:
    """Whether a group's message fits the batch codecs (<= 8 bytes, signals <= 52 bits)."""
    codec = contract.message(group)
    return codec.length <= 8 and all(s.length <= MAX_SIGNAL_BITS for s in codec.signals)


def _big_words(words: U64, length: int) -> U64:
    # int.from_bytes(word.to_bytes(length, "little"), "big"): byte-swap, drop the unused bytes.
    swapped: U64 = words.byteswap()
    return swapped >> np.uint64(8 * (8 - length)) if length < 8 else swapped


def _raw_of(source: U64, sig: SignalCodec) -> I64:
    raw = ((source >> np.uint64(sig.shift)) & np.uint64(sig.mask)).astype(np.int64)
    if sig.signed:
        raw = np.where(raw >= sig.sign_threshold, raw - sig.full_range, raw)
    return raw


def _physical(raw: I64, sig: SignalCodec) -> F64:
    values: F64 = raw.astype(np.float64) * sig.scale
    if sig.offset != 0.0:  # the compiled decoder leaves a zero offset out (keeps -0.0)
        values = values + sig.offset
    return values


@dataclass
class Verdicts:
    """One call's result: ``codes`` per frame (ACCEPTED or a REASONS index + 1), the decoded
    values of every frame by role (rows of rejected frames hold garbage) and the words."""

    codes: I8
    values: F64  # shape (frames, roles)
    words: U64

    @property
    def accepted(self) -> npt.NDArray[np.bool_]:
        accepted: npt.NDArray[np.bool_] = self.codes == ACCEPTED
        return accepted


class BatchReceiver:
    """The checks and decoding of one group's receiver over arrays (see module docstring)."""

    def __init__(self, contract: Contract, group: str) -> None:
        reference = contract.receiver(group)
        codec: MessageCodec = contract.message(group)
        self.group = group
        self.roles = reference.roles
        self.signals = tuple(contract.binding(role).signal for role in self.roles)
        self.length = codec.length
        self.check_e2e = contract.check_e2e and codec.e2e
        self.id_state = codec.id_state
        self.timeout_s = reference.timeout_s
        self.max_counter_jump = reference.max_counter_jump
        self._has_big = any(not s.little_endian for s in self.signals)
        self._last_counter = 0
        self._last_time_s: float | None = None

    def reset(self) -> None:
        """Forget the counter history: the next frame resynchronises."""
        self._last_time_s = None

    def check(self, time_s: F64, dlc: I64, length: I64, words: U64) -> Verdicts:
        """Verdicts for frames of this group in arrival order, seen at ``time_s`` (s)."""
        n = time_s.shape[0]
        codes = np.zeros(n, np.int8)
        codes[dlc != self.length] = WRONG_DLC
        codes[(codes == ACCEPTED) & (length != self.length)] = DECODE_ERROR
        if self.check_e2e:
            crc = crc_of_words(self.id_state, words)
            codes[(codes == ACCEPTED) & ((words & np.uint64(0xFF)) != crc)] = BAD_CRC
            # Counter bookkeeping runs over the frames that passed the CRC, each compared
            # with the previous such frame (also across calls).
            checked = np.flatnonzero(codes == ACCEPTED)
            if checked.size:
                counters = ((words[checked] >> np.uint64(e2e.COUNTER_SHIFT))
                            & np.uint64(e2e.COUNTER_MASK)).astype(np.int64)
                times = time_s[checked]
                previous = np.empty_like(counters)
                previous[0] = self._last_counter
                previous[1:] = counters[:-1]
                before = np.empty_like(times)
                before[0] = np.nan if self._last_time_s is None else self._last_time_s
                before[1:] = times[:-1]
                compared = (times - before) <= self.timeout_s  # NaN (first frame): resync
                step = (counters - previous) & e2e.COUNTER_MASK
                repeated = compared & (step == 0)
                jumped = compared & (step > self.max_counter_jump)
                codes[checked[repeated]] = REPEATED_COUNTER
                codes[checked[jumped]] = COUNTER_JUMP
                self._last_counter = int(counters[-1])
                self._last_time_s = float(times[-1])
        little = words
        big = _big_words(words, self.length) if self._has_big else words
        values = np.empty((n, len(self.signals)), np.float64)
        in_range = np.ones(n, np.bool_)
        for index, sig in enumerate(self.signals):
            raw = _raw_of(little if sig.little_endian else big, sig)
            in_range &= (raw >= sig.raw_low) & (raw <= sig.raw_high)
            values[:, index] = _physical(raw, sig)
        codes[(codes == ACCEPTED) & ~in_range] = OUT_OF_RANGE
        return Verdicts(codes, values, words)


class BatchSender:
    """Encodes one group's values like a FrameSender; owns its alive counter."""

    def __init__(self, contract: Contract, group: str) -> None:
        reference = contract.sender(group)
        codec = contract.message(group)
        self.group = group
        self.roles = reference.roles
        self.frame_id = codec.frame_id
        self.length = codec.length
        self.e2e = codec.e2e
        self.id_state = codec.id_state
        self.signals = tuple(contract.binding(role).signal for role in self.roles)
        self._fixed_little, self._fixed_big = fixed_payload_bits(
            codec, {s.name for s in self.signals})
        self._counter = e2e.COUNTER_MASK  # the first frame carries 0

    @property
    def counter(self) -> int:
        """Alive counter of the last frame encoded (15 before the first)."""
        return self._counter

    def encode(self, columns: list[F64]) -> U64:
        """Payload words for values given per role (one float64 array per role, in order)."""
        n = columns[0].shape[0] if columns else 0
        little = np.full(n, self._fixed_little, np.uint64)
        big = np.full(n, self._fixed_big, np.uint64)
        has_big = self._fixed_big != 0
        for sig, values in zip(self.signals, columns, strict=True):
            default = sig.to_physical(sig.raw_default)
            v = np.where(np.isnan(values), default, values)
            v = np.where(v < sig.low, sig.low, np.where(v > sig.high, sig.high, v))
            raw = np.rint((v - sig.offset) / sig.scale).astype(np.int64)
            bits = ((raw & sig.mask).astype(np.uint64)) << np.uint64(sig.shift)
            if sig.little_endian:
                little |= bits
            else:
                big |= bits
                has_big = True
        if has_big:
            little |= _big_words(big, self.length)
        if self.e2e and n:
            counters = (self._counter + 1 + np.arange(n, dtype=np.int64)) & e2e.COUNTER_MASK
            little |= counters.astype(np.uint64) << np.uint64(e2e.COUNTER_SHIFT)
            little |= crc_of_words(self.id_state, little)
        self._counter = (self._counter + n) & e2e.COUNTER_MASK
        return little
