"""Load models: piecewise ramp profiles in time and the bucket stick's gravity load in position.

Sign convention of Eq. 6: ``m*v' = p_A*A_P - p_B*A_R - d_v*v - F_load``; a compressive load
(resisting extension) is positive, a tensile (pulling) load negative. Newtons, seconds, metres.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Breakpoint:
    """From ``time_s`` on, move linearly to ``value`` within ``ramp_s`` (0 = a step)."""

    time_s: float
    value: float
    ramp_s: float = 0.0


class RampProfile:
    """A signal that starts at ``initial`` and ramps to each breakpoint's value in turn.

    Breakpoints must be in time order; a ramp still running when the next breakpoint starts is
    cut off there (the next ramp starts from the value reached). Evaluation is O(n) in the
    number of breakpoints, which scenarios keep small.
    """

    def __init__(self, breakpoints: Sequence[Breakpoint], initial: float = 0.0) -> None:
        times = [b.time_s for b in breakpoints]
        if any(b < a for a, b in itertools.pairwise(times)):
            raise ValueError(f"breakpoints must be in time order, got times {times}")
        if any(b.ramp_s < 0.0 for b in breakpoints):
            raise ValueError("ramp_s must be >= 0")
        self.breakpoints = tuple(breakpoints)
        self.initial = initial
        # Value at which each ramp starts, resolved once.
        starts: list[float] = []
        value = initial
        for k, bp in enumerate(self.breakpoints):
            starts.append(value)
            end_s = (
                self.breakpoints[k + 1].time_s if k + 1 < len(self.breakpoints) else math.inf
            )
            value = _ramp_value(value, bp, end_s)
        self._starts = tuple(starts)

    def __call__(self, time_s: float) -> float:
        """Value at ``time_s``."""
        value = self.initial
        for bp, start in zip(self.breakpoints, self._starts, strict=True):
            if time_s < bp.time_s:
                break
            value = _ramp_value(start, bp, time_s)
        return value


def _ramp_value(start: float, bp: Breakpoint, time_s: float) -> float:
    if bp.ramp_s <= 0.0 or time_s >= bp.time_s + bp.ramp_s:
        return bp.value
    share = (time_s - bp.time_s) / bp.ramp_s
    return start + (bp.value - start) * share


@dataclass(frozen=True, slots=True)
class GravityLoad:
    """Gravity on a pivoting arm seen at the cylinder: ``F(x) = -peak_force_n * cos(theta(x))``.

    ``theta`` runs linearly from ``angle_retracted_rad`` at x = 0 to ``angle_extended_rad`` at
    x = ``stroke_m``: at 0 rad the arm is horizontal (largest moment), near pi/2 nearly
    vertical (hardly any). ``peak_force_n`` >= 0 pulls the rod out (tensile, hence the sign).
    """

    peak_force_n: float
    angle_retracted_rad: float
    angle_extended_rad: float
    stroke_m: float

    def force_n(self, position_m: float) -> float:
        """Load force (N, tensile negative) at piston position ``position_m`` (m)."""
        share = min(max(position_m / self.stroke_m, 0.0), 1.0)
        span = self.angle_extended_rad - self.angle_retracted_rad
        theta = self.angle_retracted_rad + span * share
        return -self.peak_force_n * math.cos(theta)
