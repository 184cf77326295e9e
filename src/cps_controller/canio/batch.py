"""Batched receivers and senders: the contract's checks and codecs over numpy arrays.

:class:`BatchReceiver` applies exactly the checks of
:class:`~cps_controller.canio.endpoints.FrameReceiver` (DLC, data length, CRC, repeated
counter, counter jump with the resynchronisation gap, raw range), in the same order and with the
same counter bookkeeping, to all frames of one message at once, and decodes the accepted ones
with the same arithmetic (``raw * scale`` plus the offset when it is not 0). Its counter state
carries over from one call to the next, so a long log can be fed in pieces.
:class:`BatchSender` encodes like :class:`~cps_controller.canio.endpoints.FrameSender`
(NaN -> default, clamp, ``round((v - offset) / scale)``, counter, CRC) and keeps its own alive
counter. Both are built from the :class:`~cps_controller.canio.contract.Contract`'s signal
codecs, so a customer DBC works the same; :func:`batch_supported` says when one does not fit
(payload longer than 8 bytes, signals wider than 52 bits).
:class:`BatchFeed` is the input port's batch counterpart: it checks a batch of frames of the
port's input groups and turns them into what the port holds before each cycle, which enters
the port through its batch-feed hook (:meth:`~cps_controller.canio.port.InputPort.load`,
:meth:`~cps_controller.canio.port.InputPort.count_checked`).

For offline replay (not real-time: numpy allocates per call).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Final, Protocol

import numpy as np
import numpy.typing as npt

from cps_controller.canio import e2e
from cps_controller.canio.codec import MessageCodec, SignalCodec
from cps_controller.canio.contract import Contract
from cps_controller.canio.endpoints import RejectReason, fixed_payload_bits
from cps_controller.canio.port import InputPort, PortUpdate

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
B = npt.NDArray[np.bool_]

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


@functools.lru_cache(maxsize=8)
def batch_unsupported(contract: Contract) -> str | None:
    """Why the batch codecs cannot stand in for the contract's (None: they can).

    Every group's message must fit (:func:`batch_supported`), and a default frame of each
    group must encode and decode to what the contract's own sender and receiver give (a
    set-up check; the tests prove the agreement over random payloads). Answered once per
    contract (a contract does not change once built).
    """
    if not contract.one_message_per_group:
        return "a group in several messages or an unmapped optional group (the frame path)"
    for group in contract.groups:
        codec = contract.message(group)
        if codec.is_extended_id or codec.e2e_kind == "j1939":
            # The arrays' classification knows 11-bit IDs and our E2E only: the frame path.
            return f"group {group}: 29-bit ID or J1939 E2E (the frame-by-frame path handles it)"
        if not batch_supported(contract, group):
            return f"group {group}: message longer than 8 bytes or signals wider than 52 bits"
        frame = contract.sender(group).frame({}, 0.0)
        roles = len(contract.sender(group).roles)
        word = BatchSender(contract, group).encode([np.full(1, np.nan)] * roles)
        if int(word[0]) != int.from_bytes(frame.data, "little"):
            return f"batch encoding of {group} differs from the contract's"
        expected = contract.receiver(group).accept(frame, 0.0, named=False)
        checked = BatchReceiver(contract, group).check(
            np.zeros(1), np.array([frame.dlc], np.int64), np.array([len(frame.data)], np.int64),
            word)
        if tuple(checked.values[0].tolist()) != expected:
            return f"batch decoding of {group} differs from the contract's"
    return None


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


class FrameArrays(Protocol):
    """Frames as arrays, one entry per frame in arrival order (the batch BLF reader's
    ``FrameBatch``): time (s), 11/29-bit ID, DLC, data length and the first 8 data bytes as a
    little-endian word."""

    @property
    def timestamp(self) -> F64: ...

    @property
    def arbitration_id(self) -> I64: ...

    @property
    def dlc(self) -> I64: ...

    @property
    def length(self) -> I64: ...

    @property
    def word(self) -> U64: ...


def count_codes(codes: I8) -> dict[str, int]:
    """How many verdicts of each reject reason (by its value) are among ``codes``."""
    counts = np.bincount(codes, minlength=len(REASONS) + 1).tolist()
    return {REASONS[code - 1].value: count for code, count in enumerate(counts)
            if code and count}


class BatchFeed:
    """Frames of an input port's groups, checked per batch, as one port update per cycle.

    :meth:`updates` takes a batch of frames in arrival order and, per frame, the position of
    the cycle it is fed before (frame ``i`` is fed after ``fed[i]`` of the batch's cycles ran).
    Each input group's frames are checked at once by a :class:`BatchReceiver` (the receivers'
    checks, counter history carried from batch to batch), every frame is counted in the port
    (:meth:`~cps_controller.canio.port.InputPort.count_checked`) and the result is, for each
    position, the :data:`~cps_controller.canio.port.PortUpdate` that feeding the frames one by
    one would have left in the port: the latest accepted values and times, and the groups that
    had a frame rejected since the cycle before. Frames of other IDs are left out (the caller
    classifies and counts them). Build it on a port that was never fed (the port's receivers'
    counter history cannot be carried over).
    """

    def __init__(self, contract: Contract, port: InputPort) -> None:
        self.port = port
        self._inputs = tuple((int(contract.message(group).frame_id), group,
                              BatchReceiver(contract, group)) for group in port.groups)
        values, times_s, rejected = port.held()
        self._carried: list[tuple[tuple[float, ...] | None, float | None]] = list(
            zip(values, times_s, strict=True))
        self._pending = [bool(flag) for flag in rejected or ()] or [False] * len(self._inputs)

    def updates(self, frames: FrameArrays, standard: B, fed: I64,
                n_cycles: int) -> list[PortUpdate]:
        """``n_cycles + 1`` port updates: entry ``j`` before cycle ``j`` of the batch, the
        last after its last cycle. ``standard`` marks the frames that are classic 11-bit data
        frames (the only ones a receiver sees)."""
        positions = np.arange(n_cycles + 1)
        values_of: list[list[tuple[float, ...] | None]] = []
        times_of: list[list[float | None]] = []
        flags_of: list[B] = []
        for slot, (frame_id, group, receiver) in enumerate(self._inputs):
            carried_value, carried_time = self._carried[slot]
            flags = np.zeros(n_cycles + 1, np.bool_)
            flags[0] = self._pending[slot]
            index = np.flatnonzero(standard & (frames.arbitration_id == frame_id))
            if not index.size:
                values_of.append([carried_value] * (n_cycles + 1))
                times_of.append([carried_time] * (n_cycles + 1))
            else:
                t = frames.timestamp[index]
                verdicts = receiver.check(t, frames.dlc[index], frames.length[index],
                                          frames.word[index])
                accepted = verdicts.codes == ACCEPTED
                n_accepted = int(accepted.sum())
                self.port.count_checked(group, n_accepted, count_codes(verdicts.codes)
                                        if n_accepted < index.size else {})
                # Index 0 is what the port held before this batch.
                values: list[tuple[float, ...] | None] = [
                    carried_value, *map(tuple, verdicts.values[accepted].tolist())]
                times: list[float | None] = [carried_time, *t[accepted].tolist()]
                picks = np.searchsorted(fed[index[accepted]], positions, "right").tolist()
                values_of.append([values[i] for i in picks])
                times_of.append([times[i] for i in picks])
                # a repeated counter is no new data, not a rejection to flag (port.feed)
                flags[fed[index[~accepted & (verdicts.codes != REPEATED_COUNTER)]]] = True
                self._carried[slot] = (values[-1], times[-1])
            self._pending[slot] = bool(flags[n_cycles])
            flags_of.append(flags)
        # Rejections are rare: None for a position without any.
        flag_rows: list[tuple[bool, ...] | None] = [None] * (n_cycles + 1)
        matrix = np.stack(flags_of, axis=1)
        for j in np.flatnonzero(matrix.any(axis=1)).tolist():
            flag_rows[j] = tuple(matrix[j].tolist())
        return list(zip(zip(*values_of, strict=True), zip(*times_of, strict=True), flag_rows,
                        strict=True))
