"""The load-sensing demand: the pump pressure the driving axes need, sent to the pump controller.

A driving axis meters its inflow with the supply-side valve, so the supply must exceed the
inflow chamber's pressure (its load pressure) by enough to pass the flow it asks for:

    need_i = p_load_i + max(margin_i, 1.25 p_N (Q_i / Q_N)^2)

with p_load the chamber the supply meters into (A in I_R, I_F and FALLBACK extending, B in III
and FALLBACK retracting), margin_i the axis's configured metering margin (Pa), and the second
term the drop at which the fully open valve (Q_N at p_N) passes the axis's flow Q_i, with 25 %
left for control. The demand sent is the largest need, at least ``standby_pa``; with no axis
driving the pump is asked for standby. An axis whose load pressure is not known (a chamber
sensor fault: NaN) but that drives in FALLBACK asks for ``unknown_load_pa`` (the relief
setting, say): without a reading only full pressure is sure to move it.
"""

from __future__ import annotations

from typing import Final

from cps_controller.core.types import ControlState

__all__ = ["CONTROL_RESERVE", "axis_need_pa", "demand_pa"]

_S = ControlState
# The states as plain ints (an IntEnum member's lookup costs as much as the comparison).
_I_R: Final = int(_S.I_R)
_I_F: Final = int(_S.I_F)
_III: Final = int(_S.III)
_FALLBACK: Final = int(_S.FALLBACK)
#: Share of the fully open valve's drop added so the metering valve is not at its stop.
CONTROL_RESERVE = 1.25


def axis_need_pa(state: int, v_d_m_s: float, pressure_a_pa: float, pressure_b_pa: float,
                 flow_m3_s: float, margin_pa: float, nominal_flow_m3_s: float,
                 nominal_drop_pa: float, unknown_load_pa: float) -> float:
    """The supply pressure (Pa, absolute) one axis needs; 0.0 when it takes no pump flow."""
    if flow_m3_s <= 0.0:
        return 0.0
    if state in (_I_R, _I_F) or (state == _FALLBACK and v_d_m_s > 0.0):
        load_pa = pressure_a_pa
    elif state in (_III, _FALLBACK):
        load_pa = pressure_b_pa
    else:
        return 0.0
    if load_pa != load_pa:  # NaN: no reading
        return unknown_load_pa
    ratio = flow_m3_s / nominal_flow_m3_s
    valve_pa = CONTROL_RESERVE * nominal_drop_pa * ratio * ratio
    return load_pa + (margin_pa if margin_pa > valve_pa else valve_pa)


def demand_pa(needs_pa: tuple[float, ...] | list[float], standby_pa: float,
              max_pa: float) -> tuple[float, bool]:
    """(the demand in Pa, standby?) from each axis's :func:`axis_need_pa`: the largest need
    clamped to [standby_pa, max_pa]; standby when no axis needs anything."""
    need = 0.0
    for n in needs_pa:
        if n > need:
            need = n
    if need <= 0.0:
        return standby_pa, True
    if need < standby_pa:
        return standby_pa, False
    return (max_pa if need > max_pa else need), False
