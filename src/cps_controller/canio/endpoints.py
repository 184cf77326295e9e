"""One group's frames at run time: :class:`FrameSender` encodes, :class:`FrameReceiver` checks and
decodes; both are built by :class:`cps_controller.canio.contract.Contract` from the resolved roles.

In the cycle neither raises: a value out of range is clamped on sending, a bad frame becomes a
:class:`Rejected` result on receiving. Values are in the DBC's units.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from enum import StrEnum
from typing import Any, Literal, NamedTuple, overload

import can

from cps_controller.canio import e2e
from cps_controller.canio.codec import MessageCodec, SignalCodec
from cps_controller.canio.codegen import (
    compile_decoder,
    compile_encoder,
    compile_positional_encoder,
)
from cps_controller.canio.frame import Frame

# Results are NamedTuples, not frozen dataclasses: they are built for every received frame and
# a frozen dataclass's __init__ costs about four times as much.


class RejectReason(StrEnum):
    """Why a received frame was not accepted; the values are the counter names."""

    WRONG_DLC = "wrong_dlc"
    BAD_CRC = "bad_crc"
    REPEATED_COUNTER = "repeated_counter"
    COUNTER_JUMP = "counter_jump"
    DECODE_ERROR = "decode_error"
    OUT_OF_RANGE = "out_of_range"


class Accepted(NamedTuple):
    """A frame that passed every check: values by role (DBC units) and its alive counter."""

    values: dict[str, float]
    counter: int


class Rejected(NamedTuple):
    """A frame that failed a check: the first failing check and a detail naming the field."""

    reason: RejectReason
    detail: str


class ReadingFault(StrEnum):
    """Why one reading of an accepted frame is invalid (a J1939 message's pressures: the
    frame's other values are used); the values are the counter names."""

    J1939_ERROR = "j1939_error"
    J1939_NOT_AVAILABLE = "j1939_not_available"
    OUT_OF_RANGE = "out_of_range"


def reading_fault(raw: int, sig: SignalCodec) -> ReadingFault:
    """What an invalid raw value of a J1939 parameter means (J1939-71, by the top byte of a
    1, 2, 3 or 4-byte unsigned parameter): 0xFE.. error, 0xFF.. not available; any other
    code outside the signal's raw range (J1939's reserved 0xFB..0xFD.., or beyond the
    DBC's min/max) is out of range."""
    if not sig.signed and sig.length in (8, 16, 24, 32):
        top = raw >> (sig.length - 8)
        if top == 0xFE:
            return ReadingFault.J1939_ERROR
        if top == 0xFF:
            return ReadingFault.J1939_NOT_AVAILABLE
    return ReadingFault.OUT_OF_RANGE


@dataclass(frozen=True, slots=True)
class RoleBinding:
    """Where one role lives: group, message, signal codec.

    ``reading`` marks a reading that may be invalid on its own (a pressure in a J1939
    message): an invalid raw value decodes as NaN and the frame's other values stand.
    """

    role: str
    group: str
    message: str
    signal: SignalCodec
    reading: bool = False


def fixed_payload_bits(codec: MessageCodec, driven: set[str]) -> tuple[int, int]:
    """The raw defaults of the data signals no role drives (names not in ``driven``), in place:
    (little-endian payload word, big-endian payload word). Senders OR them into every frame."""
    fixed_little = 0
    fixed_big = 0
    for sig in codec.data_signals:
        if sig.name not in driven:
            bits = (sig.raw_default & sig.mask) << sig.shift
            if sig.little_endian:
                fixed_little |= bits
            else:
                fixed_big |= bits
    return fixed_little, fixed_big


_STRUCT_OF_LENGTH = {1: "<B", 2: "<H", 4: "<I", 8: "<Q"}
_COUNTER_BYTE, _COUNTER_BIT = divmod(e2e.COUNTER_SHIFT, 8)  # where the alive counter sits


def _payload_packer(length: int) -> Callable[[bytearray, int, int], None]:
    """Writes a little-endian payload word of ``length`` bytes into a buffer at an offset.

    ``struct.pack_into`` for 1, 2, 4 and 8 bytes (nothing allocated); other lengths (a DLC of
    3, 5, 6 or 7) slice-assign ``int.to_bytes`` (one temporary bytes object)."""
    fmt = _STRUCT_OF_LENGTH.get(length)
    if fmt is not None:
        return struct.Struct(fmt).pack_into

    def pack_into(buffer: bytearray, offset: int, word: int) -> None:
        buffer[offset:offset + length] = word.to_bytes(length, "little")

    return pack_into


class FrameSender:
    """Encodes one group's values into E2E-protected frames; owns its alive counter.

    Real-time safe: :meth:`frame` never raises. Missing, NaN or non-numeric values are sent as
    the signal's default (0 clamped into range); out-of-range values are clamped.
    """

    def __init__(self, group: str, codec: MessageCodec, roles: Sequence[RoleBinding]) -> None:
        self.group = group
        self.codec = codec
        self.roles: tuple[str, ...] = tuple(b.role for b in roles)
        self._frame_id = codec.frame_id
        self._extended = codec.is_extended_id
        self._length = codec.length
        self._e2e = codec.e2e
        self._j1939 = codec.e2e_kind == "j1939"
        self._id_state = codec.id_state
        self._counter_mask = codec.counter_mask
        self._counter = codec.counter_mask  # the first frame carries 0
        fixed_little, fixed_big = fixed_payload_bits(codec, {b.signal.name for b in roles})
        self._encoder = compile_encoder(
            [(b.role, b.signal) for b in roles], fixed_little, fixed_big, codec.length
        )
        self._encode = self._encoder.function
        self._positional = compile_positional_encoder(
            [(b.role, b.signal) for b in roles], fixed_little, fixed_big, codec.length
        )
        self._encode_positional = self._positional.function
        # The one message :meth:`reused_frame_of` writes into (payload overwritten in place).
        self._reused = Frame(0.0, self._frame_id, self._extended, False, False, None,
                             self._length, bytearray(self._length))
        self._pack_into = _payload_packer(self._length)

    @property
    def counter(self) -> int:
        """Alive counter of the last frame sent (its maximum, 15 in ours, before the first)."""
        return self._counter

    def payload(self, values: Mapping[str, float]) -> bytes:
        """The protected payload for ``values`` by role; advances the alive counter."""
        try:
            word: int = self._encode(values)
        except (TypeError, ValueError, OverflowError):
            word = self._encode(self._sanitised(values))
        counter = self._counter = (self._counter + 1) & self._counter_mask
        if self._e2e:
            word |= counter << e2e.COUNTER_SHIFT
            word |= e2e.e2e_crc_of_word(self._id_state, word)
        elif self._j1939:
            word = self.codec.protect(word, counter)
        return word.to_bytes(self._length, "little")

    def frame(self, values: Mapping[str, float], timestamp_s: float = 0.0) -> can.Message:
        """A classic CAN frame for ``values`` by role (DBC units), counter and CRC filled."""
        return Frame(
            timestamp=timestamp_s,
            arbitration_id=self._frame_id,
            is_extended_id=self._extended,
            dlc=self._length,
            data=self.payload(values),
            check=False,
        )

    def frame_of(self, timestamp_s: float, *values: float, advance: bool = True) -> can.Message:
        """As :meth:`frame`, values given positionally in :attr:`roles` order (no dict).

        Same payload as ``frame(dict(zip(roles, values)))``; a hot path's way to send.
        ``advance=False`` builds the frame with the next alive counter but does not advance it:
        the live loop's warm-up before a deadline (``runtime.warm_up_us``) runs the same code,
        throws the frame away, and the next real frame carries the counter it would have
        carried anyway.
        """
        counter = (self._counter + 1) & self._counter_mask
        if advance:
            self._counter = counter
        return self._frame_with(counter, timestamp_s, values)

    def _frame_with(self, counter: int, timestamp_s: float,
                    values: tuple[float, ...]) -> can.Message:
        try:
            word: int = self._encode_positional(*values)
        except (TypeError, ValueError, OverflowError):
            word = self._encode(self._sanitised(dict(zip(self.roles, values, strict=False))))
        if self._e2e:
            word |= counter << e2e.COUNTER_SHIFT
            word |= e2e.e2e_crc_of_word(self._id_state, word)
        elif self._j1939:
            word = self.codec.protect(word, counter)
        # Positional arguments of can.Message: timestamp, arbitration_id, is_extended_id,
        # is_remote_frame, is_error_frame, channel, dlc, data (check stays False).
        return Frame(timestamp_s, self._frame_id, self._extended, False, False, None,
                     self._length, word.to_bytes(self._length, "little"))

    def reused_frame_of(self, timestamp_s: float, *values: float,
                        advance: bool = True) -> can.Message:
        """As :meth:`frame_of`, but always the same message: this sender's one frame, its
        timestamp and payload overwritten in place (no new message, no new payload).

        Only for a caller that is done with the frame before the next call on this sender:
        the live service hands it to a python-can bus, whose ``send`` copies it (the virtual
        bus) or serialises it (socketcan, python-can-remote) before it returns. Anything that
        keeps the frames it gets (lockstep's traffic log, the replay's outputs, a test) must
        use :meth:`frame_of`: a kept frame would change under it at the next call.
        """
        counter = (self._counter + 1) & self._counter_mask
        if advance:
            self._counter = counter
        # The same word as _frame_with's, inlined: one Python call fewer on the live path.
        try:
            word: int = self._encode_positional(*values)
        except (TypeError, ValueError, OverflowError):
            word = self._encode(self._sanitised(dict(zip(self.roles, values, strict=False))))
        msg = self._reused
        msg.timestamp = timestamp_s
        data = msg.data
        if self._e2e:
            # Counter and CRC into the bytes, not the word: bytes are small ints, which
            # CPython does not allocate (the same payload as _frame_with's word arithmetic).
            self._pack_into(data, 0, word)
            data[_COUNTER_BYTE] |= counter << _COUNTER_BIT
            data[0] |= e2e.e2e_crc_of_payload(self._id_state, data)
            return msg
        if self._j1939:
            word = self.codec.protect(word, counter)
        self._pack_into(data, 0, word)
        return msg

    def _sanitised(self, values: Mapping[str, Any]) -> dict[str, float]:
        # Slow path for non-numeric input: anything float() refuses becomes NaN -> default.
        clean: dict[str, float] = {}
        for role in self.roles:
            try:
                clean[role] = float(values.get(role, math.nan))
            except (TypeError, ValueError, OverflowError):
                clean[role] = math.nan
        return clean


class FrameReceiver:
    """Checks and decodes one group's frames; owns its alive-counter tracking.

    Checks in order: DLC, CRC, repeated counter, counter jump, decode, range. The first frame,
    and the first after a gap longer than ``timeout_s``, resynchronises the counter.
    Real-time safe: :meth:`accept` never raises.
    """

    def __init__(
        self,
        group: str,
        codec: MessageCodec,
        roles: Sequence[RoleBinding],
        *,
        timeout_s: float,
        max_counter_jump: int,
        check_e2e: bool,
    ) -> None:
        self.group = group
        self.codec = codec
        self.roles: tuple[str, ...] = tuple(b.role for b in roles)
        self.timeout_s = timeout_s
        self.max_counter_jump = max_counter_jump
        self._length = codec.length
        self._check_e2e = check_e2e and codec.e2e
        self._check_j1939 = check_e2e and codec.e2e_kind == "j1939"
        # A counter to track: ours or J1939's (none: staleness and plausibility guard alone).
        self._check_counter = self._check_e2e or self._check_j1939
        self._counter_shift = codec.counter_shift
        self._counter_mask = codec.counter_mask
        self._checksum_shift = codec.checksum_shift
        self._id_state = codec.id_state
        self._last_counter = 0
        self._last_time_s: float | None = None
        self._last_frame: can.Message | None = None  # the last frame that passed every check
        self._has_big = any(not b.signal.little_endian for b in roles)
        self._bindings = tuple(roles)
        pairs = [(b.role, b.signal) for b in roles]
        #: Indices (in :attr:`roles` order) of the readings that may be invalid one by one.
        self.readings: tuple[int, ...] = tuple(i for i, b in enumerate(roles) if b.reading)
        self._decoder = compile_decoder(pairs, readings=self.readings)
        self._decode = self._decoder.function
        self._decode_tuple = compile_decoder(pairs, "tuple", self.readings).function
        self._signal_names = {b.role: f"{codec.name}.{b.signal.name}" for b in roles}
        #: The :class:`ReadingFault` of each invalid reading of the last accepted frame, by
        #: index (None: every reading valid); counted by reason into :attr:`reading_faults`.
        self.last_faults: dict[int, ReadingFault] | None = None
        self.reading_faults: dict[str, int] = dict.fromkeys(
            (fault.value for fault in ReadingFault), 0)

    def _out_of_range(self, index: int, word: int, big: int) -> Rejected:
        binding = self._bindings[index]
        sig = binding.signal
        raw = ((word if sig.little_endian else big) >> sig.shift) & sig.mask
        if raw >= sig.sign_threshold:
            raw -= sig.full_range
        return Rejected(
            RejectReason.OUT_OF_RANGE,
            f"{self._signal_names[binding.role]} = {sig.to_physical(raw):g} outside "
            f"[{sig.low:g}, {sig.high:g}]",
        )

    def alike(self, other: FrameReceiver) -> bool:
        """True when ``other`` checks and decodes every frame exactly as this one does: the
        same group, message, roles and signals, time-out, counter jump and E2E checks. Two
        ports may then share one receiver (:meth:`InputPort.share_receiver`)."""
        return (self.group == other.group and self.codec == other.codec
                and self._bindings == other._bindings and self.timeout_s == other.timeout_s
                and self.max_counter_jump == other.max_counter_jump
                and self._check_e2e == other._check_e2e
                and self._check_j1939 == other._check_j1939)

    def reset(self) -> None:
        """Forget the counter history: the next frame resynchronises."""
        self._last_time_s = None

    def _verify(self, msg: can.Message) -> int | Rejected:
        """DLC and CRC checks (no state): the payload as a little-endian int if they pass."""
        data = msg.data
        if msg.dlc != self._length:
            return Rejected(
                RejectReason.WRONG_DLC,
                f"{self.codec.name}: DLC {msg.dlc}, expected {self._length}",
            )
        try:
            if len(data) != self._length:
                return Rejected(
                    RejectReason.DECODE_ERROR,
                    f"{self.codec.name}: {len(data)} data bytes for DLC {msg.dlc}",
                )
            word = int.from_bytes(data, "little")
        except TypeError:
            return Rejected(RejectReason.DECODE_ERROR, f"{self.codec.name}: no payload")
        if self._check_e2e and word & 0xFF != e2e.e2e_crc_of_word(self._id_state, word):
            return Rejected(
                RejectReason.BAD_CRC,
                f"{self.codec.name}: CRC 0x{word & 0xFF:02X}, expected "
                f"0x{e2e.e2e_crc_of_word(self._id_state, word):02X}",
            )
        if self._check_j1939:
            return self._verify_checksum(word, msg.arbitration_id)
        return word

    def _verify_checksum(self, word: int, arbitration_id: int) -> int | Rejected:
        # Over the ID as received: a J1939 message may come from any source address.
        shift = self._checksum_shift
        found = (word >> shift) & 0xF
        id_sum = sum((arbitration_id & 0xFFFFFFFF).to_bytes(4, "little"))
        expected = e2e.j1939_checksum(id_sum, word & ~(0xF << shift), self._length)
        if found != expected:
            return Rejected(RejectReason.BAD_CRC,
                            f"{self.codec.name}: checksum {found}, expected {expected}")
        return word

    def _check(self, msg: can.Message, time_s: float) -> int | Rejected:
        """DLC, CRC and alive-counter checks; the payload as a little-endian int if they pass."""
        word = self._verify(msg)
        if type(word) is not int:
            return word
        if self._check_counter:
            counter = (word >> self._counter_shift) & self._counter_mask
            last_time_s = self._last_time_s
            previous = self._last_counter
            self._last_counter = counter
            self._last_time_s = time_s
            if last_time_s is not None and time_s - last_time_s <= self.timeout_s:
                step = (counter - previous) & self._counter_mask
                if step == 0:
                    return Rejected(
                        RejectReason.REPEATED_COUNTER,
                        f"{self.codec.name}: alive counter {counter} repeated",
                    )
                if step > self.max_counter_jump:
                    return Rejected(
                        RejectReason.COUNTER_JUMP,
                        f"{self.codec.name}: alive counter {previous} -> {counter} "
                        f"(+{step} > {self.max_counter_jump})",
                    )
        self._last_frame = msg
        return word

    def _big(self, word: int) -> int:
        # Motorola signals read the payload as a big-endian integer.
        return int.from_bytes(word.to_bytes(self._length, "little"), "big") if self._has_big else 0

    @overload
    def accept(self, msg: can.Message, time_s: float) -> Accepted | Rejected: ...

    @overload
    def accept(self, msg: can.Message, time_s: float, *,
               named: Literal[True]) -> Accepted | Rejected: ...

    @overload
    def accept(self, msg: can.Message, time_s: float, *,
               named: Literal[False]) -> tuple[float, ...] | Rejected: ...

    def accept(self, msg: can.Message, time_s: float, *,
               named: bool = True) -> Accepted | tuple[float, ...] | Rejected:
        """Check and decode ``msg`` seen at ``time_s`` (s, the shell's clock).

        ``named`` (default): an :class:`Accepted` with the values by role and the alive
        counter. ``named=False``: the values alone, in :attr:`roles` order, no dict built (the
        ports' per-frame path). A failed check is a :class:`Rejected` either way.
        """
        word = self._check(msg, time_s)
        if type(word) is not int:
            return word  # type: ignore[return-value]  # a Rejected
        big = self._big(word) if self._has_big else 0
        result: Accepted | tuple[float, ...]
        if named:
            values = self._decode(word, big)
            if type(values) is int:
                return self._out_of_range(values, word, big)
            result = Accepted(values, (word >> self._counter_shift) & self._counter_mask)
        else:
            ordered = self._decode_tuple(word, big)
            if type(ordered) is int:
                return self._out_of_range(ordered, word, big)
            result = ordered
        if self.readings:  # only a message with such readings looks at them
            self._classify_readings(result, msg)
        return result

    def _classify_readings(self, result: Accepted | tuple[float, ...],
                           msg: can.Message) -> None:
        # A message with readings that may be invalid one by one (J1939 pressures): each NaN
        # among them classified and counted; the verdict on the frame is unchanged.
        faults: dict[int, ReadingFault] | None = None
        for index in self.readings:
            value = (result.values[self.roles[index]] if isinstance(result, Accepted)
                     else result[index])
            if value != value:
                if faults is None:
                    faults = {}
                faults[index] = fault = self._reading_fault(index, msg)
                self.reading_faults[fault.value] += 1
        self.last_faults = faults

    def _reading_fault(self, index: int, msg: can.Message) -> ReadingFault:
        sig = self._bindings[index].signal
        word = int.from_bytes(msg.data, "little")
        raw = ((word if sig.little_endian else self._big(word)) >> sig.shift) & sig.mask
        return reading_fault(raw, sig)

    def rehearse(self) -> int:
        """Check (DLC, CRC) and decode the last accepted frame again, changing nothing.

        The live loop calls this shortly before a deadline so that the code and tables the
        next frame needs are in the CPU caches (``runtime.warm_up_us``). No counter, no alive
        counter and no stored value changes. Returns the number of values decoded (0 if no
        frame has passed yet, or the payload decodes out of range).
        """
        frame = self._last_frame
        if frame is None:
            return 0
        word = self._verify(frame)
        if type(word) is not int:
            return 0
        values = self._decode_tuple(word, self._big(word) if self._has_big else 0)
        if type(values) is int:
            return 0
        return len(values)

