"""Pure orifice law shared by the control core and the plant (Eq. 12 of the paper).

The static flow of a seat valve is q = xi * Q_N * r(dp) with r(dp) = sign(dp) * sqrt(|dp| / p_N).
The plant integrates stiff chamber dynamics, so it also needs a version with a finite slope at
dp = 0 (the paper's polynomial inside |dp| < Gamma). Both functions take plain floats (Pa) and
return the dimensionless root; they never raise for finite positive ``nominal_dp_pa``.
"""

from __future__ import annotations

import math

__all__ = ["orifice_root", "orifice_root_regularised"]


def orifice_root(dp_pa: float, nominal_dp_pa: float) -> float:
    """sign(dp) * sqrt(|dp| / p_N) (Eq. 12).

    ``dp_pa`` any float in Pa, ``nominal_dp_pa`` > 0 in Pa. Odd in ``dp_pa``; 0 at 0.
    """
    if dp_pa >= 0.0:
        return math.sqrt(dp_pa / nominal_dp_pa)
    return -math.sqrt(-dp_pa / nominal_dp_pa)


def orifice_root_regularised(dp_pa: float, nominal_dp_pa: float, gamma_pa: float) -> float:
    """Eq. 12 with a polynomial inside |dp| < gamma: C1-continuous, odd, finite slope at 0.

    Inside the band, with u = dp / gamma, r = sqrt(gamma / p_N) * u * (5 - u^2) / 4. The two
    coefficients make value and slope match the root at |dp| = gamma; the slope at 0 is
    5 / (4 sqrt(gamma p_N)) and the polynomial is monotone on [-gamma, gamma].
    ``gamma_pa`` <= 0 gives the exact root.
    """
    if gamma_pa <= 0.0 or abs(dp_pa) >= gamma_pa:
        return orifice_root(dp_pa, nominal_dp_pa)
    u = dp_pa / gamma_pa
    return math.sqrt(gamma_pa / nominal_dp_pa) * u * (5.0 - u * u) * 0.25
