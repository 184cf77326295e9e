"""Offline, deterministic re-run of the control core over a recorded log.

The log's timestamps are the clock. The cycle grid's origin is the timestamp of the first
recorded controller output frame if the log has one (so the re-run's cycle indices, and with
them the dither phase, line up with the recorded run), else the first frame's. Cycle ``k`` at
``t_k = origin + k * period`` consumes every input frame stamped ``<= t_k + 1 us`` (tolerance
for the formats' timestamp quantisation), each fed with its own log timestamp, then steps the
core and writes ``CPS_ValveCurrents`` (every cycle) and ``CPS_Status`` stamped ``t_k``.

Frames are classified once by ID: the contract's input groups go to the input port; the
controller's own output groups (found in the log) are never fed back, they are decoded for
``--compare``; everything else is counted by kind (error, remote, FD, extended, unknown ID).
No exception escapes a cycle: faults are flags and counters. Reading errors end the replay with
:class:`~cps_controller.replay.sources.LogReadError` after the output so far was written.
Every re-run cycle passes the safety invariant checker
(:mod:`cps_controller.cycle.invariants`, built from the controller's ``cfg``); violations are
counted in the result and, with ``strict_invariants``, raise
:class:`~cps_controller.errors.InvariantViolation` after the run.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any, Final

import can

from cps_controller.canio.contract import Contract
from cps_controller.config import CpsConfig
from cps_controller.cycle.invariants import InvariantChecker
from cps_controller.cycle.protocols import (
    ControllerLike,
    InputPortLike,
    OutputPortLike,
    ReceiverLike,
)
from cps_controller.cycle.schedule import status_due
from cps_controller.errors import InvariantViolation
from cps_controller.replay.compare import Comparator, CompareResult

TIMESTAMP_TOLERANCE_S: Final = 1e-6
ORIGIN_SEARCH_FRAMES: Final = 20_000  # frames buffered while looking for a recorded output
DEFAULT_MAX_GAP_S: Final = 60.0
INPUT_GROUPS: Final = ("joystick", "chamber", "supply", "position")
OUTPUT_GROUPS: Final = ("currents", "status")

_INPUT, _CURRENTS, _STATUS = 0, 1, 2


@dataclass
class ReplayParts:
    """Everything a replay wires together; :func:`cps_controller.replay.build.build_parts`
    builds them from a configuration, tests may pass stand-ins.

    ``ids`` maps an 11-bit ID to ``(group, message name)`` for the contract's messages;
    ``receiver(group)`` makes a fresh decoder for a group (recorded and re-run outputs).
    ``cfg`` enables the safety invariant checker on every re-run cycle (None: no checker).
    ``contract`` (with the contract's own ports) lets a replay take the batch path
    (:mod:`cps_controller.replay.batched`).
    """

    period_s: float
    status_period_s: float
    controller: ControllerLike[Any]
    input_port: InputPortLike
    output_port: OutputPortLike
    ids: dict[int, tuple[str, str]]
    receiver: Callable[[str], ReceiverLike]
    port_counters: Callable[[], dict[str, int]] = dict
    cfg: CpsConfig | None = None
    contract: Contract | None = None


@dataclass
class OfflineResult:
    """Facts of one offline run (the summary is built from this)."""

    frames_read: int = 0
    frames_by_kind: Counter[str] = field(default_factory=Counter)
    contract_frames: Counter[str] = field(default_factory=Counter)
    rejections: Counter[str] = field(default_factory=Counter)
    cycles: int = 0
    first_cycle: int = 0
    origin_s: float | None = None
    first_frame_s: float | None = None
    last_frame_s: float | None = None
    states_sequence: list[tuple[float, str]] = field(default_factory=list)
    states_changes_dropped: int = 0
    faults_seen: int = 0
    frames_written: int = 0
    warnings: list[str] = field(default_factory=list)
    compare: CompareResult | None = None
    wall_time_s: float = 0.0
    invariant_violations: int = 0
    invariant_examples: list[dict[str, object]] = field(default_factory=list)

    @property
    def span_s(self) -> float:
        if self.first_frame_s is None or self.last_frame_s is None:
            return 0.0
        return max(0.0, self.last_frame_s - self.first_frame_s)


MAX_STATE_CHANGES: Final = 1000  # the summary lists this many, then counts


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


def _currents_of(values: dict[str, float]) -> tuple[float, float, float, float]:
    nan = float("nan")
    return (values.get("current_pa", nan), values.get("current_at", nan),
            values.get("current_pb", nan), values.get("current_bt", nan))


class OfflineReplay:
    """Runs the core over a frame stream; ``run(frames, write)`` -> :class:`OfflineResult`.

    ``write`` receives every output frame in order; ``progress(time_s)`` is called every few
    thousand cycles with the log time reached; ``clock`` measures wall time (injectable).
    """

    def __init__(self, parts: ReplayParts, *, compare: bool = False,
                 max_gap_s: float = DEFAULT_MAX_GAP_S,
                 progress: Callable[[float], None] | None = None,
                 clock: Callable[[], float] = time.perf_counter,
                 strict_invariants: bool = False) -> None:
        self.parts = parts
        self.strict_invariants = strict_invariants
        cfg = parts.cfg
        self.checker: InvariantChecker | None = None
        if cfg is not None:
            outputs = {frame_id: group for frame_id, (group, _name) in parts.ids.items()
                       if group in OUTPUT_GROUPS}
            status_ids = [i for i, g in outputs.items() if g == "status"]
            self.checker = InvariantChecker(cfg, outputs, status_ids[0] if status_ids else None)
        self.compare = compare
        self.max_gap_s = max_gap_s
        self._progress = progress
        self._clock = clock
        self._code: dict[int, int] = {}
        for frame_id, (group, _name) in parts.ids.items():
            # Every input group goes to the port, the position too (Inputs carries it), as
            # live; the fast path (fast.py) feeds the same groups.
            if group in INPUT_GROUPS:
                self._code[frame_id] = _INPUT
            elif group == "currents":
                self._code[frame_id] = _CURRENTS
            elif group == "status":
                self._code[frame_id] = _STATUS

    # --- origin -----------------------------------------------------------------------------

    def _find_origin(self, frames: Iterator[can.Message],
                     result: OfflineResult) -> tuple[list[can.Message], float | None]:
        """Buffer frames until the first recorded output frame (or the search limit)."""
        buffered: list[can.Message] = []
        code = self._code
        for msg in frames:
            buffered.append(msg)
            if (not msg.is_error_frame and not msg.is_remote_frame and not msg.is_fd
                    and not msg.is_extended_id
                    and code.get(msg.arbitration_id, _INPUT) in (_CURRENTS, _STATUS)):
                return buffered, float(msg.timestamp)
            if len(buffered) >= ORIGIN_SEARCH_FRAMES:
                break
        if buffered:
            result.warnings.append(
                "no recorded controller output in the first "
                f"{len(buffered)} frames: the cycle grid starts at the first frame")
            return buffered, float(buffered[0].timestamp)
        return buffered, None

    # --- run --------------------------------------------------------------------------------

    def run(self, frames: Iterable[can.Message],
            write: Callable[[can.Message], None]) -> OfflineResult:
        """Replay ``frames``; on a reading error the partial result is in ``self.result``."""
        return self._execute(lambda result: self._run(iter(frames), write, result))

    def _execute(self, body: Callable[[OfflineResult], None]) -> OfflineResult:
        """Run ``body`` on a fresh result; counters, comparison, wall time and invariant
        violations are filled in also when ``body`` raises (a reading error)."""
        start_wall = self._clock()
        result = OfflineResult()
        self.result = result
        try:
            body(result)
        finally:
            result.rejections.update(self.parts.port_counters())
            if self._comparator is not None:
                result.compare = self._comparator.result()
            result.wall_time_s = self._clock() - start_wall
            checker = self.checker
            if checker is not None and checker.violation_count:
                result.invariant_violations = checker.violation_count
                result.invariant_examples = list(checker.examples)
                result.warnings.append(
                    f"{checker.violation_count} safety invariant violations "
                    f"({', '.join(sorted(checker.by_rule))}); first: {checker.examples[0]}")
        if self.strict_invariants and result.invariant_violations:
            raise InvariantViolation(
                f"replay: {result.invariant_violations} safety invariant violations; "
                f"first: {result.invariant_examples[0]}")
        return result

    _comparator: Comparator | None = None

    def _run(self, frames: Iterator[can.Message], write: Callable[[can.Message], None],
             result: OfflineResult) -> None:
        parts = self.parts
        comparator = Comparator() if self.compare else None
        self._comparator = comparator
        buffered, origin = self._find_origin(frames, result)
        if origin is None:
            return
        result.origin_s = origin
        period_s = parts.period_s
        period_ns = round(period_s * 1e9)
        status_period_ns = round(parts.status_period_s * 1e9)
        tolerance = TIMESTAMP_TOLERANCE_S
        controller = parts.controller
        port = parts.input_port
        out_port = parts.output_port
        feed = port.feed
        snapshot = port.snapshot
        step = controller.step
        code_of = self._code.get
        ids = parts.ids
        kinds = result.frames_by_kind
        contract_frames = result.contract_frames
        rejections = result.rejections
        rec_currents = parts.receiver("currents")
        rec_status = parts.receiver("status")
        own_currents = parts.receiver("currents") if comparator else None
        state = controller.initial_state()
        last_state: Any = None
        faults_seen = 0
        states = result.states_sequence
        k = 0
        t_k = origin
        deadline = t_k + tolerance
        overruns = 0
        recorded_status_seen = False
        recorded_status_cycles: set[int] = set()
        progress = self._progress
        first_frame_s: float | None = None
        last_frame_s = origin
        n_read = 0
        checker = self.checker

        def run_cycle() -> None:
            nonlocal state, last_state, faults_seen
            inputs = snapshot(k, t_k)
            step_result = step(state, inputs)
            state = step_result.state
            outputs = step_result.outputs
            frame = out_port.currents_frame(outputs, t_k)
            write(frame)
            if checker is not None:
                checker.check(k, inputs, outputs)
                checker.check_frame(k, frame)
            if recorded_status_seen:
                # Follow the recording's status grid, whatever rule produced it.
                send_status = k in recorded_status_cycles
                recorded_status_cycles.discard(k)
            else:
                send_status = status_due(k, period_ns, status_period_ns)
            if send_status:
                status = out_port.status_frame(outputs, overruns, t_k)
                write(status)
                if checker is not None:
                    checker.check_frame(k, status)
            faults_seen |= outputs.fault_flags
            if outputs.state != last_state:
                last_state = outputs.state
                if len(states) < MAX_STATE_CHANGES:
                    states.append((round(t_k - origin, 9), _state_label(outputs.state)))
                else:
                    result.states_changes_dropped += 1
            if comparator is not None and own_currents is not None:
                decoded = own_currents.accept(frame, t_k)
                values = getattr(decoded, "values", None)
                comparator.rerun(k, t_k, _currents_of(values) if values is not None else None,
                                 int(outputs.state), int(outputs.fault_flags) & 0xFFFF)

        def chain() -> Iterator[can.Message]:
            yield from buffered
            yield from frames

        cycles_run = 0
        try:
            for msg in chain():
                n_read += 1
                t = float(msg.timestamp)
                if first_frame_s is None:
                    first_frame_s = t
                if t > last_frame_s:
                    last_frame_s = t
                # Run every cycle that is due before this frame.
                if t > deadline:
                    if t - t_k > self.max_gap_s:
                        run_cycle()
                        cycles_run += 1
                        skip_to = int((t - origin) / period_s)
                        result.warnings.append(
                            f"gap of {t - t_k:.3f} s before frame {n_read - 1}: skipped "
                            f"{skip_to - k - 1} cycles")
                        k = skip_to
                        t_k = origin + k * period_s
                        if checker is not None:
                            checker.resync()
                        deadline = t_k + tolerance
                    while t > deadline:
                        run_cycle()
                        cycles_run += 1
                        k += 1
                        t_k = origin + k * period_s
                        deadline = t_k + tolerance
                        if progress is not None and not cycles_run & 0xFFF:
                            progress(t_k - origin)
                if msg.is_error_frame or msg.is_remote_frame or msg.is_fd or msg.is_extended_id:
                    kinds[frame_kind(msg)] += 1
                    continue
                kinds["standard"] += 1
                frame_id = msg.arbitration_id
                code = code_of(frame_id)
                if code is None:
                    rejections["unknown_id"] += 1
                    continue
                contract_frames[ids[frame_id][1]] += 1
                if code == _INPUT:
                    feed(msg, t)
                    continue
                # The controller's own outputs: never inputs; decoded for --compare.
                if code == _CURRENTS:
                    if comparator is None:
                        continue
                    accepted = rec_currents.accept(msg, t)
                    values = getattr(accepted, "values", None)
                    if values is None:
                        rejections["recorded_currents_" + str(accepted.reason)] += 1
                    else:
                        comparator.recorded_currents(round((t - origin) / period_s),
                                                     _currents_of(values))
                else:
                    accepted = rec_status.accept(msg, t)
                    values = getattr(accepted, "values", None)
                    if values is None:
                        rejections["recorded_status_" + str(accepted.reason)] += 1
                    else:
                        recorded_status_seen = True
                        status_cycle = round((t - origin) / period_s)
                        if status_cycle >= k:
                            recorded_status_cycles.add(status_cycle)
                        overruns = max(0, _as_int(values.get("overruns", 0)))
                        if comparator is not None:
                            comparator.recorded_status(status_cycle,
                                                       _as_int(values.get("state", -1)),
                                                       _as_int(values.get("fault_flags", 0)))
            # The last cycle that any frame belongs to.
            while t_k <= last_frame_s + tolerance:
                run_cycle()
                cycles_run += 1
                k += 1
                t_k = origin + k * period_s
        finally:
            # Also when a read fails midway: the summary tells what was done.
            result.frames_read = n_read
            result.cycles = cycles_run
            result.first_frame_s = first_frame_s
            result.last_frame_s = last_frame_s
            result.faults_seen = faults_seen


def _state_label(state: Any) -> str:
    name = getattr(state, "name", None)
    return str(name) if name is not None else str(state)
