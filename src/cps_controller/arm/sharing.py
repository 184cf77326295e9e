"""Flow sharing: the pump flow each axis's state and v_d ask for, and the scale that fits them
into what the pump gives.

Pump flow of one axis (m^3/s), by the state its core chose (Table 1, core/quadrant.py):

| state    | valves open to the supply       | pump flow        |
|----------|---------------------------------|------------------|
| I_R      | PA meters in, PB returns B's oil | (A_P - A_R) v_d  |
| I_F      | PA meters in                    | A_P v_d          |
| III      | PB meters in                    | A_R abs(v_d)     |
| II, IV   | none: the load drives, oil from tank refills the other chamber | 0 |
| FALLBACK | PA (extending) or PB (retracting), coupled edges | A_P v_d or A_R abs(v_d) |
| O, SAFE  | none                            | 0                |

Braking axes take no pump flow and are never scaled. When the driving axes together ask for
more than ``available_m3_s``, :func:`share` scales them: with equal weights (proportional, the
default) every driving axis by the same factor, so the ratio between the operator's commands is
kept exactly; with weights (priority), by water-filling: each driving axis i gets
min(1, lambda * w_i) with lambda chosen so that the flows add up to what is available; an axis
with a larger weight keeps more of its demand, and none stalls (every weight is > 0).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Final

from cps_controller.core.types import ControlState

__all__ = ["NO_PUMP_FLOW", "flow_areas_m2", "pump_flow_m3_s", "share"]

_S = ControlState
#: The states :func:`pump_flow_m3_s` gives 0 for whatever v_d: a caller may skip the call.
NO_PUMP_FLOW: Final = frozenset({_S.O, _S.SAFE, _S.II, _S.IV})
# The states as plain ints: an IntEnum member's lookup on its class costs about as much as the
# comparison itself, in either build, and these run for every driving axis every cycle.
_I_R: Final = int(_S.I_R)
_I_F: Final = int(_S.I_F)
_III: Final = int(_S.III)
_FALLBACK: Final = int(_S.FALLBACK)


def pump_flow_m3_s(state: int, v_d_m_s: float, piston_area_m2: float,
                   rod_area_m2: float) -> float:
    """The pump flow (m^3/s, >= 0) an axis in ``state`` asks for at velocity v_d (m/s)."""
    if v_d_m_s != v_d_m_s:  # NaN: nothing asked
        return 0.0
    if state == _I_F:
        return piston_area_m2 * abs(v_d_m_s)
    if state == _I_R:
        return (piston_area_m2 - rod_area_m2) * abs(v_d_m_s)
    if state == _III:
        return rod_area_m2 * abs(v_d_m_s)
    if state == _FALLBACK:
        return (piston_area_m2 if v_d_m_s > 0.0 else rod_area_m2) * abs(v_d_m_s)
    return 0.0


def flow_areas_m2(piston_area_m2: float,
                  rod_area_m2: float) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """:func:`pump_flow_m3_s` as a table: per state (indexed by its ``ControlState`` value) the
    area (m^2) that times abs(v_d) gives the pump flow, for v_d > 0 and for v_d <= 0; 0.0
    where the state takes no pump flow. A caller that steps every cycle looks the area up
    instead of calling (tests/test_arm_sharing.py holds the two equal)."""
    extending = [0.0] * len(ControlState)
    extending[_I_F] = piston_area_m2
    extending[_I_R] = piston_area_m2 - rod_area_m2
    extending[_III] = rod_area_m2
    retracting = list(extending)
    extending[_FALLBACK] = piston_area_m2
    retracting[_FALLBACK] = rod_area_m2
    return tuple(extending), tuple(retracting)


def share(demands_m3_s: Sequence[float], weights: Sequence[float],
          available_m3_s: float) -> tuple[float, ...]:
    """The scale (0, 1] of each axis's v_d so that the demands fit in ``available_m3_s``.

    ``demands_m3_s`` are :func:`pump_flow_m3_s` per axis (0: braking or at rest: scale 1);
    ``weights`` > 0 per axis (all equal: proportional). When the demands fit, every scale is
    1.0 exactly. Otherwise sum(scale_i * demand_i) == available (to rounding) and every
    demanding axis keeps a scale > 0 while ``available_m3_s`` > 0 (the configuration requires a
    pump flow > 0; 0 or NaN here would give the demanding axes 0, never a reversal).
    """
    total = 0.0
    for d in demands_m3_s:
        total += d
    if total <= available_m3_s:
        return (1.0,) * len(demands_m3_s)
    available = available_m3_s if available_m3_s > 0.0 else 0.0
    active = [i for i, d in enumerate(demands_m3_s) if d > 0.0]
    scales = [1.0] * len(demands_m3_s)
    first = weights[active[0]]
    if all(weights[i] == first for i in active):
        factor = available / total
        for i in active:
            scales[i] = factor
        return tuple(scales)
    # Water-filling: raise lambda until the flows fill ``available``; axes saturate at 1 in
    # order of 1 / w (the largest weights first).
    order = sorted(active, key=lambda i: -weights[i])
    saturated = 0.0  # flow of the axes already at scale 1
    lam = 0.0
    for n, i in enumerate(order):
        rest = order[n:]
        weighted = sum(weights[j] * demands_m3_s[j] for j in rest)
        lam = (available - saturated) / weighted
        if lam * weights[i] < 1.0:
            break
        saturated += demands_m3_s[i]  # this one gets all it asks for; fill the rest
        lam = 1.0 / weights[i]
    for i in active:
        scales[i] = min(1.0, lam * weights[i])
    return tuple(scales)
