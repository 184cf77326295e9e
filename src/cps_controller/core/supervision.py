"""Sensor and input supervision: every input the core uses is checked before it is believed.

Each check sets its own ``FaultFlag`` bit; none raises. The verdicts:

- Joystick: stale (age > ``timeouts.joystick_ms``, or no frame yet) -> JOYSTICK_STALE; deflection
  not valid (``joystick.deflection_valid``: NaN or beyond +-100.5 %) -> JOYSTICK_INVALID. Either
  stops the drive (state O, all valves closed). A rejected frame (E2E) only raises JOYSTICK_E2E:
  the values the core sees come from the last *accepted* frame, and staleness bounds their age,
  so a single corrupted frame need not stop the machine.
- Chamber pressures (one verdict per sensor): status not OK, not finite or outside the sensor
  range ``[faults.pressure_min_bar, faults.pressure_max_bar]`` -> SENSOR_A / SENSOR_B; the
  message stale -> CHAMBER_STALE. These enter the fault policy (fallback or safe) at once: the
  reading of this cycle is unusable, and staleness is already debounced by its timeout. (Only
  at start-up is a frame that has not arrived yet awaited instead, for
  ``timeouts.chamber_first_frame_ms``: controller.py holds the drive in O meanwhile.)
  A rejected frame -> CHAMBER_E2E only (the flag, the last accepted values are used, as for the
  joystick); the controller counts consecutive cycles with a rejection and only
  ``faults.chamber_e2e_fault_frames`` of them mark both sensors faulty (they share one frame)
  and enter the fault policy. So persistent E2E failure marks the sensors faulty, one bad frame
  does not.
  There is deliberately no "above supply" plausibility check: a chamber above p_S is a real
  pressure (chamber B reaches about p_S A_P / A_R by intensification, A exceeds p_S under an
  overrunning load, a collapsing measured supply leaves the trapped load pressure above it).
  It is an overload, handled by the state machine (FORCE_OUT_OF_BAND, the supply-side valve
  held closed), not a sensor fault.
- Supply (only with ``supply.source = "measured"``): status, range, p_T >= p_S or stale ->
  SUPPLY_FAULT, and the configured p_S / p_T are used instead; a rejected frame -> SUPPLY_E2E
  (flag only, as for the joystick).
"""

from __future__ import annotations

from typing import NamedTuple

from cps_controller.config import CpsConfig, SupplySource
from cps_controller.core.flags import (
    CHAMBER_E2E,
    CHAMBER_STALE,
    JOYSTICK_E2E,
    JOYSTICK_INVALID,
    JOYSTICK_STALE,
    SENSOR_A,
    SENSOR_B,
    SUPPLY_E2E,
    SUPPLY_FAULT,
)
from cps_controller.core.joystick import deflection_valid
from cps_controller.core.types import Inputs
from cps_controller.units import BAR_TO_PA

__all__ = ["Supervisor", "SupplyVerdict"]

_OK = 0  # SensorStatus.OK


class SupplyVerdict(NamedTuple):
    """Supply and tank pressure to use this cycle (Pa) and the supply's fault bits."""

    supply_pa: float
    tank_pa: float
    flags: int


class Supervisor:
    """All input checks with their limits resolved once. Every method is real-time safe."""

    __slots__ = (
        "_chamber_timeout_s",
        "_fixed",
        "_joystick_timeout_s",
        "_max_pa",
        "_measured",
        "_min_pa",
        "_supply_timeout_s",
    )

    def __init__(self, cfg: CpsConfig) -> None:
        self._joystick_timeout_s = cfg.timeouts.joystick_s
        self._chamber_timeout_s = cfg.timeouts.chamber_pressures_s
        self._supply_timeout_s = cfg.timeouts.supply_pressures_s
        self._min_pa = cfg.faults.pressure_min_bar * BAR_TO_PA
        self._max_pa = cfg.faults.pressure_max_bar * BAR_TO_PA
        self._measured = cfg.supply.source is SupplySource.MEASURED
        self._fixed = SupplyVerdict(cfg.supply.supply_pressure_pa, cfg.supply.tank_pressure_pa, 0)

    def joystick_flags(self, inputs: Inputs) -> int:
        """JOYSTICK_STALE / JOYSTICK_E2E / JOYSTICK_INVALID bits."""
        flags = 0
        if not inputs.joystick_age_s <= self._joystick_timeout_s:
            flags = JOYSTICK_STALE
        if inputs.joystick_e2e_error:
            flags |= JOYSTICK_E2E
        if not deflection_valid(inputs.deflection_percent):
            flags |= JOYSTICK_INVALID
        return flags

    def supply(self, inputs: Inputs) -> SupplyVerdict:
        """The supply and tank pressures to use, measured when configured and plausible."""
        if not self._measured:
            return self._fixed
        flags = 0
        if inputs.supply_e2e_error:
            flags = SUPPLY_E2E
        p_s = inputs.pressure_s_pa
        p_t = inputs.pressure_t_pa
        lo = self._min_pa
        hi = self._max_pa
        if (
            not inputs.supply_age_s <= self._supply_timeout_s
            or inputs.status_s != _OK
            or inputs.status_t != _OK
            or not lo <= p_s <= hi
            or not lo <= p_t <= hi
            or not p_t < p_s
        ):
            return SupplyVerdict(self._fixed.supply_pa, self._fixed.tank_pa, flags | SUPPLY_FAULT)
        return SupplyVerdict(p_s, p_t, flags)

    def chamber_flags(self, inputs: Inputs) -> int:
        """SENSOR_A / SENSOR_B / CHAMBER_STALE / CHAMBER_E2E bits of this cycle (0: all good).

        CHAMBER_E2E alone is not a fault of the readings (see the module docstring).
        """
        flags = 0
        if not inputs.chamber_age_s <= self._chamber_timeout_s:
            flags = CHAMBER_STALE
        if inputs.chamber_e2e_error:
            flags |= CHAMBER_E2E
        lo = self._min_pa
        hi = self._max_pa
        if inputs.status_a != _OK or not lo <= inputs.pressure_a_pa <= hi:
            flags |= SENSOR_A
        if inputs.status_b != _OK or not lo <= inputs.pressure_b_pa <= hi:
            flags |= SENSOR_B
        return flags
