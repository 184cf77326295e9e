"""Offline replay over frame batches (numpy): the same run as :class:`OfflineReplay`, faster.

:class:`FastOfflineReplay` takes :class:`~cps_controller.replay.blf_batch.FrameBatch` objects
instead of ``can.Message`` objects and produces the same result, cycle by cycle:

* Frames are classified by kind and ID with array operations; the contract's input groups are
  checked and decoded per group at once by :class:`~cps_controller.canio.batch.BatchReceiver`
  (the same checks, order and counter bookkeeping as the port's receivers).
* The cycle in which each frame becomes visible follows the reference loop exactly (a cycle
  runs while a frame is stamped after its deadline; long gaps are skipped the same way), so it
  is computed for a whole batch from the running maximum of the timestamps.
* Per cycle, the accepted values, their times and the rejection flags are put into the real
  :class:`~cps_controller.canio.port.InputPort` and its own :meth:`snapshot` builds the
  ``Inputs``: whatever fields the port derives, the fast path derives the same. What the port
  keeps per slot (decoded tuple or payload word) is probed at set-up by feeding it one frame.
* The core steps once per cycle as always; its outputs are encoded per batch by
  :class:`~cps_controller.canio.batch.BatchSender` and handed to the writer in one call; the
  invariant checker then sees every cycle and every produced frame in the reference order, and
  ``--compare`` sees recorded and re-run frames in the reference interleaving.

:func:`fast_path_unavailable` says why a set of parts cannot take this path (stand-in ports,
an unsupported DBC); the caller then uses :class:`OfflineReplay`.
"""

from __future__ import annotations

import gc
import math
from collections.abc import Iterable, Iterator
from itertools import chain
from typing import Any, Final, Protocol

import numpy as np
import numpy.typing as npt

from cps_controller.canio.batch import REASONS, BatchReceiver, BatchSender, batch_supported
from cps_controller.canio.contract import OUTPUT_GROUPS, Contract
from cps_controller.canio.frame import Frame
from cps_controller.canio.port import InputPort, OutputPort
from cps_controller.replay.blf_batch import KIND_NAMES, STANDARD, FrameBatch
from cps_controller.replay.compare import Comparator
from cps_controller.replay.offline import (
    MAX_STATE_CHANGES,
    ORIGIN_SEARCH_FRAMES,
    TIMESTAMP_TOLERANCE_S,
    OfflineReplay,
    OfflineResult,
    ReplayParts,
    _state_label,
)
from cps_controller.units import KN_TO_N

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
U64 = npt.NDArray[np.uint64]
B = npt.NDArray[np.bool_]

_TUPLE = "tuple"
_PORT_STATE: Final = ("_dispatch", "_latest", "_time_s", "_rejected_since", "_slot_of")


class BatchWriterLike(Protocol):
    def write_batch(self, timestamps_s: F64, arbitration_ids: I64, lengths: I64,
                    words: U64, extended: B) -> None: ...


def _frame_view() -> Frame:
    """One frame object, reused for every produced frame the invariant checker reads
    (timestamp, ID, data). A real :class:`can.Message`: compiled code checks the type."""
    view: Frame = object.__new__(Frame)
    view.timestamp = 0.0
    view.arbitration_id = 0
    view.is_extended_id = False
    view.is_remote_frame = False
    view.is_error_frame = False
    view.channel = None
    view.dlc = 8
    view.data = bytearray(8)
    view.is_fd = False
    view.is_rx = True
    view.bitrate_switch = False
    view.error_state_indicator = False
    return view


