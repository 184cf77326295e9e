"""The arm's live loop: every axis's core in one 1.5 ms cycle on a live bus (``run`` with an arm
file; docs/arm.md).

The body of the cyclic executor (runtime/executor.py: absolute deadlines, overruns, stalls):

1. drain the bus (at most ``MAX_DRAIN`` frames): each frame to the input port(s) of the axes it
   belongs to (the supply frame to every axis), the controller's own frames counted and dropped;
2. snapshot every axis's inputs; the executor's fault bits (RUNTIME_FAULT after overruns, STALL
   after a freeze) and a bus error go to every axis: one loop, one stop;
3. step the arm (arm/controller.py: cores, stops across axes, flow sharing, the LS demand);
4. send each axis's currents, its status when due (cycle/schedule.py), the LS demand at its DBC
   cycle time. A failing send counts a bus error, closes the bus and re-opens it after
   ``bus.reopen_delay_ms``; meanwhile every axis is held SAFE (RUNTIME_FAULT) and its restart
   interlock armed, as in the one-cylinder service.

State changes are logged per axis. No allocation beyond the frames and the result tuples.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import can
import structlog

from cps_controller.canio.ids import frame_key
from cps_controller.core.flags import RUNTIME_FAULT
from cps_controller.core.state import CoreState
from cps_controller.core.types import ControlState
from cps_controller.cycle.arm_parts import ArmParts
from cps_controller.cycle.schedule import status_due
from cps_controller.runtime.backlog import BACKLOG_LIMIT_CYCLES, drop_backlog
from cps_controller.runtime.executor import CyclicExecutor, ExecutorCounters, Tick
from cps_controller.units import BAR_TO_PA

log = structlog.get_logger("cps_controller.arm")

#: Frames taken from the bus in one cycle at most (a backlog after a stall is drained over
#: several cycles; the executor's STALL already holds every axis SAFE meanwhile).
MAX_DRAIN = 256


@dataclass(slots=True)
class ArmServiceCounters:
    """What the live arm loop counted (monotone)."""

    cycles: int = 0
    frames_received: int = 0
    frames_fed: int = 0
    frames_discarded_at_start: int = 0
    own_frames: int = 0
    other_frames: int = 0
    frames_sent: int = 0
    bus_errors: int = 0
    state_changes: dict[str, int] = field(default_factory=dict)


class ArmService:
    """The arm on a live bus: :meth:`run` steps it every period until stopped."""

    def __init__(self, executor: CyclicExecutor, parts: ArmParts, bus: Any,
                 reopen: Callable[[], Any], reopen_delay_ns: int) -> None:
        self.executor = executor
        self.parts = parts
        self.bus = bus
        self._reopen = reopen
        self._reopen_delay_ns = reopen_delay_ns
        self._down_until_ns: int | None = None
        self.counters = ArmServiceCounters(state_changes=dict.fromkeys(parts.names, 0))
        self.stop_reason: str | None = None
        axes = parts.axes
        self._ports = [p.input_port for p in axes]
        self._outs = [p.output_port for p in axes]
        self._inputs = parts.input_ports()
        self._own = parts.own_keys()
        self._status_ns = axes[0].status_period.ns
        self._period_ns = axes[0].period.ns
        self._pump = parts.pump_sender()
        self._pump_every = max(1, round(parts.pump_period_s * 1e9 / self._period_ns))
        self.states: tuple[CoreState, ...] = parts.controller.initial_states()
        self._last = [ControlState.O] * len(axes)

    def request_stop(self, reason: str) -> None:
        """Stop after the running cycle (a signal handler's call)."""
        if self.stop_reason is None:
            self.stop_reason = reason

    def discard_backlog(self) -> int:
        """Drop the frames queued on the bus before the first cycle (runtime/backlog.py: they
        would pass as fresh), at most ``BACKLOG_LIMIT_CYCLES`` drains' worth; returns how
        many. A receive error is a bus error as in the loop. Never raises."""
        discarded, err = drop_backlog(self.bus, BACKLOG_LIMIT_CYCLES * MAX_DRAIN)
        if err is not None:
            self._bus_error(err, None)
        self.counters.frames_discarded_at_start += discarded
        log.info("backlog_discarded", frames=discarded)
        return discarded

    def run(self, max_cycles: int | None = None) -> ExecutorCounters:
        """Step every period until :meth:`request_stop` or ``max_cycles``."""
        return self.executor.run(self.cycle, lambda: self.stop_reason is not None, max_cycles)

    def cycle(self, tick: Tick) -> None:
        """One cycle (module docstring)."""
        counters = self.counters
        t = tick.time_s
        bus_down = self._down_until_ns is not None
        if bus_down:
            self._try_reopen(tick.start_ns)
            bus_down = self._down_until_ns is not None
        else:
            self._drain(t)
        faults = tick.external_faults | (RUNTIME_FAULT if bus_down else 0)
        inputs = self._inputs.snapshot(tick.slot, t)
        if faults:
            inputs = [i._replace(external_faults=i.external_faults | faults) for i in inputs]
        result = self.parts.controller.step(self.states, inputs)
        self.states = result.states
        counters.cycles += 1
        for i, out in enumerate(result.outputs):
            if out.state is not self._last[i]:
                name = self.parts.names[i]
                counters.state_changes[name] += 1
                log.info("axis_state", axis=name, state=out.state.name,
                         previous=self._last[i].name, fault_flags=out.fault_flags, time_s=t)
                self._last[i] = out.state
        if bus_down:
            return
        status = status_due(tick.slot, self._period_ns, self._status_ns)
        frames = []
        for i, out in enumerate(result.outputs):
            frames.append(self._outs[i].currents_frame(out, t))
            if status:
                frame = self._outs[i].status_frame(out, self.executor.counters.overruns, t)
                if frame is not None:
                    frames.append(frame)
        if tick.slot % self._pump_every == 0:
            frames.append(self._pump.frame_of(t, result.demand_pa / BAR_TO_PA,
                                              float(result.standby)))
        self._send(frames, tick.start_ns)

    def _drain(self, t: float) -> None:
        counters = self.counters
        feeders, own = self._inputs.feeders, self._own
        recv = self.bus.recv
        for _ in range(MAX_DRAIN):
            try:
                msg = recv(0)
            except (can.CanError, OSError) as err:
                self._bus_error(err, None)
                return
            if msg is None:
                return
            counters.frames_received += 1
            key = frame_key(msg.arbitration_id, msg.is_extended_id)
            feeder = feeders.get(key)
            if feeder is not None:
                feeder(msg, t)
                counters.frames_fed += 1
            elif key in own:
                counters.own_frames += 1
            else:
                counters.other_frames += 1

    def _send(self, frames: list[can.Message], now_ns: int) -> None:
        for frame in frames:
            try:
                self.bus.send(frame)
            except (can.CanError, OSError) as err:
                self._bus_error(err, now_ns)
                return
            self.counters.frames_sent += 1

    def _bus_error(self, err: BaseException, now_ns: int | None) -> None:
        self.counters.bus_errors += 1
        start = self.executor.clock.now_ns() if now_ns is None else now_ns
        self._down_until_ns = start + self._reopen_delay_ns
        log.warning("bus_error", error=repr(err), reopen_in_ms=self._reopen_delay_ns / 1e6)
        try:
            self.bus.shutdown()
        except Exception as close_err:  # a broken bus must not stop the loop
            log.warning("bus_shutdown_failed", error=repr(close_err))

    def _try_reopen(self, now_ns: int) -> None:
        down_until = self._down_until_ns
        if down_until is None or now_ns < down_until:
            return
        try:
            self.bus = self._reopen()
        except Exception as err:  # not back yet: try again after the delay
            self._down_until_ns = now_ns + self._reopen_delay_ns
            log.warning("bus_reopen_failed", error=repr(err))
            return
        self._down_until_ns = None
        log.info("bus_reopened")

    def shutdown(self) -> None:
        """Close the bus (idempotent)."""
        try:
            self.bus.shutdown()
        except Exception as err:  # closing must not lose the summary
            log.warning("bus_shutdown_failed", error=repr(err))


def build_arm_service(parts: ArmParts, bus: Any | None = None,
                      clock: Any | None = None) -> ArmService:
    """The live arm loop for ``parts``, on the first axis's bus, cycle and runtime settings
    (every axis runs on the same period: config/arm.py checks it); opens the bus unless
    ``bus`` is given. Raises BusError before any cycle runs."""
    from cps_controller.canio.buses import open_bus
    from cps_controller.runtime.build import make_executor

    cfg = parts.loaded.first
    filters = [f for p in parts.axes for f in p.input_port.kernel_filters()]

    def reopen() -> Any:
        return open_bus(cfg.bus, can_filters=filters)

    return ArmService(make_executor(cfg, clock), parts, bus if bus is not None else reopen(),
                      reopen, round(cfg.bus.reopen_delay_ms * 1e6))
