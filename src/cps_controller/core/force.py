"""Load force (Eq. 2), the lifted-tank threshold and the force bands of Table 1.

The effective power of Eq. 1, P = (F - F_0) v, is not computed: its sign is all the state
machine needs, and that is the sign of (F - F_0) times the direction (transitions.py).

All forces in N, pressures in Pa (absolute), areas in m^2. Pure functions of plain floats.
"""

from __future__ import annotations

from typing import NamedTuple

__all__ = ["ForceBands", "force_bands", "load_force_n"]


def load_force_n(
    pressure_a_pa: float, pressure_b_pa: float, area_p_m2: float, area_r_m2: float
) -> float:
    """F = p_A A_P - p_B A_R (Eq. 2): positive pushes the rod in (compressive load)."""
    return pressure_a_pa * area_p_m2 - pressure_b_pa * area_r_m2


class ForceBands(NamedTuple):
    """The force limits of Table 1 at one supply / tank pressure pair (N)."""

    f0_n: float  # p_T (A_P - A_R): both chambers at tank
    rapid_max_n: float  # p_S (A_P - A_R): the most I_R can hold
    force_max_n: float  # p_S A_P - p_T A_R: the most I_F and II can hold
    min_n: float  # -p_S A_R + p_T A_P: the least III and IV can hold


def force_bands(supply_pa: float, tank_pa: float, area_p_m2: float, area_r_m2: float) -> ForceBands:
    """Table 1's force limits for supply ``supply_pa`` > tank ``tank_pa`` (Pa)."""
    return ForceBands(
        tank_pa * (area_p_m2 - area_r_m2),
        supply_pa * (area_p_m2 - area_r_m2),
        supply_pa * area_p_m2 - tank_pa * area_r_m2,
        tank_pa * area_p_m2 - supply_pa * area_r_m2,
    )
