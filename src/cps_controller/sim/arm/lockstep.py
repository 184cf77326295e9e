"""Lockstep simulation of the arm: one controller stepping every axis, the simulated arm, the
frames between them (a queue each way), a simulated clock (cycle k at t_k = k T, every frame
stamped t_k).

Per cycle, as the one-cylinder lockstep (:mod:`cps_controller.sim.lockstep`), for all axes:

1. the machine sends each axis's sensor frames (chamber every cycle, driver feedback at its
   cycle time), the shared supply frame once (10 ms) and each axis's joystick frame (10 ms);
2. the controller drains the bus into the axes' input ports (a frame goes to the port(s) its
   ID belongs to: the supply frame to every axis), snapshots each axis's ``Inputs``, steps the
   arm (:class:`~cps_controller.arm.controller.ArmController`: every core, the stops across
   axes, flow sharing, the LS demand), sends each axis's currents (and status when due) and
   the LS demand (at its cycle time);
3. the machine drains the currents into each axis's drivers and the demand into the pump,
   and integrates every cylinder and the supply line over [t_k, t_k + T];
4. each axis's invariant checker checks its inputs, outputs and frames.

Returns data (:class:`ArmResult`); :mod:`.report` writes files.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import can

from cps_controller.arm.controller import ArmStep
from cps_controller.canio.ids import frame_key
from cps_controller.core.state import CoreState
from cps_controller.core.types import ControlState, Event, Inputs, Outputs
from cps_controller.cycle.arm_parts import ArmParts, build_arm_parts
from cps_controller.cycle.invariants import InvariantChecker
from cps_controller.cycle.schedule import status_due
from cps_controller.sim.arm.machine import ArmMachine, build_arm_machine
from cps_controller.sim.arm.scenario import ArmScenario
from cps_controller.units import BAR_TO_PA

_EPS_S = 1e-9
MAX_LISTED = 1000


@dataclass(slots=True)
class ArmResult:
    """What an arm run produced: per-cycle rows, the frames, per-axis notes, the parts."""

    scenario: ArmScenario
    parts: ArmParts
    rows: list[tuple[Any, ...]]
    frames: list[can.Message]
    transitions: dict[str, list[dict[str, Any]]]
    fault_union: dict[str, int]
    events: list[Event] = field(default_factory=list)
    violations: int = 0
    violations_by_rule: dict[str, int] = field(default_factory=dict)
    wall_time_s: float = 0.0
    n_cycles: int = 0
    period_s: float = 0.0


class ArmLockstep:
    """One arm run, cycle by cycle (:meth:`step`); ``record_frames`` keeps every frame."""

    def __init__(self, scenario: ArmScenario, parts: ArmParts, *,
                 record_frames: bool = True) -> None:
        self.scenario = scenario
        self.parts = parts
        self.names = parts.names
        self.machine: ArmMachine = build_arm_machine(scenario, parts)
        self.arm = parts.controller
        self.in_ports = [p.input_port for p in parts.axes]
        self.out_ports = [p.output_port for p in parts.axes]
        self.checkers: list[InvariantChecker] = [p.invariant_checker() for p in parts.axes]
        first = parts.axes[0]
        self.period_s = first.period.s
        self._period_ns = first.period.ns
        self._status_ns = first.status_period.ns
        self.n_cycles = max(1, round(scenario.duration_s / self.period_s))
        # Which input ports a frame key feeds (the shared supply message feeds them all).
        self._inputs = parts.input_ports()
        self._currents_keys = parts.currents_keys()
        self._pump_sender = parts.pump_sender()
        self._pump_period_s = parts.pump_period_s
        self._next_pump_s = 0.0
        self.demand_sent_pa = math.nan
        # The wire between the two sides: each side reads what the other sent this cycle. In
        # one thread a queue per direction is all python-can's virtual bus would be (less its
        # deep copy of every frame: a tenth of the loop's time); the frames are the same.
        self._to_controller: deque[can.Message] = deque()
        self._to_machine: deque[can.Message] = deque()
        self.cycle = 0
        self.states: tuple[CoreState, ...] = self.arm.initial_states()
        self.rows: list[tuple[Any, ...]] = []
        self.frames: list[can.Message] | None = [] if record_frames else None
        self.events: list[Event] = []
        self.last_state = [ControlState.O] * len(self.names)
        self.transitions: dict[str, list[dict[str, Any]]] = {n: [] for n in self.names}
        self.fault_union = [0] * len(self.names)
        self._phases = [(p.start_s, p.name) for p in scenario.phases] or [(0.0, "-")]
        self._phase_index = 0
        self._closed = False

    def _wire(self, msg: can.Message, queue: deque[can.Message]) -> None:
        queue.append(msg)
        if self.frames is not None:
            self.frames.append(msg)

    def step(self) -> tuple[Outputs, ...]:
        """Run cycle ``self.cycle`` (module docstring) and advance; the axes' outputs."""
        k = self.cycle
        t = k * self._period_ns * 1e-9
        machine = self.machine
        to_controller = self._to_controller
        sent = 0
        for msg in machine.frames(t):
            self._wire(msg, to_controller)
            sent += 1
        feeders = self._inputs.feeders
        for _ in range(sent):
            received = self._to_controller.popleft() if self._to_controller else None
            if received is None:
                break
            feeder = feeders.get(frame_key(received.arbitration_id, received.is_extended_id))
            if feeder is not None:
                feeder(received, t)
        inputs: list[Inputs] = self._inputs.snapshot(k, t)
        result = self.arm.step(self.states, inputs)
        self.states = result.states
        to_machine = self._controller_sends(k, t, result.outputs, result.demand_pa,
                                            result.standby)
        self._machine_receives(t, to_machine)
        machine.advance(t, self.period_s, machine.pump_input.demand_pa(t))
        for i, checker in enumerate(self.checkers):
            checker.check(k, inputs[i], result.outputs[i])
        self._note(t, result.outputs, result.events)
        self._record(t, result)
        self.cycle = k + 1
        return result.outputs

    def _controller_sends(self, k: int, t: float, outputs: tuple[Outputs, ...],
                          demand_pa: float, standby: bool) -> int:
        sent = 0
        status = status_due(k, self._period_ns, self._status_ns)
        for i, out in enumerate(outputs):
            checker = self.checkers[i]
            frame = self.out_ports[i].currents_frame(out, t)
            checker.check_frame(k, frame)
            self._wire(frame, self._to_machine)
            sent += 1
            if status:
                status_frame = self.out_ports[i].status_frame(out, 0, t)
                if status_frame is not None:
                    checker.check_frame(k, status_frame)
                    self._wire(status_frame, self._to_machine)
                    sent += 1
            checker.end_cycle(k)
        if t + _EPS_S >= self._next_pump_s:
            while self._next_pump_s <= t + _EPS_S:
                self._next_pump_s += self._pump_period_s
            self.demand_sent_pa = demand_pa
            self._wire(self._pump_sender.frame_of(t, demand_pa / BAR_TO_PA, float(standby)),
                       self._to_machine)
            sent += 1
        return sent

    def _machine_receives(self, t: float, count: int) -> None:
        machine = self.machine
        axes, pump = machine.axes, machine.pump_input
        for _ in range(count):
            received = self._to_machine.popleft() if self._to_machine else None
            if received is None:
                break
            key = frame_key(received.arbitration_id, received.is_extended_id)
            axis = self._currents_keys.get(key)
            if axis is not None:
                axes[axis].node.on_frame(received, t)
            elif key == pump.key:
                pump.accept(received, t)

    def _note(self, t: float, outputs: tuple[Outputs, ...],
              events: tuple[tuple[Event, ...], ...]) -> None:
        for i, out in enumerate(outputs):
            if events[i] and len(self.events) < MAX_LISTED:
                self.events.extend(events[i][:MAX_LISTED - len(self.events)])
            if out.state is not self.last_state[i]:
                listed = self.transitions[self.names[i]]
                if len(listed) < MAX_LISTED:
                    listed.append({"t_s": round(t, 6), "from": self.last_state[i].name,
                                   "to": out.state.name})
                self.last_state[i] = out.state
            self.fault_union[i] |= out.fault_flags

    def _record(self, t: float, result: ArmStep) -> None:
        supply = self.machine.supply
        per_axis = []
        for i, axis in enumerate(self.machine.axes):
            plant = axis.plant
            out = result.outputs[i]
            q = plant.mean_flows_m3_s
            per_axis.append((
                plant.position_m, plant.velocity_m_s, out.velocity_desired_m_s,
                plant.pressure_a_pa, plant.pressure_b_pa, q[0], q[1], q[2], q[3],
                plant.load_force_n, out.current_pa_ma, out.current_at_ma, out.current_pb_ma,
                out.current_bt_ma, out.state, out.fault_flags, result.flows_m3_s[i],
                result.scales[i],
            ))
        phases = self._phases
        while self._phase_index + 1 < len(phases) and t + 1e-9 >= phases[self._phase_index + 1][0]:
            self._phase_index += 1  # the phases are in time order: a pointer, not a search
        phase = phases[self._phase_index][1] if t + 1e-9 >= phases[self._phase_index][0] else "-"
        self.rows.append((t, phase, supply.pressure_pa,
                          supply.set_pressure_pa, supply.pump_flow_m3_s,
                          supply.relief_flow_m3_s, result.demand_pa, result.standby,
                          tuple(per_axis)))

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._to_controller.clear()
            self._to_machine.clear()


def run_arm(scenario: ArmScenario, parts: ArmParts | None = None, *,
            overrides: Sequence[str] = (), record_frames: bool = True,
            progress: Callable[[float], None] | None = None,
            clock: Callable[[], float] = time.perf_counter) -> ArmResult:
    """Run ``scenario`` to its end; deterministic apart from ``wall_time_s``."""
    if parts is None:
        parts = build_arm_parts(scenario.load_arm(list(overrides)))
    start = clock()
    run = ArmLockstep(scenario, parts, record_frames=record_frames)
    try:
        for k in range(run.n_cycles):
            run.step()
            if progress is not None and k % 256 == 0:
                progress(k * run.period_s)
    finally:
        run.close()
    by_rule: dict[str, int] = {}
    violations = 0
    events = list(run.events)
    for name, checker in zip(run.names, run.checkers, strict=True):
        violations += checker.violation_count
        for rule, count in checker.by_rule.items():
            by_rule[f"{name}.{rule}"] = count
        events.extend(checker.events)
    return ArmResult(scenario, parts, run.rows, run.frames or [], run.transitions,
                     dict(zip(run.names, run.fault_union, strict=True)), events, violations,
                     by_rule, clock() - start, run.n_cycles, run.period_s)
