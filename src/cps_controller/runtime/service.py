"""The controller service: drain, step, send on the cyclic executor, with bus recovery.

One cycle (the executor's body)::

    drain   bus.recv(0) until None (at most ``max_frames_per_cycle``), keep the frames
    decode  input_port.feed(frame, t) for each, then input_port.snapshot(slot, t) -> Inputs
    step    controller.step(state, inputs) -> state', Outputs, events
    encode  output_port.currents_frame(...) (and status_frame(...) every status period)
    send    bus.send(frame) (and the DM1 frame when due), then the step's events are logged

Faults inside the cycle never raise (a fault is a flag, a safe output and a counter):

- a bus error (any exception from recv/send: python-can's ``CanError``, but also the remote
  backend's own errors and plain ``OSError``) is counted, raises FaultFlag.RUNTIME_FAULT (the core
  goes SAFE), the bus is shut down and re-opened after ``bus.reopen_delay_ms``, and retried at
  that delay for as long as it fails; the core keeps stepping meanwhile.
- an exception from the port or the core (a bug) is counted and logged, and the cycle sends
  zero currents (all valves closed: the seat valves hold the load).
- a stall (the executor saw a gap since the last completed cycle beyond ``runtime.stall_ms``,
  ``Tick.stall_gap_ns`` > 0) is logged (``stall_detected``) and its STALL | RUNTIME_FAULT bits
  reach the core (SAFE). The frames that queued up during the gap are stale: received frames
  carry no timestamp on the loop's clock (python-can stamps them on the wall clock of the
  backend, and the remote backend when they are read), so their age cannot be judged, and a
  frame read now would look fresh. So every frame drained from the stall on is dropped
  (``stale_frames_dropped``) until a drain finds the queue empty (a drain below the cap):
  the backlog, up to ``max_frames_per_cycle`` per cycle, is gone, and the inputs' ages run on
  meanwhile. The restart after the stall is the core's restart interlock. Where the
  interface stamps frames at reception (``frame_age_s``, socketcan), the backlog is judged
  by those stamps instead (runtime/frame_age.py, ``backlog_frames_by_timestamp``).

On stop (SIGTERM/SIGINT via :meth:`ControllerService.request_stop`) the loop ends after the
current cycle, and :meth:`ControllerService.shutdown` sends all-zero currents and a final status.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Generic

import can
import structlog

from cps_controller.core.types import ControlState, Event, FaultFlag, Outputs
from cps_controller.cycle.protocols import (
    BusLike,
    ControllerLike,
    LiveInputPort,
    LiveOutputPort,
    StateT,
)
from cps_controller.cycle.schedule import PeriodicSchedule
from cps_controller.runtime.backlog import BACKLOG_LIMIT_CYCLES, drop_backlog
from cps_controller.runtime.executor import CyclicExecutor, ExecutorCounters, Tick
from cps_controller.runtime.fault_store import FaultStore, FaultWriter
from cps_controller.runtime.frame_age import feed_by_stamps
from cps_controller.runtime.log_fields import add_input_counters, as_fields, stats_fields
from cps_controller.runtime.sd_notify import SdNotifier
from cps_controller.runtime.stats import CycleStats

if TYPE_CHECKING:
    from cps_controller.canio.dm1 import Dm1Sender

log = structlog.get_logger("cps_controller.runtime")

BusOpener = Callable[[], BusLike]
"""Opens the configured bus; raises (``BusError`` or anything) if it cannot."""


WARM_UP_GUARD_NS = 20_000
"""Time the warm-up leaves free before the deadline after its last part, ns."""

SAFE_OUTPUTS = Outputs(state=ControlState.SAFE)
"""All four currents 0 mA: every seat valve closed, the load held."""

#: Flags that say what the drive does, not that something is wrong: not in the fault memory.
NOT_FAULTS = frozenset({"crossover", "metering_saturated", "no_pressure_drop", "latched"})


@dataclass(slots=True)
class ServiceCounters:
    """Faults the service turned into counters (logged each stats interval)."""

    bus_errors: int = 0
    bus_reopens: int = 0
    bus_reopen_failures: int = 0
    frames_received: int = 0
    frames_sent: int = 0
    status_frames_sent: int = 0
    drain_limit_hits: int = 0
    cycle_errors: int = 0
    warm_up_errors: int = 0
    warm_up_steps_left_out: int = 0  # warm-ups whose core step would not have fitted
    frames_discarded_at_start: int = 0  # queued before the first cycle (discard_backlog)
    stale_frames_dropped: int = 0  # frames queued during a stall, dropped unread
    backlog_frames_by_timestamp: int = 0  # frames of a stall's backlog fed at their stamp


@dataclass(frozen=True, slots=True)
class ServiceTiming:
    """Timing parameters of the service, SI-integer ns.

    Attributes:
        status_period_ns: CPS_Status period (10 ms), on the cycle grid (``schedule.status_due``).
        reopen_delay_ns: wait after a bus error before re-opening the bus.
        max_frames_per_cycle: drain cap, so a flooded bus cannot hold the loop forever.
        watchdog_interval_ns: sd_notify WATCHDOG=1 period (0 = off).
    """

    status_period_ns: int = 10_000_000
    reopen_delay_ns: int = 100_000_000
    max_frames_per_cycle: int = 64
    watchdog_interval_ns: int = 0


class ControllerService(Generic[StateT]):
    """The live controller: one port pair, one core, one bus, on a cyclic executor.

    Nothing here raises once :meth:`run` has started; set-up errors (bus open at start-up)
    are the caller's, before the first cycle.

    Args:
        executor: the cyclic executor (its clock is the only time source used).
        controller: the pure core.
        input_port, output_port: the CAN codec ports.
        open_bus: opens the bus; called again to re-open after a bus error.
        bus: the bus opened (and so validated) before the first cycle.
        timing: status period, reopen delay, drain cap, watchdog.
        notifier: sd_notify channel (READY, WATCHDOG, STOPPING), optional.
        input_counters: a callable returning the input port's counters, for the stats line.
        fault_store: the persistent fault memory, fed from the core's fault events and saved
            by its own writer thread (runtime/fault_store.py), optional.
        dm1: the J1939 DM1-style active-fault frame's sender (canio/dm1.py), optional.
        frame_age_s: a received frame's age by the interface's receive timestamp (s), None
            for a frame whose stamp cannot be trusted; None (the default): the interface has
            no usable stamps and a stall's backlog is dropped as stale (runtime/frame_age.py).
    """

    def __init__(
        self,
        executor: CyclicExecutor,
        controller: ControllerLike[StateT],
        input_port: LiveInputPort,
        output_port: LiveOutputPort,
        open_bus: BusOpener,
        bus: BusLike,
        timing: ServiceTiming,
        notifier: SdNotifier | None = None,
        input_counters: Callable[[], object] | None = None,
        fault_store: FaultStore | None = None,
        fault_min_interval_s: float = 1.0,
        dm1: Dm1Sender | None = None,
        frame_age_s: Callable[[can.Message], float | None] | None = None,
    ) -> None:
        self.executor = executor
        self.clock = executor.clock
        self.controller = controller
        self.input_port = input_port
        self.output_port = output_port
        self.open_bus = open_bus
        self.bus: BusLike | None = bus
        self.timing = timing
        self.notifier = notifier
        self.input_counters = input_counters
        self.counters = ServiceCounters()
        self.fault_store = fault_store
        self.dm1 = dm1
        self.frame_age_s = frame_age_s
        self._fault_writer = (None if fault_store is None
                              else FaultWriter(fault_store, fault_min_interval_s))
        self.state: StateT = controller.initial_state()
        self.outputs: Outputs = SAFE_OUTPUTS
        self.faults_seen = 0  # every fault bit any cycle reported (the end-of-run summary)
        self.stop_reason: str | None = None
        self._frames: list[can.Message | None] = [None] * timing.max_frames_per_cycle
        self._reopen_at_ns = 0
        self._status_schedule = PeriodicSchedule(executor.period_ns, timing.status_period_ns)
        self._next_watchdog_ns = 0
        self._last_bus_error = ""
        self._last_cycle_error = ""
        self._shutdown_result: bool | None = None
        self._warm_step_ns = 0  # recent peak of the rehearsed core step's duration, ns
        self._backlog = False  # frames queued during a stall are still being drained
        executor.on_interval = self._on_interval

    # --- life cycle -----------------------------------------------------------------------

    def request_stop(self, reason: str = "stop requested") -> None:
        """Ask the loop to end after the current cycle (safe to call from a signal handler)."""
        if self.stop_reason is None:
            self.stop_reason = reason

    def discard_backlog(self) -> int:
        """Drop the frames queued on the bus before the first cycle; returns how many.

        Why, and how many at most: runtime/backlog.py (``BACKLOG_LIMIT_CYCLES`` drains' worth);
        a receive error is a bus fault as in the loop. Never raises.
        """
        discarded, err = drop_backlog(self.bus, BACKLOG_LIMIT_CYCLES * len(self._frames))
        if err is not None:
            self._bus_fault("recv", err)
        self.counters.frames_discarded_at_start += discarded
        log.info("backlog_discarded", frames=discarded)
        return discarded

    def run(self, max_cycles: int | None = None) -> ExecutorCounters:
        """Run cycles until :meth:`request_stop` (or ``max_cycles``); never raises on faults."""
        self._next_watchdog_ns = self.clock.now_ns()
        if self.notifier is not None:
            self.notifier.notify("READY=1")
        log.info("loop_started", period_us=self.executor.period_ns / 1e3,
                 status_period_ms=self.timing.status_period_ns / 1e6)
        warm_up = self._warm_up if self.executor.warm_up_lead_ns > 0 else None
        if self.fault_store is not None and self._fault_writer is not None:
            for note in self.fault_store.notes:
                log.error("fault_memory_corrupt", note=note)
            self._fault_writer.start()
        counters = self.executor.run(self._cycle, lambda: self.stop_reason is not None,
                                     max_cycles, warm_up)
        fields = add_input_counters(as_fields(self.counters), self.input_counters)
        log.info("loop_stopped", reason=self.stop_reason or "max_cycles",
                 cycles=counters.cycles, overruns=counters.overruns,
                 missed_slots=counters.missed_slots, stalls=counters.stalls, **fields)
        return counters

    def shutdown(self) -> bool:
        """Send all-zero currents and a final status, then close the bus.

        Returns True if both frames went out. A bus that is down is re-opened once for this.
        Idempotent: a second call does nothing and returns the first call's result.
        """
        if self._shutdown_result is not None:
            return self._shutdown_result
        if self.notifier is not None:
            self.notifier.notify("STOPPING=1")
        if self.bus is None:
            self._try_reopen(force=True)
        final = SAFE_OUTPUTS._replace(fault_flags=self.outputs.fault_flags)
        time_s = self._time_s(self.clock.now_ns())
        sent = False
        if self.bus is not None:
            try:
                self.bus.send(self.output_port.currents_frame(final, time_s))
                status = self.output_port.status_frame(final, self.executor.counters.overruns,
                                                       time_s)
                if status is not None:  # None: the machine's DBC has no status message
                    self.bus.send(status)
                sent = True
            except Exception as err:  # teardown must reach bus.shutdown
                log.error("final_frames_not_sent", error=repr(err))
        log.info("zero_currents_sent" if sent else "zero_currents_not_sent",
                 state=final.state.name)
        self._close_bus()
        if self.notifier is not None:
            self.notifier.close()
        if self._fault_writer is not None:
            self._fault_writer.stop()
            for error in self._fault_writer.errors:
                log.error("fault_memory_not_saved", error=error)
        self._shutdown_result = sent
        return sent

    # --- the cycle ------------------------------------------------------------------------

    def _time_s(self, now_ns: int) -> float:
        return (now_ns - self.executor.origin_ns) * 1e-9

    def _cycle(self, tick: Tick) -> None:
        """One cycle; the executor's body. Real-time path: no raise, no growth."""
        clock = self.clock
        phase_ns = self.executor.stats.phase_ns
        t0 = tick.start_ns
        if self.bus is None and t0 >= self._reopen_at_ns:
            self._try_reopen()
            t0 = clock.now_ns()
        try:
            # drain
            frames = self._frames
            if tick.stall_gap_ns:
                self._stalled(tick)
            count = self._drain(frames)
            if self._backlog:
                count = self._drop_backlog(frames, count)
            t1 = clock.now_ns()
            phase_ns[0] = t1 - t0
            self.executor.stats.frames_drained = count
            # decode
            time_s = self._time_s(t1)
            port = self.input_port
            for index in range(count):
                frame = frames[index]
                frames[index] = None
                if frame is not None:
                    port.feed(frame, time_s)
            inputs = port.snapshot(tick.slot, time_s)
            faults = tick.external_faults
            if self.bus is None:
                faults |= FaultFlag.RUNTIME_FAULT
            if faults:
                inputs = inputs._replace(external_faults=inputs.external_faults | faults)
            t2 = clock.now_ns()
            phase_ns[1] = t2 - t1
            # step
            result = self.controller.step(self.state, inputs)
            self.state = result.state
            outputs = self.outputs = result.outputs
            self.faults_seen |= outputs.fault_flags
            t3 = clock.now_ns()
            phase_ns[2] = t3 - t2
            # encode: whether a status is due first (cycle/schedule.py; a stall that skipped
            # slots sends one status, not a burst), then both frames (canio/output_port.py)
            status_due = self._status_schedule.due(tick.slot)
            out_port = self.output_port
            currents = out_port.currents_frame(outputs, time_s)
            status = (out_port.status_frame(outputs, self.executor.counters.overruns, time_s)
                      if status_due else None)
            t4 = clock.now_ns()
            phase_ns[3] = t4 - t3
            # send
            if self._send(currents) and status is not None and self._send(status):
                self.counters.status_frames_sent += 1
            dm1 = self.dm1
            if dm1 is not None and self.bus is not None:
                frame = dm1.poll(time_s, outputs.fault_flags, outputs.state is ControlState.SAFE)
                if frame is not None:
                    self._send(frame)
            # the events last (counted in the send phase): logging must not delay the frames
            if result.events:
                self._log_events(result.events)
            phase_ns[4] = clock.now_ns() - t4
        except Exception as err:  # a bug in port or core must not stop the loop
            self._cycle_error(err, tick)
        if self.timing.watchdog_interval_ns and tick.deadline_ns >= self._next_watchdog_ns:
            self._next_watchdog_ns = tick.deadline_ns + self.timing.watchdog_interval_ns
            # Ping only while the loop is healthy: a stuck bus or a failing core lets systemd
            # restart the service.
            if self.notifier is not None and self.bus is not None:
                self.notifier.notify("WATCHDOG=1")

    def _warm_up(self, slot: int, deadline_ns: int) -> None:
        """The executor's warm-up before a deadline: decode, step and encode rehearsed on the
        latest data, results thrown away. Changes nothing the cycle sees: the port's values,
        counters and flags, the core's state, the alive counters. Never raises.

        The cycle must still start on time: the core step is rehearsed only if it fits before
        the deadline, judged by its recent rehearsal times (a peak that decays by 1/64 per
        warm-up) plus ``WARM_UP_GUARD_NS``; encode only with the guard left."""
        if self.bus is None:
            return
        clock = self.clock
        try:
            time_s = self._time_s(deadline_ns)
            inputs = self.input_port.rehearse(slot, time_s)
            step_start_ns = clock.now_ns()
            estimate_ns = self._warm_step_ns
            if deadline_ns - step_start_ns < estimate_ns + WARM_UP_GUARD_NS:
                self._warm_step_ns = estimate_ns - (estimate_ns >> 6)  # let a stale peak fade
                self.counters.warm_up_steps_left_out += 1
                return
            result = self.controller.step(self.state, inputs)  # pure: the result is dropped
            step_end_ns = clock.now_ns()
            step_ns = step_end_ns - step_start_ns
            decayed_ns = estimate_ns - (estimate_ns >> 6)
            self._warm_step_ns = step_ns if step_ns > decayed_ns else decayed_ns
            if deadline_ns - step_end_ns < WARM_UP_GUARD_NS:
                return
            self.output_port.rehearse(result.outputs, self.executor.counters.overruns, time_s)
        except Exception:  # the real cycle meets (and logs) the same fault; count it here
            self.counters.warm_up_errors += 1

    def _stalled(self, tick: Tick) -> None:
        """The first cycle after a stall: log it; from now on the drained backlog is stale."""
        self._backlog = True
        counters = self.executor.counters
        log.error("stall_detected", slot=tick.slot, gap_ms=tick.stall_gap_ns / 1e6,
                  stall_ms=self.executor.stall_after_ns / 1e6, stalls=counters.stalls,
                  missed_slots=counters.missed_slots)

    def _drop_backlog(self, frames: list[can.Message | None], count: int) -> int:
        """Drop the ``count`` drained frames as stale, or, with ``frame_age_s``, feed each at
        its own receive time; the backlog ends with a drain below the cap (the queue was found
        empty). Returns 0: nothing left to decode."""
        age_of = self.frame_age_s
        dropped = count
        if age_of is not None:
            dropped = feed_by_stamps(frames, count, age_of, self.input_port.feed,
                                     self._time_s(self.clock.now_ns()))
            self.counters.backlog_frames_by_timestamp += count - dropped
        for index in range(count):
            frames[index] = None
        self.counters.stale_frames_dropped += dropped
        if count < len(frames):
            self._backlog = False
        return 0

    def _drain(self, frames: list[can.Message | None]) -> int:
        bus = self.bus
        if bus is None:
            return 0
        limit = len(frames)
        count = 0
        try:
            while count < limit:
                msg = bus.recv(0.0)
                if msg is None:
                    break
                frames[count] = msg
                count += 1
            else:
                self.counters.drain_limit_hits += 1
        except Exception as err:  # python-can, remote and OS errors alike
            self._bus_fault("recv", err)
        self.counters.frames_received += count
        return count

    def _send(self, msg: can.Message) -> bool:
        bus = self.bus
        if bus is None:
            return False
        try:
            bus.send(msg)
        except Exception as err:  # python-can, remote and OS errors alike
            self._bus_fault("send", err)
            return False
        self.counters.frames_sent += 1
        return True

    def _bus_fault(self, operation: str, err: BaseException) -> None:
        self.counters.bus_errors += 1
        self._last_bus_error = f"{operation}: {err!r}"
        log.error("bus_error", operation=operation, error=repr(err),
                  bus_errors=self.counters.bus_errors,
                  reopen_in_ms=self.timing.reopen_delay_ns / 1e6)
        self._close_bus()
        self._reopen_at_ns = self.clock.now_ns() + self.timing.reopen_delay_ns

    def _close_bus(self) -> None:
        bus, self.bus = self.bus, None
        if bus is None:
            return
        try:
            bus.shutdown()
        except Exception as err:  # a broken bus may fail to close; go on
            log.warning("bus_shutdown_failed", error=repr(err))

    def _try_reopen(self, force: bool = False) -> None:
        try:
            self.bus = self.open_bus()
        except Exception as err:  # BusError and whatever the backend raises
            self.counters.bus_reopen_failures += 1
            self._reopen_at_ns = self.clock.now_ns() + self.timing.reopen_delay_ns
            log.warning("bus_reopen_failed", error=repr(err),
                        failures=self.counters.bus_reopen_failures, final=force)
            return
        self.counters.bus_reopens += 1
        log.info("bus_reopened", reopens=self.counters.bus_reopens)

    def _cycle_error(self, err: Exception, tick: Tick) -> None:
        self.counters.cycle_errors += 1
        text = repr(err)
        # Log the first of a kind at once with its traceback; repeats go into the stats line.
        if text != self._last_cycle_error:
            self._last_cycle_error = text
            log.error("cycle_error", slot=tick.slot, error=text, exc_info=err)
        self.outputs = SAFE_OUTPUTS._replace(fault_flags=self.outputs.fault_flags)
        # If the encoder itself is broken there is nothing to send.
        with contextlib.suppress(Exception):
            self._send(self.output_port.currents_frame(self.outputs, tick.time_s))

    def _on_interval(self, stats: CycleStats, counters: ExecutorCounters) -> None:
        """The canonical stats line: once per interval, never per cycle."""
        log.info("cycle_stats", **stats_fields(
            stats, counters, overrun_fault=self.executor.overrun_fault, outputs=self.outputs,
            bus_up=self.bus is not None, service_counters=self.counters,
            input_counters=self.input_counters, last_bus_error=self._last_bus_error))

    def _log_events(self, events: Sequence[Event]) -> None:
        store = self.fault_store
        for event in events:
            log.info(event.kind, cycle=event.cycle, **event.fields)
            if store is not None and event.kind in ("fault_raised", "fault_cleared"):
                fault = str(event.fields.get("fault", ""))
                if fault and fault not in NOT_FAULTS:
                    if event.kind == "fault_raised":
                        store.record(fault, self.outputs.state.name)
                    else:
                        store.cleared(fault)
                    if self._fault_writer is not None:
                        self._fault_writer.poke()
