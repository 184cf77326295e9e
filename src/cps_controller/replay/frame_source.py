"""The per-frame cycle source: ``can.Message`` objects from any python-can reader, one by one.

:class:`MessageSource` walks the frames in file order and applies the rules of
:mod:`cps_controller.replay.blocks` frame by frame: it closes every cycle whose deadline lies
before the frame, then files the frame at the open position. Frames of the contract's input
groups become that position's input-port update (the engine feeds them to the port with
:meth:`~cps_controller.canio.port.InputPort.feed`, each with its own log timestamp, so the
port's receivers check them as live); the controller's own output groups are never fed back:
they are decoded here for the recorded status grid and ``--compare``; everything else is
counted by kind (error, remote, FD, extended, unknown ID). Works with any input port that has
``feed`` and any DBC. Not real-time safe (file reading).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator
from itertools import chain
from typing import Any, Final

import can

from cps_controller.canio.contract import OUTPUT_GROUPS
from cps_controller.canio.ids import FrameMatcher
from cps_controller.cycle.protocols import InputPortLike
from cps_controller.replay.blocks import (
    ORIGIN_SEARCH_FRAMES,
    TIMESTAMP_TOLERANCE_S,
    CycleBlock,
    CycleSource,
    Recorded,
    RecordedCurrents,
    RecordedStatus,
    SourceContext,
    currents_of,
    gap_warning,
    no_output_warning,
)
from cps_controller.replay.result import OfflineResult
from cps_controller.replay.sources import LogReadError, LogSource

BLOCK_CYCLES: Final = 4096  # cycles handed to the engine at once

_INPUT, _CURRENTS, _STATUS = 0, 1, 2
Fed = list[tuple[can.Message, float]]


def frame_kind(msg: can.Message) -> str:
    """The kind of a frame for counting: error, remote, fd, extended or standard."""
    if msg.is_error_frame:
        return "error"
    if msg.is_remote_frame:
        return "remote"
    if msg.is_fd:
        return "fd"
    if msg.is_extended_id:
        return "extended"
    return "standard"


def _as_int(value: Any) -> int:
    raw = getattr(value, "value", value)  # cantools NamedSignalValue
    try:
        return int(raw)
    except (TypeError, ValueError, OverflowError):
        return -1


def feeder(port: InputPortLike) -> Callable[[Fed], None]:
    """The engine's way to put one position's frames into ``port``: feed each, in order."""
    feed = port.feed

    def feed_all(frames: Fed) -> None:
        for msg, time_s in frames:
            feed(msg, time_s)

    return feed_all


class MessageSource(CycleSource):
    """Blocks of cycles from a stream of ``can.Message`` objects (any python-can reader).

    ``log`` is the :class:`~cps_controller.replay.sources.LogSource` the frames come from
    when there is one (closed by :meth:`close`).
    """

    reader = "python-can"

    def __init__(self, frames: Iterable[can.Message], log: LogSource | None = None, *,
                 block_cycles: int = BLOCK_CYCLES) -> None:
        self._frames = frames
        self.log = log
        self.block_cycles = max(1, block_cycles)

    def close(self) -> None:
        if self.log is not None:
            self.log.close()

    def blocks(self, context: SourceContext, result: OfflineResult) -> Iterator[CycleBlock]:
        code: dict[int, int] = {}
        for frame_id, (group, _name) in context.ids.items():
            # Every input group goes to the port, the position too (Inputs carries it), as live.
            if group not in OUTPUT_GROUPS:
                code[frame_id] = _INPUT
            elif group == "currents":
                code[frame_id] = _CURRENTS
            else:
                code[frame_id] = _STATUS
        frames = iter(self._frames)
        buffered, origin = _find_origin(frames, code, result, context.contract.matcher)
        if origin is None:
            return
        result.origin_s = origin
        walk = _Walk(context, code, result, origin, self.block_cycles)
        yield from walk.run(chain(buffered, frames), float(buffered[0].timestamp))


def _find_origin(frames: Iterator[can.Message], code: dict[int, int],
                 result: OfflineResult,
                 matcher: FrameMatcher) -> tuple[list[can.Message], float | None]:
    """Buffer frames until the first recorded output frame (or the search limit)."""
    buffered: list[can.Message] = []
    for msg in frames:
        buffered.append(msg)
        if msg.is_error_frame or msg.is_remote_frame or msg.is_fd:
            pass
        else:
            key = matcher.key_of(msg.arbitration_id, msg.is_extended_id)
            if key is not None and code.get(key, _INPUT) in (_CURRENTS, _STATUS):
                return buffered, float(msg.timestamp)
        if len(buffered) >= ORIGIN_SEARCH_FRAMES:
            break
    if buffered:
        result.warnings.append(no_output_warning(len(buffered)))
        return buffered, float(buffered[0].timestamp)
    return buffered, None


class _Walk:
    """One pass over the frames: the grid position and the block being filled."""

    def __init__(self, context: SourceContext, code: dict[int, int],
                 result: OfflineResult, origin: float, block_cycles: int) -> None:
        self.context = context
        self.code = code
        self.result = result
        self.origin = origin
        self.block_cycles = block_cycles
        self.apply = feeder(context.port)
        self.rec_currents = context.contract.receiver("currents")
        self.rec_status = context.contract.receiver("status")
        self._new_block()

    def _new_block(self) -> None:
        self.ks: list[int] = []
        self.t_ks: list[float] = []
        self.inputs: list[Fed | None] = []
        self.statuses: list[list[RecordedStatus] | None] = []
        self.recorded: list[list[Recorded] | None] = []
        self.resyncs: set[int] = set()

    def _close(self, k: int, t_k: float, fed: Fed | None, status: list[RecordedStatus] | None,
               got: list[Recorded] | None) -> None:
        """Cycle ``k`` at ``t_k`` closes: what was filed at the open position goes before it."""
        self.ks.append(k)
        self.t_ks.append(t_k)
        self.inputs.append(fed)
        self.statuses.append(status)
        self.recorded.append(got)

    def _block(self, fed: Fed | None, status: list[RecordedStatus] | None,
               got: list[Recorded] | None, n_read: int, first_frame_s: float | None,
               last_frame_s: float) -> CycleBlock:
        """The block so far, with ``fed``/``status``/``got`` at its last position; the facts
        read so far go into the result."""
        result = self.result
        result.frames_read = n_read
        result.first_frame_s = first_frame_s
        result.last_frame_s = last_frame_s
        block = CycleBlock(self.ks, self.t_ks, [*self.inputs, fed], self.apply,
                           [*self.statuses, status], [*self.recorded, got],
                           frozenset(self.resyncs))
        self._new_block()
        return block

    def _skip(self, t: float, k: int, t_k: float, frame_index: int) -> tuple[int, float]:
        """A frame at ``t`` more than ``max_gap_s`` after cycle ``k`` (just closed): the grid
        jumps to the frame's cycle, the checker resyncs there. Returns the new ``k, t_k``."""
        origin, period_s = self.origin, self.context.period_s
        skip_to = int((t - origin) / period_s)
        self.result.warnings.append(gap_warning(t - t_k, frame_index, skip_to - k - 1))
        self.resyncs.add(len(self.ks))
        return skip_to, origin + skip_to * period_s

    def _recorded(self, code: int, msg: can.Message, t: float, k: int) -> Recorded | None:
        """A recorded output frame of the controller, decoded (None if rejected or not
        needed); rejections are counted as ``recorded_<group>_<reason>``."""
        context, rejections = self.context, self.result.rejections
        cycle = round((t - self.origin) / context.period_s)
        if code == _CURRENTS:
            if not context.compare:
                return None
            accepted = self.rec_currents.accept(msg, t)
            values = getattr(accepted, "values", None)
            if values is None:
                rejections["recorded_currents_" + str(accepted.reason)] += 1  # type: ignore[union-attr]
                return None
            return RecordedCurrents(cycle, currents_of(values))
        accepted = self.rec_status.accept(msg, t)
        values = getattr(accepted, "values", None)
        if values is None:
            rejections["recorded_status_" + str(accepted.reason)] += 1  # type: ignore[union-attr]
            return None
        return RecordedStatus(cycle, _as_int(values.get("state", -1)),
                              _as_int(values.get("fault_flags", 0)),
                              max(0, _as_int(values.get("overruns", 0))), cycle >= k)

    # One function: the walk keeps its state in locals; an extra call per frame would cost
    # about a tenth of a microsecond on millions of frames.
    def run(self, frames: Iterator[can.Message],
            first_frame_s: float) -> Iterator[CycleBlock]:
        context, result, origin = self.context, self.result, self.origin
        period_s, max_gap_s = context.period_s, context.max_gap_s
        tolerance = TIMESTAMP_TOLERANCE_S
        code_of = self.code.get
        key_of = context.contract.matcher.key_of
        names = context.ids
        kinds, contract_frames = result.frames_by_kind, result.contract_frames
        rejections = result.rejections
        close = self._close
        k = 0
        t_k = origin
        deadline = t_k + tolerance
        # What is filed at the open position: input frames, recorded status, all recorded.
        fed: Fed | None = None
        status: list[RecordedStatus] | None = None
        got: list[Recorded] | None = None
        n_read = 0
        last_frame_s = origin
        try:
            for msg in frames:
                n_read += 1
                t = float(msg.timestamp)
                if t > last_frame_s:
                    last_frame_s = t
                if t > deadline:  # close every cycle that is due before this frame
                    if t - t_k > max_gap_s:
                        close(k, t_k, fed, status, got)
                        fed = status = got = None
                        k, t_k = self._skip(t, k, t_k, n_read - 1)
                        deadline = t_k + tolerance
                    while t > deadline:
                        close(k, t_k, fed, status, got)
                        fed = status = got = None
                        k += 1
                        t_k = origin + k * period_s
                        deadline = t_k + tolerance
                    if len(self.ks) >= self.block_cycles:
                        yield self._block(None, None, None, n_read, first_frame_s, last_frame_s)
                if msg.is_error_frame or msg.is_remote_frame or msg.is_fd or msg.is_extended_id:
                    kinds[frame_kind(msg)] += 1
                    # A 29-bit frame of the contract (exact or J1939 by PGN) goes on.
                    key = (key_of(msg.arbitration_id, True) if not (
                        msg.is_error_frame or msg.is_remote_frame or msg.is_fd) else None)
                    if key is None:
                        continue
                    frame_id = key
                else:
                    kinds["standard"] += 1
                    frame_id = msg.arbitration_id
                code = code_of(frame_id)
                if code is None:
                    rejections["unknown_id"] += 1
                    continue
                contract_frames[names[frame_id][1]] += 1
                if code == _INPUT:
                    if fed is None:
                        fed = [(msg, t)]
                    else:
                        fed.append((msg, t))
                    continue
                event = self._recorded(code, msg, t, k)
                if event is None:
                    continue
                if type(event) is RecordedStatus:
                    if status is None:
                        status = [event]
                    else:
                        status.append(event)
                if context.compare:
                    if got is None:
                        got = [event]
                    else:
                        got.append(event)
        except LogReadError:
            # The cycles closed before the failure run, the frames read since are fed.
            yield self._block(fed, status, got, n_read, first_frame_s, last_frame_s)
            raise
        # The last cycle that any frame belongs to.
        while t_k <= last_frame_s + tolerance:
            close(k, t_k, fed, status, got)
            fed = status = got = None
            k += 1
            t_k = origin + k * period_s
        yield self._block(fed, status, got, n_read, first_frame_s, last_frame_s)
