"""The simulated arm in real time on a live bus: the body of ``plant --scenario ARM_SCENARIO``.

Per executor cycle: drain the bus (each axis's currents reach its drivers, the LS demand the
pump), send every axis's sensor frames (the supply frame once) and the operator's joystick
frames due, then integrate every axis and the supply line over one period (sim/arm/machine.py).
Scenario time starts at the first frame seen from the controller (``wait``), so the bench does
not depend on which process starts first; before that the machine rests and the levers are
silent (no joystick frame: the controller waits in O).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import can
import structlog

from cps_controller.canio.ids import frame_key
from cps_controller.cycle.arm_parts import ArmParts
from cps_controller.runtime.executor import Tick
from cps_controller.sim.arm.machine import ArmMachine
from cps_controller.units import BAR_TO_PA

log = structlog.get_logger("cps_controller.plant")

MAX_DRAIN = 256


@dataclass(slots=True)
class ArmPlantCounters:
    """What the live arm plant counted."""

    cycles: int = 0
    frames_sent: int = 0
    currents_frames: int = 0
    other_frames: int = 0
    send_errors: int = 0


class ArmLivePlant:
    """The per-cycle body of the arm's plant process."""

    def __init__(self, machine: ArmMachine, parts: ArmParts, bus: Any, wait: bool,
                 duration_s: float) -> None:
        self.machine = machine
        self.parts = parts
        self.bus = bus
        self.wait = wait
        self.duration_s = duration_s
        self.period_s = parts.axes[0].period.s
        self.counters = ArmPlantCounters()
        self.stop_reason: str | None = None
        self._currents = parts.currents_keys()
        self._start_slot: int | None = None if wait else 0
        self.scenario_time_s = 0.0

    def request_stop(self, reason: str) -> None:
        """Stop at the next cycle (a signal handler's call); the first reason stands."""
        if self.stop_reason is None:
            self.stop_reason = reason

    def __call__(self, tick: Tick) -> None:
        """One cycle (module docstring)."""
        counters = self.counters
        seen = self._drain()
        if self._start_slot is None and seen:
            self._start_slot = tick.slot
            log.info("plant_started", slot=tick.slot)
        start = self._start_slot
        started = start is not None
        t = (tick.slot - start) * self.period_s if start is not None else 0.0
        self.scenario_time_s = t
        # the operator acts on scenario time, from its start
        frames = self.machine.frames(t, operator=started)
        for msg in frames:
            try:
                self.bus.send(msg)
                counters.frames_sent += 1
            except (can.CanError, OSError) as err:
                counters.send_errors += 1
                log.warning("plant_send_failed", error=repr(err))
                break
        if started:
            self.machine.advance(t, self.period_s, self.machine.pump_input.demand_pa(t))
        counters.cycles += 1
        if started and t >= self.duration_s and self.stop_reason is None:
            self.stop_reason = "duration"

    def _drain(self) -> bool:
        """Take what arrived; True when a controller frame (currents) was among it."""
        counters = self.counters
        axes, pump = self.machine.axes, self.machine.pump_input
        seen = False
        t = self.scenario_time_s
        for _ in range(MAX_DRAIN):
            try:
                msg = self.bus.recv(0)
            except (can.CanError, OSError) as err:
                log.warning("plant_receive_failed", error=repr(err))
                return seen
            if msg is None:
                return seen
            key = frame_key(msg.arbitration_id, msg.is_extended_id)
            axis = self._currents.get(key)
            if axis is not None:
                axes[axis].node.on_frame(msg, t)
                counters.currents_frames += 1
                seen = True
            elif key == pump.key:
                pump.accept(msg, t)
            else:
                counters.other_frames += 1
        return seen

    def report(self) -> dict[str, Any]:
        """Where every axis ended, what the pump did, the counters."""
        return {
            "scenario_time_s": round(self.scenario_time_s, 6),
            "axes": {a.name: {"position_mm": round(a.plant.position_m * 1e3, 3),
                              "driver_timeouts": a.node.counters.driver_timeouts,
                              "currents_accepted": a.node.counters.currents_accepted,
                              "currents_rejected": a.node.counters.currents_rejected}
                     for a in self.machine.axes},
            "supply_bar": round(self.machine.supply.pressure_pa / BAR_TO_PA, 3),
            "counters": {k: getattr(self.counters, k) for k in self.counters.__slots__},
            "demand_frames": {"accepted": self.machine.pump_input.accepted,
                              "rejected": self.machine.pump_input.rejected},
        }
