"""What a frame source hands the offline replay engine: blocks of cycles and what they need.

The engine (:class:`cps_controller.replay.offline.OfflineReplay`) owns the cycle loop; a
:class:`CycleSource` owns the reading: it finds the cycle grid's origin, decides which cycles
run and which frames each one sees, and delivers them as :class:`CycleBlock` objects. Two
sources exist, one per way of reading (as python-can's ``LogReader`` picks a reader by suffix
behind one interface): :class:`~cps_controller.replay.frame_source.MessageSource` frame by
frame from any python-can reader, :class:`~cps_controller.replay.batch_source.BatchSource` in
numpy batches from the native BLF reader. Both follow the rules stated here, and a test runs
both over the same logs and demands identical results.

The grid: the origin is the timestamp of the first recorded controller output frame among
the first :data:`ORIGIN_SEARCH_FRAMES` frames (so re-run cycle indices, and with them the
dither phase, line up with the recorded run), else the first frame's. Cycle ``k`` runs at
``t_k = origin + k * period``; a frame stamped ``t`` is seen by the first cycle whose deadline
``t_k + TIMESTAMP_TOLERANCE_S`` is not before ``t`` (the tolerance absorbs the formats'
timestamp quantisation). A frame more than ``max_gap_s`` after the current cycle ends the grid
there: that cycle runs, the cycles of the gap are skipped (a warning says how many) and the
frame history of the invariant checker restarts.

Channels: a replay takes the frames of one CAN channel (as python-can numbers it: ASC and
BLF channel 1 is ``0``, candump's ``can0`` stays ``can0``). With ``channel`` given, frames of
other channels are skipped before any rule here sees them (counted by channel in the result's
``channels``; frame indices then count the chosen channel's frames); without it, a second
channel is an error (:class:`~cps_controller.replay.sources.LogChannelError`, after the rest
of the log was counted by channel) rather than two buses mixed into one.

Recording gaps: a span of more than ``recording_gap_s`` without any usable frame is the log's
own fault (the recorder lost frames or paused), not the controller's. It is noted in the
result (:func:`note_recording_gap`: the frame after it, where it starts, how long it is) and
the invariant checker's frame history restarts at that frame's position; the cycles of the
gap still run (shorter than ``max_gap_s``), on the inputs the port last had.

Timestamps a source cannot use: a frame stamped NaN or infinite, negative, after
:data:`MAX_TIMESTAMP_S` (year 2286: no clock of a recording), or more than
:data:`BACKWARDS_TOLERANCE_S` before the latest frame read so far is skipped - it runs no
cycle, feeds nothing and counts in no other total - and counted in the result's ``unusable``
by reason (``timestamp_not_finite``, ``timestamp_negative``, ``timestamp_too_large``,
``timestamp_backwards``; the first :data:`MAX_UNUSABLE_EXAMPLES` with their frame index and,
for text logs, line). A frame less than that before the latest is used: it goes to the open
cycle, as merged recordings of several interfaces are slightly out of order. The origin is
taken among usable frames only; when none of the first :data:`ORIGIN_SEARCH_FRAMES` is
usable, the first usable frame after them is the origin.

Positions: in a block of ``n`` cycles, position ``j < n`` is "before cycle ``ks[j]``" and
position ``n`` is "after the block's last cycle" (frames read after it, before the next block
or the end of the log). Not real-time safe (file reading); used by offline replay only.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from typing import Any, Final, NamedTuple

from cps_controller.canio.contract import Contract
from cps_controller.cycle.protocols import InputPortLike
from cps_controller.replay.result import OfflineResult

TIMESTAMP_TOLERANCE_S: Final = 1e-6
ORIGIN_SEARCH_FRAMES: Final = 20_000  # frames buffered while looking for a recorded output
DEFAULT_MAX_GAP_S: Final = 60.0
MAX_TIMESTAMP_S: Final = 1e10  # s since the epoch (year 2286); later is no recording's clock
BACKWARDS_TOLERANCE_S: Final = 1.0  # out-of-order frames within this are used, not skipped
MAX_UNUSABLE_EXAMPLES: Final = 10
MAX_RECORDING_GAPS: Final = 20  # listed one by one; all are counted

Currents = tuple[float, float, float, float]


class RecordedCurrents(NamedTuple):
    """A recorded ``CPS_ValveCurrents`` frame (decoded and accepted) of ``cycle``."""

    cycle: int
    currents_ma: Currents


class RecordedStatus(NamedTuple):
    """A recorded ``CPS_Status`` frame (decoded and accepted) of ``cycle``.

    ``fresh``: the cycle is not yet run where the frame is read, so the re-run's status grid
    follows it there; ``overruns`` (count, >= 0) go into the re-run's status frames from then.
    """

    cycle: int
    state: int
    fault_flags: int
    overruns: int
    fresh: bool


Recorded = RecordedCurrents | RecordedStatus


@dataclass(slots=True)
class CycleBlock:
    """Consecutive re-run cycles (a gap may skip grid cycles between two) and their needs.

    ``ks`` and ``t_ks`` are the cycles' indices and times (s, log clock). The lists below hold
    one entry per position (``n + 1`` entries). ``inputs``: None, or an input-port update that
    ``apply`` puts into the port there. ``statuses``: the recorded status frames read there
    (None: none), which steer the re-run's status grid. ``recorded``: every recorded output
    read there for ``--compare`` (None: none), in file order; without ``--compare`` the
    recorded currents are left out. ``resyncs`` are the positions at which the invariant
    checker's frame history restarts (after a skipped gap).
    """

    ks: list[int]
    t_ks: list[float]
    inputs: list[Any]
    apply: Callable[[Any], None]
    statuses: list[list[RecordedStatus] | None]
    recorded: list[list[Recorded] | None]
    resyncs: frozenset[int]


@dataclass(frozen=True, slots=True)
class SourceContext:
    """What a source needs from the replay: the grid, the contract and the input port.

    ``ids`` maps the contract's frame keys to ``(group, message name)``; recorded currents are
    decoded only with ``compare``; ``recording_gap_s`` (s) is the longest frame-free span
    that is not a recording gap; ``channel`` the CAN channel to take (None: the log's only
    one); ``port`` is the engine's input port (the per-frame source
    feeds it, the batch source loads it).
    """

    period_s: float
    max_gap_s: float
    compare: bool
    contract: Contract
    port: InputPortLike
    ids: dict[int, tuple[str, str]]
    recording_gap_s: float = math.inf
    channel: str | None = None


class CycleSource(ABC):
    """A recorded log as blocks of cycles (see the module docstring for the rules).

    ``reader`` names the source in the replay summary. :meth:`blocks` fills the result's
    reading facts as it goes (``frames_read``, ``frames_by_kind``, ``contract_frames``,
    ``rejections`` of unknown IDs and recorded outputs, ``origin_s``, first and last frame,
    warnings). A reading error (:class:`~cps_controller.replay.sources.LogReadError`) is
    raised after the block of the cycles before it was delivered.
    """

    reader: str = "unknown"

    @abstractmethod
    def blocks(self, context: SourceContext, result: OfflineResult) -> Iterator[CycleBlock]:
        """The log's cycles, block by block, once."""

    def close(self) -> None:  # noqa: B027 - optional: sources without a file keep nothing open
        """Release the log (idempotent)."""


