"""The arm's cycle: every axis's core stepped once per 1.5 ms, with flow sharing and the
load-sensing demand between them. Pure: same inputs, same outputs.

One :class:`~cps_controller.core.controller.Controller` per axis, each the unchanged one-cylinder
core with its own parameters and valve map. :meth:`ArmController.step`:

1. steps every axis's core on its own inputs (the core is pure: a step has no side effect, so
   a step may be taken again with changed inputs and only the last one counts);
2. the stops that act on all axes: a joystick fault of any axis (stale, E2E, invalid: one
   operator, one joystick) re-steps every other axis with its joystick stale, so every axis
   goes to O and its restart interlock is armed - none moves again before its lever was seen
   neutral with enable held; with ``axis_fault_stops_all``, an axis in SAFE or FALLBACK for a
   fault of its own (sensor, chamber frame, plausibility, driver) re-steps the others with the
   shell fault bit :data:`ARM_STOP`, which forces SAFE (shown as RUNTIME_FAULT). A stall or bus
   error is the shell's: it sets ``external_faults`` on every axis's inputs itself;
3. flow sharing (:mod:`.sharing`): each axis's pump flow from the state its core chose and its
   v_d; when they exceed the pump's available flow, the driving axes are re-stepped with
   ``Inputs.velocity_scale`` (the core keeps the state it chose and meters the share);
4. the load-sensing demand (:mod:`.ls_demand`) from the scaled flows.

Cost: one core step per axis, plus one more per axis that a stop or the sharing re-steps.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final, NamedTuple

from cps_controller.arm.ls_demand import CONTROL_RESERVE, axis_need_pa, demand_pa
from cps_controller.arm.sharing import NO_PUMP_FLOW, flow_areas_m2, share
from cps_controller.core.controller import Controller
from cps_controller.core.flags import (
    ALL,
    CHAMBER_E2E,
    CHAMBER_STALE,
    DRIVER_FAULT,
    HYDRAULIC_PLAUSIBILITY,
    JOYSTICK_E2E,
    JOYSTICK_INVALID,
    JOYSTICK_STALE,
    SENSOR_A,
    SENSOR_B,
)
from cps_controller.core.state import CoreState, StepResult
from cps_controller.core.types import ControlState, Event, Inputs, Outputs

__all__ = ["ARM_STOP", "ArmController", "ArmParams", "ArmStep", "AxisParams"]

#: Shell fault bit the arm sets on the other axes when ``axis_fault_stops_all`` stops them: a
#: bit FaultFlag does not define, so the core goes SAFE and shows RUNTIME_FAULT.
ARM_STOP: Final = 1 << 28
assert not ARM_STOP & ALL, "ARM_STOP must be a bit FaultFlag does not define"
_JOYSTICK_FAULTS: Final = JOYSTICK_STALE | JOYSTICK_E2E | JOYSTICK_INVALID
_AXIS_FAULTS: Final = (SENSOR_A | SENSOR_B | CHAMBER_STALE | CHAMBER_E2E | HYDRAULIC_PLAUSIBILITY
                       | DRIVER_FAULT)
_SAFE, _FALLBACK = ControlState.SAFE, ControlState.FALLBACK
_III: Final = int(ControlState.III)
_INF = float("inf")
_new_tuple = tuple.__new__


@dataclass(frozen=True, slots=True)
class AxisParams:
    """One axis as the arm sees it (SI): its name, areas (m^2), the metering margin (Pa) and
    the valve's nominal point (Q_N m^3/s at p_N Pa) for the LS demand, its sharing weight."""

    name: str
    piston_area_m2: float
    rod_area_m2: float
    margin_pa: float
    nominal_flow_m3_s: float
    nominal_drop_pa: float
    weight: float = 1.0