def _probe_slots(contract: Contract, port: InputPort) -> dict[str, str] | str:
    """How the port keeps each input slot: feed a fresh port one default frame per group."""
    probe = InputPort(contract)
    modes: dict[str, str] = {}
    for frame_id, (_receiver, slot, group) in probe._dispatch.items():
        frame = contract.sender(group).frame({}, 0.0)
        probe.feed(frame, 0.0)
        stored = probe._latest[slot]
        if type(stored) is tuple:
            modes[group] = _TUPLE
            checked = BatchReceiver(contract, group).check(
                np.zeros(1), np.array([frame.dlc], np.int64), np.array([len(frame.data)],
                                                                        np.int64),
                np.array([int.from_bytes(frame.data, "little")], np.uint64))
            if tuple(checked.values[0].tolist()) != stored:
                return f"batch decoding of {group} differs from the port's"
        else:
            return f"the port keeps {type(stored).__name__} for {group} (0x{frame_id:X})"
    return modes


def fast_path_unavailable(parts: ReplayParts) -> str | None:
    """Why ``parts`` cannot use :class:`FastOfflineReplay` (None: it can)."""
    contract = parts.contract
    if contract is None:
        return "no contract in the replay parts"
    if type(parts.input_port) is not InputPort or type(parts.output_port) is not OutputPort:
        return "the input or output port is not the contract's"
    port = parts.input_port
    if any(not hasattr(port, name) for name in _PORT_STATE):
        return "the input port's per-slot state is not the one the fast path knows"
    for group in contract.groups:
        if not batch_supported(contract, group):
            return f"group {group}: message longer than 8 bytes or signals wider than 52 bits"
    probed = _probe_slots(contract, port)
    if isinstance(probed, str):
        return probed
    return None


class FastOfflineReplay(OfflineReplay):
    """:class:`OfflineReplay` over frame batches; ``run_batches(batches, writer)``."""

    reader_name: Final = "blf_fast"

    def __init__(self, parts: ReplayParts, **kwargs: Any) -> None:
        super().__init__(parts, **kwargs)
        reason = fast_path_unavailable(parts)
        if reason is not None:
            raise ValueError(f"fast replay: {reason}")
        assert parts.contract is not None
        self.contract: Contract = parts.contract
        probed = _probe_slots(self.contract, parts.input_port)  # type: ignore[arg-type]
        assert not isinstance(probed, str)
        self._modes = probed

    def run_batches(self, batches: Iterable[FrameBatch],
                    writer: BatchWriterLike) -> OfflineResult:
        """Replay ``batches``; on a reading error the partial result is in ``self.result``."""
        # The cycle loop allocates a few objects per cycle; with the set-up's objects (DBC,
        # config, modules) in the heap, the collector's full passes would cost a third of the
        # run. Reference counting frees almost everything; _batch collects once per batch.
        collecting = gc.isenabled()
        gc.disable()
        try:
            return self._execute(lambda result: _Run(self, writer, result).run(iter(batches)))
        finally:
            if collecting:
                gc.enable()


