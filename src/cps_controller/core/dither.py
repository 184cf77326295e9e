"""Zero-mean dither on valve currents in their proportional range.

The waveform is tabulated once over a whole number of cycles N
(``CoreParams.dither_period_cycles``), its samples shifted to an exact zero mean and scaled to a
peak of 1, so the mean over every period is zero whatever N is (a triangle or square sampled at
odd N is not zero-mean by itself).
The phase is the cycle index modulo N: deterministic, the same in live, lockstep and replay runs.

Rules (why): a closed valve stays at exactly 0 mA (the seat holds the load, dither would only
heat the coil); a fully open valve stays at exactly I_max (more would leave the valve's range,
less is pointless); in between the amplitude is reduced near both ends so the dithered current
stays in [0, I_max] *and* keeps its zero mean (clipping would shift the mean opening).
"""

from __future__ import annotations

import math

from cps_controller.core.params import DitherWaveform

__all__ = ["Dither", "waveform_table"]


def waveform_table(waveform: DitherWaveform, period_cycles: int) -> list[float]:
    """One period of the waveform: zero mean, peak |value| = 1 (all zeros if N < 2)."""
    n = period_cycles
    if n < 2:
        return [0.0] * max(1, n)
    if waveform is DitherWaveform.SINE:
        raw = [math.sin(2.0 * math.pi * k / n) for k in range(n)]
    elif waveform is DitherWaveform.SQUARE:
        raw = [1.0 if k < n / 2 else -1.0 for k in range(n)]
    else:
        raw = [1.0 - 4.0 * abs(k / n - 0.5) for k in range(n)]
    mean = sum(raw) / n
    shifted = [v - mean for v in raw]
    peak = max(abs(v) for v in shifted)
    return [v / peak for v in shifted] if peak > 0.0 else [0.0] * n


class Dither:
    """Adds the dither sample of a cycle to a current. Real-time safe (table lookup).

    Args:
        waveform: the shape of one period.
        period_cycles: its length N in control cycles (>= 1; below 2 the dither is zero).
        amplitude_ma: peak amplitude (mA, >= 0; not peak-peak).
        max_current_ma: I_max (mA): the dithered current stays in [0, I_max].
        enabled: False: every current passes unchanged.
    """

    __slots__ = ("_enabled", "_max_ma", "_n", "_peak_ma", "_table_ma")

    def __init__(self, waveform: DitherWaveform, period_cycles: int, amplitude_ma: float,
                 max_current_ma: float, enabled: bool = True) -> None:
        self._n = period_cycles
        self._table_ma = [amplitude_ma * v for v in waveform_table(waveform, self._n)]
        self._peak_ma = max(abs(v) for v in self._table_ma)
        self._enabled = enabled and self._peak_ma > 0.0
        self._max_ma = max_current_ma

    @property
    def period_cycles(self) -> int:
        """Dither period in control cycles."""
        return self._n

    def apply(self, current_ma: float, cycle: int) -> float:
        """``current_ma`` plus dither if it lies strictly inside (0, I_max); else unchanged."""
        if not self._enabled or not 0.0 < current_ma < self._max_ma:
            return current_ma
        offset = self._table_ma[cycle % self._n]
        # Scale the whole period's amplitude down near the ends rather than clip one side.
        room = min(current_ma, self._max_ma - current_ma)
        if self._peak_ma > room:
            offset *= room / self._peak_ma
        result = current_ma + offset
        if result < 0.0:
            return 0.0
        return result if result < self._max_ma else self._max_ma