def frame_ids(contract: Contract) -> dict[int, tuple[str, str]]:
    """The contract's frame keys (``canio.ids``: an 11-bit ID as is, a 29-bit one flagged)
    -> ``(group, message name)``."""
    return {key: (str(group), str(codec.name))
            for key, (group, codec) in contract.messages_by_key().items()}


def currents_of(values: Mapping[str, float]) -> Currents:
    """The four currents (mA) of decoded ``CPS_ValveCurrents`` values by role (NaN if one is
    missing)."""
    nan = math.nan
    return (values.get("current_pa", nan), values.get("current_at", nan),
            values.get("current_pb", nan), values.get("current_bt", nan))


def no_output_warning(frames: int) -> str:
    """The warning when no recorded output was found within the origin search."""
    return (f"no recorded controller output in the first {frames} frames: the cycle grid "
            "starts at the first frame")


def gap_warning(gap_s: float, frame_index: int, skipped: int) -> str:
    """The warning for a skipped gap of ``gap_s`` (s) before frame ``frame_index``."""
    return f"gap of {gap_s:.3f} s before frame {frame_index}: skipped {skipped} cycles"


def timestamp_fault(t: float, latest: float) -> str | None:
    """Why a frame stamped ``t`` (s) cannot be used after frames up to ``latest`` (s; -inf
    before the first usable one), or None when it can."""
    if not math.isfinite(t):
        return "timestamp_not_finite"
    if t < 0.0:
        return "timestamp_negative"
    if t > MAX_TIMESTAMP_S:
        return "timestamp_too_large"
    if t < latest - BACKWARDS_TOLERANCE_S:
        return "timestamp_backwards"
    return None


def usable_timestamp(t: float, latest: float) -> bool:
    """Whether a frame stamped ``t`` (s) can be used after frames up to ``latest`` (s)."""
    return 0.0 <= t <= MAX_TIMESTAMP_S and not t < latest - BACKWARDS_TOLERANCE_S


def note_unusable(result: OfflineResult, reason: str, frame_index: int, line: int | None,
                  t: float, latest: float) -> None:
    """Count a frame skipped for ``reason`` (one of :func:`timestamp_fault`'s) and keep the
    first few as examples: frame index, the line for text logs, the timestamp."""
    result.unusable[reason] += 1
    if len(result.unusable_examples) >= MAX_UNUSABLE_EXAMPLES:
        return
    where = f"frame {frame_index}" + ("" if line is None else f" (line {line})")
    detail = f"timestamp {t!r} s"
    if reason == "timestamp_backwards":
        detail += f", {latest - t:.6f} s before the latest frame ({latest!r} s)"
    result.unusable_examples.append(f"{where}: {reason}: {detail}")


def note_recording_gap(result: OfflineResult, frame_index: int, from_s: float,
                       to_s: float) -> None:
    """A recording gap: no usable frame from ``from_s`` until frame ``frame_index`` at
    ``to_s`` (s, log clock). Counted, the longest kept, the first few listed."""
    length_s = to_s - from_s
    result.recording_gap_count += 1
    result.longest_recording_gap_s = max(result.longest_recording_gap_s, length_s)
    if len(result.recording_gaps) < MAX_RECORDING_GAPS:
        result.recording_gaps.append((frame_index, from_s, length_s))


def channel_value(channel: str) -> int | str:
    """A ``--channel`` text as python-can's readers give ``msg.channel``: digits as an int
    (ASC, BLF, TRC, candump ``1``), anything else as the text (candump ``can0``)."""
    text = channel.strip()
    return int(text) if text.isdigit() else text
