"""Units and cycles: the factors between engineering and SI units, and the one rule that turns a
duration into a whole number of control cycles.

Files speak engineering units (bar, cm², l/min, mm, ms, kN); the core and the plant compute in SI
(Pa, m², m³/s, m, s, N). Every conversion goes through a factor named here, so a value is
converted once, at the edge, and the same way everywhere.

The control period is a :class:`Period`, built once from the configuration and passed to whoever
needs it (never re-derived from milliseconds in another module). Durations become cycles only
through :meth:`Period.cycles`, which says in its ``rounding`` argument what the count means:

* ``"at_least"``: the fewest whole cycles that last at least the duration (a dwell, a time-out
  judged in cycles, a settling time);
* ``"at_most"``: the most whole cycles that do not exceed it (a window that must never be
  longer than configured, such as the cross-over);
* ``"nearest"``: the nearest whole number (a ramp, a waveform's period), ties to even.

The exact cases stay exact: 100 ms over 1.5 ms is 67 cycles at least and 66 at most, 9 ms is
6 either way. A relative slack of 1e-9 absorbs the decimal representation of the operands
(0.009 / 0.0015 is 5.999999999999999 in binary floating point).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final, Literal

BAR_TO_PA: Final = 1.0e5
PA_TO_BAR: Final = 1.0e-5
CM2_TO_M2: Final = 1.0e-4
L_MIN_TO_M3_S: Final = 1.0e-3 / 60.0
M3_S_TO_L_MIN: Final = 60_000.0
L_TO_M3: Final = 1.0e-3
MM_TO_M: Final = 1.0e-3
M_TO_MM: Final = 1.0e3
MS_TO_S: Final = 1.0e-3
S_TO_NS: Final = 1_000_000_000
KN_TO_N: Final = 1.0e3
N_TO_KN: Final = 1.0e-3

Rounding = Literal["at_least", "at_most", "nearest"]
_SLACK: Final = 1e-9


def cycles_of(duration_s: float, period_s: float, rounding: Rounding) -> int:
    """``duration_s`` as a whole number of ``period_s`` cycles (see the module docstring).

    Both in seconds, ``period_s`` > 0; a negative duration counts as 0. Never below 0.
    """
    ratio = max(0.0, duration_s) / period_s
    if rounding == "at_least":
        return max(0, math.ceil(ratio - _SLACK))
    if rounding == "at_most":
        return max(0, math.floor(ratio + _SLACK))
    return max(0, round(ratio))


@dataclass(frozen=True, slots=True)
class Period:
    """The control period in the three forms its users need, derived once.

    ``s`` (seconds, float) is what the arithmetic of the core and the plant uses, ``ns``
    (integer nanoseconds) what the clocks and the cycle grid use, ``ms`` what files and messages
    show. Build it with :meth:`from_ms`.
    """

    ms: float
    s: float
    ns: int

    @classmethod
    def from_ms(cls, period_ms: float) -> Period:
        """A period of ``period_ms`` milliseconds (> 0)."""
        return cls(ms=period_ms, s=period_ms * MS_TO_S, ns=round(period_ms * 1_000_000))

    def cycles(self, duration_s: float, rounding: Rounding) -> int:
        """``duration_s`` in whole cycles of this period (:func:`cycles_of`)."""
        return cycles_of(duration_s, self.s, rounding)


# --- units of CAN signals ------------------------------------------------------------------
# The controller's edge speaks bar, mA, %, mm, mm/s and kN (the contract's DBC units); a DBC
# signal in another unit is converted by the factor below, once, when its codec is built.
PSI_TO_BAR: Final = 0.06894757293168361  # 6894.757293168361 Pa (1 lbf/in²)

#: Per quantity: the unit the controller speaks and the factors to it from each known unit
#: string (matched case-insensitively, blanks stripped; "‰" and "permille" are per mille).
SIGNAL_UNITS: Final[dict[str, tuple[str, dict[str, float]]]] = {
    "pressure": ("bar", {"bar": 1.0, "mbar": 1e-3, "kpa": 1e-2, "mpa": 10.0, "psi": PSI_TO_BAR}),
    "current": ("mA", {"ma": 1.0, "a": 1000.0}),
    "ratio": ("%", {"%": 1.0, "‰": 0.1, "permille": 0.1, "per mille": 0.1}),
    "length": ("mm", {"mm": 1.0, "m": 1000.0}),
    "speed": ("mm/s", {"mm/s": 1.0, "m/s": 1000.0}),
    "force": ("kN", {"kn": 1.0, "n": 1e-3}),
}


def signal_unit_factor(quantity: str, unit: str) -> float | None:
    """The factor from ``unit`` to the controller's unit of ``quantity`` (a key of
    :data:`SIGNAL_UNITS`), or None for a unit not known for that quantity (or empty)."""
    _target, factors = SIGNAL_UNITS[quantity]
    return factors.get(unit.strip().lower())
