"""The orifice law of a seat valve (Eq. 12 of Kogler et al. 2023): the one home of its formula.

The static flow of a seat valve is q = K * r(dp) with the flow coefficient K = xi * Q_N (m^3/s)
and the root r(dp) = sign(dp) * sqrt(|dp| / p_N), dimensionless. The plant integrates stiff
chamber dynamics, so it uses a regularised root with a finite slope at dp = 0: inside
|dp| < Gamma the odd cubic r = s * dp * (5/4 - u^2/4), u = dp / Gamma, s = 1 / sqrt(Gamma p_N),
which matches the root's value and slope at |dp| = Gamma (C1, monotone, slope 5/4 s at 0).

Two spellings of the root outside the band, kept because each reproduces its users' results
bit for bit (tests/test_golden.py) and they differ by rounding (about 1 ulp):

- :func:`orifice_root`, sqrt(|dp| / p_N): the valve maps (forward flow and its inverse, so the
  control core through them) and the plant's flow coefficients;
- :func:`regularised_flow` and :func:`regularised_flow_conductance`, sqrt(|dp|) * (1/sqrt(p_N))
  with the reciprocal built once in :class:`RegularisedOrifice`: the plant's substeps.

Pressures are Pa, plain floats; nothing here raises for finite inputs and positive constants.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = [
    "RegularisedOrifice",
    "orifice_root",
    "orifice_root_regularised",
    "regularised_flow",
    "regularised_flow_conductance",
]


def orifice_root(dp_pa: float, nominal_dp_pa: float) -> float:
    """sign(dp) * sqrt(|dp| / p_N) (Eq. 12).

    ``dp_pa`` any float in Pa, ``nominal_dp_pa`` > 0 in Pa. Odd in ``dp_pa``; 0 at 0.
    """
    if dp_pa >= 0.0:
        return math.sqrt(dp_pa / nominal_dp_pa)
    return -math.sqrt(-dp_pa / nominal_dp_pa)


@dataclass(frozen=True, slots=True)
class RegularisedOrifice:
    """The regularised root's constants, built once (:meth:`of`) for the plant's hot loop.

    ``gamma_pa`` is the band half-width Gamma (Pa, > 0), ``inv_sqrt_nominal`` 1/sqrt(p_N)
    (1/sqrt(Pa)), ``band_scale_per_pa`` s = 1/sqrt(Gamma p_N) (1/Pa), ``inv_gamma_sq_per_pa2``
    1/Gamma^2 (1/Pa^2).
    """

    gamma_pa: float
    inv_sqrt_nominal: float
    band_scale_per_pa: float
    inv_gamma_sq_per_pa2: float

    @classmethod
    def of(cls, nominal_dp_pa: float, gamma_pa: float) -> RegularisedOrifice:
        """The constants for nominal pressure drop p_N > 0 and band half-width Gamma > 0 (Pa)."""
        return cls(
            gamma_pa,
            1.0 / math.sqrt(nominal_dp_pa),
            1.0 / math.sqrt(gamma_pa * nominal_dp_pa),
            1.0 / (gamma_pa * gamma_pa),
        )

    def root(self, dp_pa: float) -> float:
        """The regularised root r(dp) (dimensionless) at ``dp_pa`` (Pa)."""
        return regularised_flow(
            1.0, dp_pa, self.gamma_pa, self.inv_sqrt_nominal, self.band_scale_per_pa,
            self.inv_gamma_sq_per_pa2,
        )


# The two functions below take the constants as plain floats, not the dataclass: they run
# twice per open valve and substep, where an attribute read per constant would cost more
# than the arithmetic (pure CPython). Callers unpack a RegularisedOrifice once per cycle.


def regularised_flow(
    k_m3_s: float, dp_pa: float,
    gamma_pa: float, inv_sqrt_nominal: float, band_scale_per_pa: float, inv_gamma_sq_per_pa2: float,
) -> float:
    """Flow K * r(dp) (m^3/s) through a valve of flow coefficient ``k_m3_s`` at ``dp_pa``.

    r is the regularised root (module docstring); the constants are :class:`RegularisedOrifice`'s.
    """
    if dp_pa >= gamma_pa or dp_pa <= -gamma_pa:
        root = math.sqrt(abs(dp_pa)) * inv_sqrt_nominal
        return k_m3_s * root if dp_pa > 0.0 else k_m3_s * -root
    u2 = dp_pa * dp_pa * inv_gamma_sq_per_pa2
    return k_m3_s * (band_scale_per_pa * dp_pa * (1.25 - 0.25 * u2))


def regularised_flow_conductance(
    k_m3_s: float, dp_pa: float,
    gamma_pa: float, inv_sqrt_nominal: float, band_scale_per_pa: float, inv_gamma_sq_per_pa2: float,
) -> tuple[float, float]:
    """(K * r(dp), K * dr/d(dp)): the flow (m^3/s) and its conductance (m^3/s/Pa, > 0).

    The same flow as :func:`regularised_flow`, bit for bit; the conductance is what the plant's
    Jacobian needs (a valve's flow falls as the pressure behind it rises).
    """
    if dp_pa >= gamma_pa or dp_pa <= -gamma_pa:
        root = math.sqrt(abs(dp_pa)) * inv_sqrt_nominal
        if dp_pa < 0.0:
            root = -root
        return k_m3_s * root, k_m3_s * (root / (2.0 * dp_pa))
    u2 = dp_pa * dp_pa * inv_gamma_sq_per_pa2
    return (
        k_m3_s * (band_scale_per_pa * dp_pa * (1.25 - 0.25 * u2)),
        k_m3_s * (band_scale_per_pa * (1.25 - 0.75 * u2)),
    )


def orifice_root_regularised(dp_pa: float, nominal_dp_pa: float, gamma_pa: float) -> float:
    """The regularised root from p_N and Gamma (Pa), spelled as :func:`orifice_root` outside
    the band; ``gamma_pa`` <= 0 gives the exact root. For references and tests: the plant's
    hot loop uses :func:`regularised_flow` with the constants built once.
    """
    if gamma_pa <= 0.0 or abs(dp_pa) >= gamma_pa:
        return orifice_root(dp_pa, nominal_dp_pa)
    return RegularisedOrifice.of(nominal_dp_pa, gamma_pa).root(dp_pa)
