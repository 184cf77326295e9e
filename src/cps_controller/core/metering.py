"""Metering: desired flow and pressure drop -> the metering valve's current and opening (Eq. 3).

The characteristic's inverse does the work (ideal: Eq. 3 and the linear current law; measured:
the map). This module adds the bookkeeping the core reports: saturation (flow out of reach:
xi capped at 1, I_max) and a missing pressure drop (dp <= 0: held at I_max, never divided).
"""

from __future__ import annotations

from typing import NamedTuple

from cps_controller.valvemap import ValveCharacteristicModel

__all__ = ["Metering", "current_for_opening", "meter"]


class Metering(NamedTuple):
    """Result of one metering computation."""

    current_ma: float  # in {0} U [I_open, I_max]
    opening: float  # xi in [0, 1]
    saturated: bool  # flow out of reach at this dp: I_max
    no_pressure_drop: bool  # dp <= 0 (or not a number): I_max


def meter(characteristic: ValveCharacteristicModel, flow_m3_s: float, dp_pa: float) -> Metering:
    """Invert the characteristic for ``flow_m3_s`` >= 0 at ``dp_pa``. Real-time safe."""
    if not flow_m3_s > 0.0:
        return Metering(0.0, 0.0, False, False)
    max_ma = characteristic.max_current_ma
    if not dp_pa > 0.0:
        return Metering(max_ma, 1.0, False, True)
    current = characteristic.current_ma(flow_m3_s, dp_pa)
    if current >= max_ma:
        return Metering(max_ma, 1.0, True, False)
    return Metering(current, characteristic.opening(current), False, False)


def current_for_opening(opening: float, opening_current_ma: float, max_current_ma: float) -> float:
    """The current law: 0 mA closed, I_open + xi (I_max - I_open) for xi in (0, 1)."""
    if not opening > 0.0:
        return 0.0
    if opening >= 1.0:
        return max_current_ma
    return opening_current_ma + opening * (max_current_ma - opening_current_ma)