@dataclass(frozen=True, slots=True)
class ArmParams:
    """The arm's shared parameters (SI).

    ``available_flow_m3_s``: pump flow the sharing may hand out (> 0: the pump's maximum less a
    reserve); ``standby_pa`` / ``max_demand_pa``: the LS demand's bounds (the demand of an
    axis with an unknown load is ``max_demand_pa``); ``joystick_loss_stops_all``,
    ``axis_fault_stops_all``: the stops of step 2 (module docstring).
    """

    available_flow_m3_s: float
    standby_pa: float
    max_demand_pa: float
    joystick_loss_stops_all: bool = True
    axis_fault_stops_all: bool = False


class ArmStep(NamedTuple):
    """One arm cycle's result: per axis (in axis order) the next core state, the outputs, the
    events, the pump flow asked for before sharing (m^3/s) and the share (0..1]; the LS
    demand (Pa) and whether it is the standby."""

    states: tuple[CoreState, ...]
    outputs: tuple[Outputs, ...]
    events: tuple[tuple[Event, ...], ...]
    flows_m3_s: tuple[float, ...]
    scales: tuple[float, ...]
    demand_pa: float
    standby: bool


class ArmController:
    """Several axes' cores on one pump. ``controllers[i]`` drives ``axes[i]``."""

    def __init__(self, controllers: Sequence[Controller], axes: Sequence[AxisParams],
                 params: ArmParams) -> None:
        if len(controllers) != len(axes) or not axes:
            raise ValueError("one controller per axis, at least one axis")
        self.controllers = tuple(controllers)
        self.axes = tuple(axes)
        self.params = params
        self._weights = tuple(a.weight for a in axes)
        self._flow_areas = tuple(flow_areas_m2(a.piston_area_m2, a.rod_area_m2) for a in axes)
        # axis_need_pa's constants per axis: margin (Pa), Q_N (m^3/s), CONTROL_RESERVE * p_N
        # (Pa; the product axis_need_pa forms first, so the inlined need is bit for bit its).
        self._need_terms = tuple((a.margin_pa, a.nominal_flow_m3_s,
                                  CONTROL_RESERVE * a.nominal_drop_pa) for a in axes)
        self._unscaled = (1.0,) * len(axes)

    def initial_states(self) -> tuple[CoreState, ...]:
        """Every axis at standstill, its restart interlock armed (``Controller.initial_state``)."""
        return tuple(c.initial_state() for c in self.controllers)

    def step(self, states: Sequence[CoreState], inputs: Sequence[Inputs]) -> ArmStep:
        """One cycle of every axis (module docstring). Never raises for any ``Inputs``; raises
        ValueError when ``states`` or ``inputs`` does not give one per axis (a programming error).

        Written for the common cycle (no stop, the pump keeps up, few axes driving): the
        stops, the sharing and the LS needs are entered only where they have work to do.
        """
        controllers, params = self.controllers, self.params
        n = len(controllers)
        if len(states) != n or len(inputs) != n:
            raise ValueError(f"arm: {n} axes, got {len(states)} states and {len(inputs)} inputs")
        # zip without strict: the lengths are checked above, and strict costs a fifth of this
        # comprehension's own work (pure build).
        results = [c.step(s, x) for c, s, x in zip(controllers, states, inputs)]  # noqa: B905
        ins: list[Inputs] | None = None  # a copy of the inputs, made when one is changed
        # 2. the stops that act on every axis
        if params.joystick_loss_stops_all:
            for r in results:
                if r.outputs.fault_flags & _JOYSTICK_FAULTS:
                    ins = list(inputs)
                    self._stop_on_joystick_fault(states, ins, results)
                    break
        if params.axis_fault_stops_all:
            ins = list(inputs) if ins is None else ins
            self._stop_on_axis_fault(states, ins, results)
        # 3. flow sharing: the pump flow each axis's state and v_d ask for; 4. each driving
        # axis's LS need at that flow (found again below for the flows as shared)
        used = inputs if ins is None else ins
        flows = [0.0] * n
        needs = []
        total = 0.0
        max_demand_pa = params.max_demand_pa
        areas = self._flow_areas
        for i in range(n):
            out = results[i].outputs
            state = out.state
            v_d = out.velocity_desired_m_s
            if state not in NO_PUMP_FLOW and v_d == v_d:  # v_d NaN: no flow asked
                # pump_flow_m3_s, by the axis's table (flow_areas_m2): no call per axis
                extending = v_d > 0.0
                flow = areas[i][0 if extending else 1][state] * abs(v_d)
                if flow > 0.0:
                    flows[i] = flow
                    total += flow
                    # axis_need_pa inlined (a driving state here): the load pressure is A's,
                    # or B's in III and retracting FALLBACK; tests/test_arm_controller.py
                    # holds it bit for bit equal to axis_need_pa.
                    x = used[i]
                    load_pa = (x.pressure_b_pa if state == _III
                               or (state == _FALLBACK and not extending) else x.pressure_a_pa)
                    if load_pa != load_pa:  # NaN: no reading
                        needs.append(max_demand_pa)
                    else:
                        margin_pa, nominal_flow, reserve_pa = self._need_terms[i]
                        ratio = flow / nominal_flow
                        valve_pa = reserve_pa * ratio * ratio
                        needs.append(load_pa + (margin_pa if margin_pa > valve_pa
                                                else valve_pa))
        scales = self._unscaled
        if total > params.available_flow_m3_s:
            scales = share(flows, self._weights, params.available_flow_m3_s)
            ins = list(inputs) if ins is None else ins
            for i in range(n):
                if scales[i] < 1.0:
                    ins[i] = ins[i]._replace(velocity_scale=scales[i])
                    results[i] = controllers[i].step(states[i], ins[i])
            needs = self._needs(results, ins, flows, scales)
        demand, standby = demand_pa(needs, params.standby_pa, max_demand_pa)
        # StepResult is (state, outputs, events): one transposition gives the three tuples
        # (each result has the three; strict would only cost).
        next_states, outputs, events = zip(*results)  # noqa: B905
        step: ArmStep = _new_tuple(ArmStep, (
            next_states, outputs, events, tuple(flows), scales, demand, standby))
        return step

    def _needs(self, results: list[StepResult], ins: Sequence[Inputs], flows: list[float],
               scales: tuple[float, ...]) -> list[float]:
        """Every driving axis's LS need at its flow as shared (``flows[i] * scales[i]``)."""
        needs = []
        for i, a in enumerate(self.axes):
            if flows[i] > 0.0:
                out = results[i].outputs
                needs.append(axis_need_pa(
                    out.state, out.velocity_desired_m_s, ins[i].pressure_a_pa,
                    ins[i].pressure_b_pa, flows[i] * scales[i], a.margin_pa,
                    a.nominal_flow_m3_s, a.nominal_drop_pa, self.params.max_demand_pa))
        return needs

    def _stop_on_joystick_fault(self, states: Sequence[CoreState], ins: list[Inputs],
                                results: list[StepResult]) -> None:
        """A joystick fault of any axis re-steps every other axis with its joystick stale."""
        for i, controller in enumerate(self.controllers):
            if not results[i].outputs.fault_flags & _JOYSTICK_FAULTS:
                ins[i] = ins[i]._replace(joystick_age_s=_INF)
                results[i] = controller.step(states[i], ins[i])

    def _stop_on_axis_fault(self, states: Sequence[CoreState], ins: list[Inputs],
                            results: list[StepResult]) -> None:
        """``axis_fault_stops_all``: an axis in SAFE or FALLBACK for a fault of its own re-steps
        every other axis with :data:`ARM_STOP` (SAFE)."""
        faulted = [(r.outputs.state == _SAFE or r.outputs.state == _FALLBACK)
                   and bool(r.outputs.fault_flags & _AXIS_FAULTS) for r in results]
        if any(faulted):
            for i, controller in enumerate(self.controllers):
                if not faulted[i]:
                    ins[i] = ins[i]._replace(external_faults=ins[i].external_faults | ARM_STOP)
                    results[i] = controller.step(states[i], ins[i])
