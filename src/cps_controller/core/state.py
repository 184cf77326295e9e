"""The core's memory between cycles and the result of one step (immutable tuples)."""

from __future__ import annotations

from typing import NamedTuple

from cps_controller.core.types import ControlState, Event, Outputs

__all__ = ["CoreState", "StepResult"]


class CoreState(NamedTuple):
    """Everything the core remembers from one cycle to the next.

    A NamedTuple rather than a dataclass: it is rebuilt every cycle and tuple construction is
    the cheapest immutable record Python has.
    """

    state: ControlState = ControlState.O
    dwell_cycles: int = 0  # cycles spent in ``state`` (saturating)
    meter_valve: int = -1  # valve index metering last cycle, -1 none
    ramp_cycles: int = 0  # cycles since ``meter_valve`` took its role (saturating)
    saturated: bool = False  # last cycle's metering flow was out of reach
    no_pressure_drop: bool = False  # last cycle's metering dp was <= 0
    fault_flags: int = 0  # last cycle's output flags (for raised / cleared events)
    sensor_fault: bool = False  # a chamber fault is being handled (policy active)
    good_run: int = 0  # consecutive good chamber readings while sensor_fault
    external_latched: bool = False  # an external fault waits for neutral + enable re-press
    enable_prev: bool = False  # enable as last seen on a fresh, valid joystick frame
    currents_ma: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)  # before dither
    crossover_valve_a: int = -1  # valve held open during a chamber-A cross-over, -1 none
    crossover_left_a: int = 0  # further cycles the hold may last
    crossover_valve_b: int = -1
    crossover_left_b: int = 0
    chamber_e2e_run: int = 0  # consecutive cycles with a rejected chamber frame (saturating)
    restart_lock: bool = False  # after SAFE: held in O until the joystick is seen neutral
    direction: int = 0  # valve pattern of the last cycle: +1 extending, -1 retracting, 0 none


class StepResult(NamedTuple):
    """What one step returns: the next state, the command and the facts worth logging."""

    state: CoreState
    outputs: Outputs
    events: tuple[Event, ...]
