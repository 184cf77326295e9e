"""Sensor and input supervision: every input the core uses is checked before it is believed.

Each check sets its own ``FaultFlag`` bit; none raises. The verdicts:

- Joystick: stale (age > ``timeouts.joystick_ms``, or no frame yet) -> JOYSTICK_STALE; deflection
  not finite or beyond +-100.5 % -> JOYSTICK_INVALID. Either stops the drive (state O, all valves
  closed). A rejected frame (E2E) only raises JOYSTICK_E2E: the values the core sees come from the
  last *accepted* frame, and staleness bounds their age, so a single corrupted frame need not
  stop the machine.
- Chamber pressures (one verdict per sensor): status not OK, not finite, outside
  ``[faults.pressure_min_bar, faults.pressure_max_bar]`` or above p_S + ``above_supply_margin_bar``
  -> SENSOR_A / SENSOR_B; the message stale -> CHAMBER_STALE; a rejected frame -> CHAMBER_E2E.
  Any of these is a chamber fault and triggers the fault policy (fallback or safe).
- Supply (only with ``supply.source = "measured"``): status, range, p_T >= p_S or stale ->
  SUPPLY_FAULT, and the configured p_S / p_T are used instead (they are the plausibility
  reference); a rejected frame -> SUPPLY_E2E (flag only, as for the joystick).
"""

from __future__ import annotations

from typing import NamedTuple

from cps_controller.config import BAR_TO_PA, CpsConfig, SupplySource
from cps_controller.core.joystick import DEFLECTION_LIMIT_PERCENT
from cps_controller.core.types import FaultFlag, Inputs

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
        "_margin_pa",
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
        self._margin_pa = cfg.faults.above_supply_margin_bar * BAR_TO_PA
        self._measured = cfg.supply.source is SupplySource.MEASURED
        self._fixed = SupplyVerdict(cfg.supply.supply_pressure_pa, cfg.supply.tank_pressure_pa, 0)

    def joystick_flags(self, inputs: Inputs) -> int:
        """JOYSTICK_STALE / JOYSTICK_E2E / JOYSTICK_INVALID bits."""
        flags = 0
        if not inputs.joystick_age_s <= self._joystick_timeout_s:
            flags |= FaultFlag.JOYSTICK_STALE
        if inputs.joystick_e2e_error:
            flags |= FaultFlag.JOYSTICK_E2E
        d = inputs.deflection_percent
        if not -DEFLECTION_LIMIT_PERCENT <= d <= DEFLECTION_LIMIT_PERCENT:
            flags |= FaultFlag.JOYSTICK_INVALID
        return flags

    def supply(self, inputs: Inputs) -> SupplyVerdict:
        """The supply and tank pressures to use, measured when configured and plausible."""
        if not self._measured:
            return self._fixed
        flags = 0
        if inputs.supply_e2e_error:
            flags |= FaultFlag.SUPPLY_E2E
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
            return SupplyVerdict(
                self._fixed.supply_pa, self._fixed.tank_pa, flags | FaultFlag.SUPPLY_FAULT
            )
        return SupplyVerdict(p_s, p_t, flags)

    def chamber_flags(self, inputs: Inputs, supply_pa: float) -> int:
        """SENSOR_A / SENSOR_B / CHAMBER_STALE / CHAMBER_E2E bits (0: both readings usable)."""
        flags = 0
        if not inputs.chamber_age_s <= self._chamber_timeout_s:
            flags |= FaultFlag.CHAMBER_STALE
        if inputs.chamber_e2e_error:
            flags |= FaultFlag.CHAMBER_E2E
        lo = self._min_pa
        hi = min(self._max_pa, supply_pa + self._margin_pa)
        if inputs.status_a != _OK or not lo <= inputs.pressure_a_pa <= hi:
            flags |= FaultFlag.SENSOR_A
        if inputs.status_b != _OK or not lo <= inputs.pressure_b_pa <= hi:
            flags |= FaultFlag.SENSOR_B
        return flags