class _Run:
    """One fast replay: the state that the reference loop keeps in local variables."""

    def __init__(self, engine: FastOfflineReplay, writer: BatchWriterLike,
                 result: OfflineResult) -> None:
        parts = engine.parts
        contract = engine.contract
        self.engine = engine
        self.writer = writer
        self.result = result
        self.parts = parts
        port = parts.input_port
        assert isinstance(port, InputPort)
        self.port = port
        self.period_s = parts.period_s
        self.period_ns = round(parts.period_s * 1e9)
        self.status_period_ns = round(parts.status_period_s * 1e9)
        self.max_gap_s = engine.max_gap_s
        self.checker = engine.checker
        self.comparator = Comparator() if engine.compare else None
        engine._comparator = self.comparator
        self.modes = engine._modes
        # Frame IDs -> what the reference loop does with them.
        self.names = {frame_id: name for frame_id, (_group, name) in parts.ids.items()}
        # Per port slot: (frame ID, group, batch receiver); what the port held so far.
        self.slots = len(port._latest)
        self.slot_inputs: dict[int, tuple[int, str, BatchReceiver]] = {}
        for frame_id, (_receiver, slot, group) in port._dispatch.items():
            self.slot_inputs[slot] = (frame_id, group, BatchReceiver(contract, group))
        self.carried: list[tuple[Any, Any]] = list(zip(port._latest, port._time_s, strict=True))
        self.pending_rejected: list[bool] = list(port._rejected_since)
        by_group = {group: frame_id for frame_id, (group, _name) in parts.ids.items()}
        self.currents_id = by_group.get("currents")
        self.status_id = by_group.get("status")
        self.output_ids = np.array([by_group[g] for g in OUTPUT_GROUPS if g in by_group],
                                   np.int64)
        self.rec_currents = BatchReceiver(contract, "currents")
        self.rec_status = BatchReceiver(contract, "status")
        self.own_currents = BatchReceiver(contract, "currents")
        self.currents_sender = BatchSender(contract, "currents")
        self.status_sender = BatchSender(contract, "status")
        self.currents_ext = contract.message("currents").is_extended_id
        self.status_ext = contract.message("status").is_extended_id
        self.controller = parts.controller
        self.state = self.controller.initial_state()
        self.last_state: Any = None
        self.faults_seen = 0
        # Cycle grid.
        self.origin = 0.0
        self.k = 0
        self.cycles_run = 0
        self.n_read = 0
        self.first_frame_s: float | None = None
        self.last_frame_s = 0.0
        # Recorded status frames.
        self.status_seen_at: int | None = None  # global cycle position of the first one
        self.status_cycles: set[int] = set()
        self.overruns = 0
        self._overruns_at: I64 | None = None
        # Comparator events fed after the last cycle of a batch wait for the next one.
        self.pending_compare: list[tuple[int, tuple[Any, ...]]] = []

    # --- grid --------------------------------------------------------------------------------

    def t_of(self, k: Any) -> Any:
        return self.origin + k * self.period_s

    def k_required(self, t: F64) -> I64:
        """Smallest cycle whose deadline (t_k + tolerance, as the reference computes it) is
        not before ``t``."""
        tol = TIMESTAMP_TOLERANCE_S
        k = np.ceil((t - tol - self.origin) / self.period_s).astype(np.int64)
        for _ in range(4):
            low = (self.t_of(k) + tol) < t
            if not low.any():
                break
            k[low] += 1
        for _ in range(4):
            high = (self.t_of(k - 1) + tol) >= t
            if not high.any():
                break
            k[high] -= 1
        return k

    def assign(self, t: F64, first_index: int) -> tuple[I64, I64, I64, list[int]]:
        """Run positions for a batch: (cycle ks, fed position per frame, next k per frame,
        resync positions). Frame ``i`` is fed after ``fed[i]`` of the batch's cycles ran."""
        n = t.shape[0]
        fed = np.empty(n, np.int64)
        k_next = np.empty(n, np.int64)
        segments: list[I64] = []
        resyncs: list[int] = []
        base = 0
        start = 0
        tol = TIMESTAMP_TOLERANCE_S
        while start < n:
            part = t[start:]
            k_after = np.maximum.accumulate(np.maximum(self.k_required(part), self.k))
            k_before = np.empty_like(k_after)
            k_before[0] = self.k
            k_before[1:] = k_after[:-1]
            t_before = self.t_of(k_before)
            gaps = (part > t_before + tol) & (part - t_before > self.max_gap_s)
            g = int(np.argmax(gaps)) if bool(gaps.any()) else part.shape[0]
            if g:
                fed[start:start + g] = base + (k_after[:g] - self.k)
                k_next[start:start + g] = k_after[:g]
                k_end = int(k_after[g - 1])
                segments.append(np.arange(self.k, k_end, dtype=np.int64))
                base += k_end - self.k
                self.k = k_end
            if g == part.shape[0]:
                break
            # A gap: the reference runs the current cycle, then jumps to the frame's cycle.
            t_gap = float(part[g])
            t_k = self.t_of(self.k)
            segments.append(np.array([self.k], np.int64))
            base += 1
            skip_to = int((t_gap - self.origin) / self.period_s)
            self.result.warnings.append(
                f"gap of {t_gap - t_k:.3f} s before frame {first_index + start + g}: skipped "
                f"{skip_to - self.k - 1} cycles")
            self.k = skip_to
            resyncs.append(base)
            k_end = max(self.k, int(self.k_required(np.array([t_gap]))[0]))
            segments.append(np.arange(self.k, k_end, dtype=np.int64))
            base += k_end - self.k
            self.k = k_end
            fed[start + g] = base
            k_next[start + g] = self.k
            start += g + 1
        ks = np.concatenate(segments) if segments else np.empty(0, np.int64)
        return ks, fed, k_next, resyncs

    # --- run ---------------------------------------------------------------------------------

    def run(self, batches: Iterator[FrameBatch]) -> None:
        result = self.result
        try:
            buffered, origin = self._find_origin(batches)
            if origin is None:
                return
            self.origin = origin
            self.last_frame_s = origin
            result.origin_s = origin
            for batch in chain(buffered, batches):
                self._batch(batch)
                # The batch's per-cycle objects are gone now: a young-generation pass is cheap
                # and frees any reference cycles they left (the run has the collector off).
                gc.collect(1)
            # The last cycle that any frame belongs to.
            last = self.last_frame_s + TIMESTAMP_TOLERANCE_S
            k_end = self.k
            while self.t_of(k_end) <= last:
                k_end += 1
            if k_end > self.k:
                ks = np.arange(self.k, k_end, dtype=np.int64)
                self.k = k_end
                self._cycles(ks, self._input_rows(None, None, None, ks.shape[0]), [], [])
        finally:
            result.frames_read = self.n_read
            result.cycles = self.cycles_run
            result.first_frame_s = self.first_frame_s
            result.last_frame_s = self.last_frame_s
            result.faults_seen = self.faults_seen

    def _find_origin(self, batches: Iterator[FrameBatch]) -> tuple[list[FrameBatch],
                                                                   float | None]:
        buffered: list[FrameBatch] = []
        seen = 0
        for batch in batches:
            buffered.append(batch)
            budget = ORIGIN_SEARCH_FRAMES - seen
            head = slice(0, budget)
            hits = np.flatnonzero((batch.kind[head] == STANDARD)
                                  & np.isin(batch.arbitration_id[head], self.output_ids))
            if hits.size:
                return buffered, float(batch.timestamp[hits[0]])
            seen += batch.frames
            if seen >= ORIGIN_SEARCH_FRAMES:
                break
        first = next((b for b in buffered if b.frames), None)
        if first is None:
            return buffered, None
        self.result.warnings.append(
            "no recorded controller output in the first "
            f"{min(seen, ORIGIN_SEARCH_FRAMES)} frames: the cycle grid starts at the first frame")
        return buffered, float(first.timestamp[0])

    def _batch(self, batch: FrameBatch) -> None:
        n = batch.frames
        if not n:
            return
        result = self.result
        t = batch.timestamp
        first_index = self.n_read
        if self.first_frame_s is None:
            self.first_frame_s = float(t[0])
        self.last_frame_s = max(self.last_frame_s, float(t.max()))
        kinds = np.bincount(batch.kind, minlength=len(KIND_NAMES))
        for index, count in enumerate(kinds.tolist()):
            if count:
                result.frames_by_kind[KIND_NAMES[index]] += count
        standard = batch.kind == STANDARD
        ids = batch.arbitration_id
        unique, counts = np.unique(ids[standard], return_counts=True)
        for frame_id, count in zip(unique.tolist(), counts.tolist(), strict=True):
            name = self.names.get(frame_id)
            if name is None:
                result.rejections["unknown_id"] += count
            else:
                result.contract_frames[name] += count
        ks, fed, k_next, resyncs = self.assign(t, first_index)
        rows = self._input_rows(batch, standard, fed, ks.shape[0])
        compare_events = self._recorded(batch, standard, fed, k_next, ks.shape[0])
        self.n_read += n
        self._cycles(ks, rows, resyncs, compare_events)
        if self.engine._progress is not None and ks.shape[0]:
            self.engine._progress(float(self.t_of(ks[-1])) - self.origin)

    def _input_rows(self, batch: FrameBatch | None, standard: B | None, fed: I64 | None,
                    n_cycles: int) -> _Rows:
        """The port's per-slot state before each of the batch's cycles: the latest accepted
        values and their times, and which slots had a rejection since the previous cycle."""
        slots = self.slots
        values_of: list[list[Any]] = []
        times_of: list[list[Any]] = []
        rejected_of: list[npt.NDArray[np.bool_]] = []
        for slot in range(slots):
            carried_value, carried_time = self.carried[slot]
            pending = self.pending_rejected[slot]
            entry = self.slot_inputs.get(slot)
            index = (np.flatnonzero(standard & (batch.arbitration_id == entry[0]))
                     if entry is not None and batch is not None and standard is not None
                     else None)
            if index is None or not index.size or fed is None or batch is None:
                values_of.append([carried_value] * n_cycles)
                times_of.append([carried_time] * n_cycles)
                flags = np.zeros(n_cycles, np.bool_)
                if pending and n_cycles:
                    flags[0] = True
                    pending = False
                rejected_of.append(flags)
                self.pending_rejected[slot] = pending
                continue
            assert entry is not None
            _frame_id, group, receiver = entry
            t = batch.timestamp[index]
            verdicts = receiver.check(t, batch.dlc[index], batch.length[index],
                                      batch.word[index])
            codes = verdicts.codes
            accepted = codes == 0
            n_accepted = int(accepted.sum())
            counters = self.port.counters
            counters.accepted[group] += n_accepted
            if n_accepted < index.size:
                for code, count in enumerate(np.bincount(codes, minlength=7).tolist()):
                    if code and count:
                        reason = REASONS[code - 1].value
                        setattr(counters, reason, getattr(counters, reason) + count)
            # Values: index 0 is what the port held before this batch.
            rows: list[Any] = list(map(tuple, verdicts.values[accepted].tolist()))
            values = [carried_value, *rows]
            times = [carried_time, *t[accepted].tolist()]
            latest = np.searchsorted(fed[index[accepted]], np.arange(n_cycles), "right")
            picks = latest.tolist()
            values_of.append([values[i] for i in picks])
            times_of.append([times[i] for i in picks])
            self.carried[slot] = (values[-1], times[-1])
            flags_array = np.zeros(n_cycles + 1, np.bool_)
            flags_array[fed[index[~accepted]]] = True
            flags_array[0] |= pending
            self.pending_rejected[slot] = bool(flags_array[n_cycles])
            rejected_of.append(flags_array[:n_cycles])
        # Rejections are rare: None for a cycle without any (the port's snapshot has cleared
        # the flags after the previous cycle).
        flag_rows: list[tuple[bool, ...] | None] = [None] * n_cycles
        if rejected_of and n_cycles:
            matrix = np.stack(rejected_of, axis=1)
            for j in np.flatnonzero(matrix.any(axis=1)).tolist():
                flag_rows[j] = tuple(matrix[j].tolist())
        return _Rows(list(zip(*values_of, strict=True)), list(zip(*times_of, strict=True)),
                     flag_rows)

    def _recorded(self, batch: FrameBatch, standard: B, fed: I64, k_next: I64,
                  n_cycles: int) -> list[tuple[int, tuple[Any, ...]]]:
        """Recorded controller outputs: status grid, overruns and comparator events."""
        result = self.result
        origin, period_s = self.origin, self.period_s
        events: list[tuple[int, int, tuple[Any, ...]]] = []  # (fed pos, frame index, call)
        comparator = self.comparator
        if self.currents_id is not None and comparator is not None:
            index = np.flatnonzero(standard & (batch.arbitration_id == self.currents_id))
            if index.size:
                t = batch.timestamp[index]
                verdicts = self.rec_currents.check(t, batch.dlc[index], batch.length[index],
                                                   batch.word[index])
                _count_rejections(result.rejections, "recorded_currents_", verdicts.codes)
                ok = np.flatnonzero(verdicts.codes == 0)
                cycles = np.rint((t[ok] - origin) / period_s).astype(np.int64).tolist()
                rows = verdicts.values[ok].tolist()
                for i, cycle, row in zip(index[ok].tolist(), cycles, rows, strict=True):
                    events.append((int(fed[i]), i, ("currents", cycle, tuple(row))))
        self._overruns_at = None
        if self.status_id is not None:
            index = np.flatnonzero(standard & (batch.arbitration_id == self.status_id))
            if index.size:
                t = batch.timestamp[index]
                verdicts = self.rec_status.check(t, batch.dlc[index], batch.length[index],
                                                 batch.word[index])
                _count_rejections(result.rejections, "recorded_status_", verdicts.codes)
                ok = np.flatnonzero(verdicts.codes == 0)
                if ok.size:
                    frames = index[ok]
                    cycles = np.rint((t[ok] - origin) / period_s).astype(np.int64)
                    fresh = cycles >= k_next[frames]
                    self.status_cycles.update(cycles[fresh].tolist())
                    if self.status_seen_at is None:
                        self.status_seen_at = self.cycles_run + int(fed[frames[0]])
                    roles = self.rec_status.roles
                    values = verdicts.values[ok]
                    overruns = (np.maximum(0, np.trunc(values[:, roles.index("overruns")]))
                                .astype(np.int64) if "overruns" in roles
                                else np.zeros(ok.size, np.int64))
                    # Overruns in force at each cycle of this batch: the latest fed before it.
                    latest = np.searchsorted(fed[frames], np.arange(n_cycles), "right") - 1
                    self._overruns_at = np.where(latest >= 0,
                                                 overruns[np.maximum(latest, 0)], self.overruns)
                    self.overruns = int(overruns[-1])
                    if comparator is not None:
                        state = values[:, roles.index("state")].tolist()
                        flags = values[:, roles.index("fault_flags")].tolist()
                        for j, i in enumerate(frames.tolist()):
                            events.append((int(fed[i]), i, ("status", int(cycles[j]),
                                                            (int(state[j]), int(flags[j])))))
        events.sort(key=lambda e: (e[0], e[1]))
        return [(pos, call) for pos, _i, call in events]

    # --- cycles ------------------------------------------------------------------------------

    def _cycles(self, ks: I64, rows: _Rows, resyncs: list[int],
                compare_events: list[tuple[int, tuple[Any, ...]]]) -> None:
        n = ks.shape[0]
        port = self.port
        latest, times, rejected = port._latest, port._time_s, port._rejected_since
        t_ks_array = self.t_of(ks)
        t_ks = t_ks_array.tolist()
        k_list = ks.tolist()
        snapshot = port.snapshot
        step = self.controller.step
        state = self.state
        last_state = self.last_state
        states = self.result.states_sequence
        origin = self.origin
        inputs_list: list[Any] = []
        outputs_list: list[Any] = []
        add_inputs = inputs_list.append
        add_outputs = outputs_list.append
        for k, t_k, values, stamps, flags in zip(k_list, t_ks, rows.values, rows.times,
                                                 rows.rejected, strict=True):
            # The port's state as feeding the frames up to this cycle would have left it.
            latest[:] = values
            times[:] = stamps
            if flags is not None:
                rejected[:] = flags
            inputs = snapshot(k, t_k)
            stepped = step(state, inputs)
            state = stepped.state
            outputs = stepped.outputs
            add_inputs(inputs)
            add_outputs(outputs)
            if outputs.state != last_state:
                last_state = outputs.state
                if len(states) < MAX_STATE_CHANGES:
                    states.append((round(t_k - origin, 9), _state_label(outputs.state)))
                else:
                    self.result.states_changes_dropped += 1
        # Frames fed after this batch's last cycle: in the port now, as in the reference.
        for slot, (value, stamp) in enumerate(self.carried):
            latest[slot] = value
            times[slot] = stamp
            if self.pending_rejected[slot]:
                rejected[slot] = True
        self.state = state
        self.last_state = last_state
        position0 = self.cycles_run
        self.cycles_run += n
        if not n:
            self._compare(ks, t_ks, [], None, compare_events)
            return
        send = self._status_due(ks, position0)
        overruns_at = self._overruns_at
        self._overruns_at = None
        columns = list(zip(*outputs_list, strict=True))
        currents = [_floats(columns[i]) for i in range(4)]
        current_words = self.currents_sender.encode(currents)
        status_rows = np.flatnonzero(send)
        status_words = self._status_words(outputs_list, status_rows, overruns_at)
        self._write(t_ks_array, send, current_words, status_words)
        flags_seen = 0
        for flags in set(columns[5]):
            flags_seen |= flags
        self.faults_seen |= flags_seen
        self._check(k_list, t_ks, inputs_list, outputs_list, send, current_words,
                    status_words, resyncs)
        self._compare(ks, t_ks, outputs_list, current_words, compare_events)

    def _status_due(self, ks: I64, position0: int) -> B:
        period_ns, status_ns = self.period_ns, self.status_period_ns
        due: B = (ks <= 0) | ((ks * period_ns) // status_ns != ((ks - 1) * period_ns) // status_ns)
        seen_at = self.status_seen_at
        if seen_at is None:
            return due
        recorded = np.isin(ks, np.fromiter(self.status_cycles, np.int64,
                                           len(self.status_cycles)))
        follows = np.arange(position0, position0 + ks.shape[0]) >= seen_at
        send: B = np.where(follows, recorded, due)
        self.status_cycles.difference_update(ks[send & follows].tolist())
        return send

    def _status_words(self, outputs_list: list[Any], rows: I64,
                      overruns_at: I64 | None) -> U64:
        states: list[float] = []
        flags: list[float] = []
        force: list[float] = []
        metering: list[float] = []
        overruns: list[float] = []
        for j in rows.tolist():
            outputs = outputs_list[j]
            try:
                state = float(int(outputs.state))
                flag = float(int(outputs.fault_flags) & 0xFFFF)
            except (TypeError, ValueError, OverflowError):
                state, flag = math.nan, math.nan
            states.append(state)
            flags.append(flag)
            force.append(outputs.load_force_n / KN_TO_N)
            metering.append(outputs.metering)
            overruns.append(float(self.overruns if overruns_at is None else overruns_at[j]))
        return self.status_sender.encode([_floats(states), _floats(flags), _floats(force),
                                          _floats(metering), _floats(overruns)])

    def _write(self, t_ks: F64, send: B, current_words: U64, status_words: U64) -> None:
        n = t_ks.shape[0]
        sent = send.astype(np.int64)
        before = np.cumsum(sent) - sent
        current_at = np.arange(n) + before
        status_at = current_at[send] + 1
        total = n + status_words.shape[0]
        timestamps = np.empty(total, np.float64)
        ids = np.empty(total, np.int64)
        words = np.empty(total, np.uint64)
        extended = np.empty(total, np.bool_)
        lengths = np.empty(total, np.int64)
        timestamps[current_at] = t_ks
        ids[current_at] = self.currents_sender.frame_id
        words[current_at] = current_words
        extended[current_at] = self.currents_ext
        lengths[current_at] = self.currents_sender.length
        timestamps[status_at] = t_ks[send]
        ids[status_at] = self.status_sender.frame_id
        words[status_at] = status_words
        extended[status_at] = self.status_ext
        lengths[status_at] = self.status_sender.length
        self.writer.write_batch(timestamps, ids, lengths, words, extended)

    def _check(self, k_list: list[int], t_ks: list[float], inputs_list: list[Any],
               outputs_list: list[Any], send: B, current_words: U64, status_words: U64,
               resyncs: list[int]) -> None:
        checker = self.checker
        if checker is None:
            return
        check = checker.check
        check_frame = checker.check_frame
        view = _frame_view()
        current_id = self.currents_sender.frame_id
        status_id = self.status_sender.frame_id
        current_length = self.currents_sender.length
        status_length = self.status_sender.length
        current_bytes = bytearray(current_words.astype("<u8").tobytes())
        status_bytes = bytearray(status_words.astype("<u8").tobytes())
        resync_at = set(resyncs)
        status_index = 0
        send_list = send.tolist()
        for j, k in enumerate(k_list):
            if resync_at and j in resync_at:
                checker.resync()
            check(k, inputs_list[j], outputs_list[j])
            view.timestamp = t_ks[j]
            view.arbitration_id = current_id
            view.data = current_bytes[8 * j:8 * j + current_length]
            check_frame(k, view)
            if send_list[j]:
                view.arbitration_id = status_id
                view.data = status_bytes[8 * status_index:8 * status_index + status_length]
                status_index += 1
                check_frame(k, view)

    def _compare(self, ks: I64, t_ks: list[float], outputs_list: list[Any],
                 current_words: U64 | None,
                 compare_events: list[tuple[int, tuple[Any, ...]]]) -> None:
        comparator = self.comparator
        if comparator is None:
            return
        events = self.pending_compare + compare_events
        self.pending_compare = []
        n = ks.shape[0]
        decoded: list[tuple[float, ...] | None] = []
        if n and current_words is not None:
            length = self.own_currents.length
            verdicts = self.own_currents.check(
                np.array(t_ks, np.float64), np.full(n, length, np.int64),
                np.full(n, length, np.int64), current_words)
            rows = verdicts.values.tolist()
            accepted = (verdicts.codes == 0).tolist()
            decoded = [tuple(row) if ok else None for row, ok in zip(rows, accepted, strict=True)]
        e = 0
        k_list = ks.tolist()
        for j in range(n):
            while e < len(events) and events[e][0] <= j:
                _apply(comparator, events[e][1])
                e += 1
            outputs = outputs_list[j]
            currents = decoded[j]
            comparator.rerun(k_list[j], t_ks[j],
                             None if currents is None else currents[:4],  # type: ignore[arg-type]
                             int(outputs.state), int(outputs.fault_flags) & 0xFFFF)
        # Fed after this batch's last cycle: before the next batch's first cycle.
        self.pending_compare = [(0, call) for _pos, call in events[e:]]


class _Rows:
    """Per cycle of a batch: the port's latest values, their times and rejection flags, one
    tuple per cycle in slot order."""

    def __init__(self, values: list[tuple[Any, ...]], times: list[tuple[Any, ...]],
                 rejected: list[tuple[bool, ...] | None]) -> None:
        self.values = values
        self.times = times
        self.rejected = rejected


def _apply(comparator: Comparator, call: tuple[Any, ...]) -> None:
    kind, cycle, payload = call
    if kind == "currents":
        comparator.recorded_currents(cycle, payload)
    else:
        comparator.recorded_status(cycle, payload[0], payload[1])


def _count_rejections(rejections: Any, prefix: str, codes: npt.NDArray[np.int8]) -> None:
    for code, count in enumerate(np.bincount(codes, minlength=7).tolist()):
        if code and count:
            rejections[prefix + REASONS[code - 1].value] += count


def _floats(values: Iterable[Any]) -> F64:
    """Values as float64; anything float() refuses becomes NaN (the sender's default)."""
    items = list(values)
    try:
        return np.array(items, np.float64)
    except (TypeError, ValueError, OverflowError):
        clean = []
        for value in items:
            try:
                clean.append(float(value))
            except (TypeError, ValueError, OverflowError):
                clean.append(math.nan)
        return np.array(clean, np.float64)


class _Discard:
    """A batch writer that keeps nothing (a replay without ``--output``)."""

    def write_batch(self, timestamps_s: F64, arbitration_ids: I64, lengths: I64,
                    words: U64, extended: B) -> None:
        return None


DISCARD: Final = _Discard()
