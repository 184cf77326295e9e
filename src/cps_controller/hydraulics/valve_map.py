"""Static flow characteristic of one 2/2 seat-type valve: ideal and measured, forward and inverse.

Shared by the control core (inverse: desired flow and pressure drop -> current) and the plant
(forward: current and pressure drop -> flow). Everything is SI (m^3/s, Pa) except currents in mA.

Conventions both implementations follow:

- Below or at the opening current ``opening_current_ma`` the poppet does not move: no flow.
- ``opening(current_ma)`` is the normalised opening xi = (I - I_open) / (I_max - I_open) in [0, 1].
- Forward flow is odd in the pressure drop: a seat valve passes both ways.
- The inverse never divides by a non-positive pressure drop: for dp <= 0 (the singularity of
  Fig. 7b, where the characteristic asks for infinite opening) it returns I_max, as it does for a
  flow out of reach. A request for no flow returns 0 mA (closed, the seat holds).

The measured map (Fig. 7b) is stored as a grid: currents (ascending, mA), pressure drops
(ascending, > 0 Pa) and a flow matrix, one row per pressure drop. It is interpolated on the
*flow coefficient* k = q / sqrt(dp): linearly in current within a row and linearly in dp between
rows. Below the smallest tabulated pressure drop and above the largest the coefficient of the end
row is kept, so the flow scales with sqrt(dp) there (the orifice law extrapolates; a straight line
in q would not). Both directions use the same cell and weights, so forward(inverse(q)) == q up to
rounding wherever q is reachable. Lookups use plain floats, ``bisect`` and a short binary search
over prebuilt lists: no numpy, no allocation, a few microseconds per call.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

from cps_controller.errors import ValveMapError
from cps_controller.hydraulics.orifice import orifice_root

__all__ = [
    "GridProblem",
    "IdealValve",
    "MeasuredValveMap",
    "ValveCharacteristicModel",
    "check_grid",
]

MIN_PRESSURE_DROPS = 2
MIN_CURRENTS_ABOVE_OPENING = 2


@runtime_checkable
class ValveCharacteristicModel(Protocol):
    """A valve's static characteristic: current law, forward flow and its inverse."""

    opening_current_ma: float  # below/at this the poppet does not move: no flow
    max_current_ma: float  # fully open

    def opening(self, current_ma: float) -> float:
        """Normalised opening xi in [0, 1] from the current law: 0 at <= I_open,
        (I - I_open) / (I_max - I_open) between, 1 at >= I_max."""
        ...

    def flow_m3_s(self, current_ma: float, dp_pa: float) -> float:
        """Forward static flow in the direction of dp (odd in dp: dp < 0 gives negative flow,
        the seat valve passes both ways), 0 for current <= I_open; the exact root of Eq. 12
        (the plant regularises it near dp = 0 itself, hydraulics.orifice)."""
        ...

    def current_ma(self, flow_m3_s: float, dp_pa: float) -> float:
        """Inverse for metering: the current that passes flow >= 0 at dp > 0. 0.0 for flow <= 0;
        I_max when the flow is out of reach or dp <= 0 (never divides); result in
        {0} U [I_open, I_max]."""
        ...


def _opening(current_ma: float, opening_ma: float, max_ma: float) -> float:
    if not current_ma > opening_ma:  # also NaN: a current we cannot trust opens nothing
        return 0.0
    if current_ma >= max_ma:
        return 1.0
    return (current_ma - opening_ma) / (max_ma - opening_ma)


class IdealValve:
    """Square-root orifice: q = xi * Q_N * sign(dp) sqrt(|dp| / p_N), xi by Eq. 3.

    Current law (the plant uses it too): I = I_open + xi (I_max - I_open) for xi in (0, 1],
    0 mA when closed.

    Args:
        nominal_flow_m3_s: Q_N > 0, flow fully open at the nominal pressure drop.
        nominal_pressure_drop_pa: p_N > 0.
        opening_current_ma: I_open >= 0, current before the poppet moves.
        max_current_ma: I_max > I_open, fully open.
    """

    __slots__ = ("_p_n", "_q_n", "_span_ma", "max_current_ma", "opening_current_ma")

    def __init__(
        self,
        nominal_flow_m3_s: float,
        nominal_pressure_drop_pa: float,
        opening_current_ma: float,
        max_current_ma: float,
    ) -> None:
        if not (nominal_flow_m3_s > 0.0 and math.isfinite(nominal_flow_m3_s)):
            raise ValveMapError(f"nominal_flow_m3_s = {nominal_flow_m3_s!r}: expected > 0")
        if not (nominal_pressure_drop_pa > 0.0 and math.isfinite(nominal_pressure_drop_pa)):
            raise ValveMapError(
                f"nominal_pressure_drop_pa = {nominal_pressure_drop_pa!r}: expected > 0"
            )
        if not (0.0 <= opening_current_ma < max_current_ma and math.isfinite(max_current_ma)):
            raise ValveMapError(
                f"opening_current_ma = {opening_current_ma!r}, max_current_ma = "
                f"{max_current_ma!r}: expected 0 <= opening < max"
            )
        self._q_n = float(nominal_flow_m3_s)
        self._p_n = float(nominal_pressure_drop_pa)
        self.opening_current_ma = float(opening_current_ma)
        self.max_current_ma = float(max_current_ma)
        self._span_ma = self.max_current_ma - self.opening_current_ma

    def __repr__(self) -> str:
        return (
            f"IdealValve(nominal_flow_m3_s={self._q_n!r}, nominal_pressure_drop_pa={self._p_n!r}, "
            f"opening_current_ma={self.opening_current_ma!r}, "
            f"max_current_ma={self.max_current_ma!r})"
        )

    def opening(self, current_ma: float) -> float:
        """Normalised opening xi in [0, 1] (0 at <= I_open, 1 at >= I_max)."""
        return _opening(current_ma, self.opening_current_ma, self.max_current_ma)

    def flow_m3_s(self, current_ma: float, dp_pa: float) -> float:
        """Flow in m^3/s, odd in ``dp_pa``; 0 for current <= I_open."""
        xi = _opening(current_ma, self.opening_current_ma, self.max_current_ma)
        if xi == 0.0:
            return 0.0
        return xi * self._q_n * orifice_root(dp_pa, self._p_n)

    def current_ma(self, flow_m3_s: float, dp_pa: float) -> float:
        """Current in mA passing ``flow_m3_s`` at ``dp_pa`` (Eq. 3 and the current law)."""
        if not flow_m3_s > 0.0:
            return 0.0
        if not dp_pa > 0.0:
            return self.max_current_ma
        full_flow = self._q_n * orifice_root(dp_pa, self._p_n)
        if not full_flow > 0.0:  # dp so small that the root underflows: the singularity
            return self.max_current_ma
        xi = flow_m3_s / full_flow
        if not xi < 1.0:  # out of reach (also inf / NaN from a huge flow)
            return self.max_current_ma
        return self.opening_current_ma + xi * self._span_ma


@dataclass(frozen=True, slots=True)
class GridProblem:
    """The first defect of a map grid: row = pressure-drop index, col = current index (or -1)."""

    row: int
    col: int
    column: str  # which quantity is at fault: current_mA, pressure_drop_bar or flow_l_min
    message: str


def check_grid(
    currents_ma: Sequence[float],
    pressure_drops_pa: Sequence[float],
    flows_m3_s: Sequence[Sequence[float]],
    opening_current_ma: float | None = None,
) -> GridProblem | None:
    """Return the first problem of a map grid, or None if it is usable.

    Checks, in this order: enough points, finite values, strictly ascending currents (>= 0) and
    pressure drops (> 0), a full matrix, flows >= 0 and non-decreasing in current at each
    pressure drop, zero flow at every current <= the opening current (derived as the largest
    current with zero flow everywhere when not given; it must be a grid current), enough
    currents above it, and some flow somewhere.
    """
    n_i = len(currents_ma)
    problem = _axes_problem(currents_ma, pressure_drops_pa)
    if problem is None:
        problem = _flows_problem(flows_m3_s, len(pressure_drops_pa), n_i)
    if problem is not None:
        return problem
    if opening_current_ma is None:
        i_open = _derived_opening_index(flows_m3_s, n_i)
        if i_open < 0:
            return GridProblem(
                0,
                0,
                "flow_l_min",
                "no current with zero flow: the map must include the closed valve",
            )
    else:
        i_open, problem = _given_opening(currents_ma, flows_m3_s, opening_current_ma)
        if problem is not None:
            return problem
    if n_i - 1 - i_open < MIN_CURRENTS_ABOVE_OPENING:
        return GridProblem(
            -1,
            -1,
            "current_mA",
            f"{n_i - 1 - i_open} current(s) above the opening current; need at "
            f"least {MIN_CURRENTS_ABOVE_OPENING}",
        )
    if all(row[-1] == 0.0 for row in flows_m3_s):
        return GridProblem(-1, n_i - 1, "flow_l_min", "the valve never passes flow")
    return None


def _axes_problem(
    currents_ma: Sequence[float], pressure_drops_pa: Sequence[float]
) -> GridProblem | None:
    """The first problem of the two axes: enough pressure drops, both finite and ascending."""
    n_dp = len(pressure_drops_pa)
    if n_dp < MIN_PRESSURE_DROPS:
        return GridProblem(
            -1,
            -1,
            "pressure_drop_bar",
            f"{n_dp} pressure drop(s); need at least {MIN_PRESSURE_DROPS}",
        )
    for i, c in enumerate(currents_ma):
        if not (math.isfinite(c) and c >= 0.0):
            return GridProblem(-1, i, "current_mA", f"current {c!r}: expected finite >= 0")
        if i and not c > currents_ma[i - 1]:
            return GridProblem(-1, i, "current_mA", f"currents not strictly ascending at {c!r}")
    for j, d in enumerate(pressure_drops_pa):
        if not (math.isfinite(d) and d > 0.0):
            return GridProblem(
                j, -1, "pressure_drop_bar", f"pressure drop {d!r} Pa: expected finite > 0"
            )
        if j and not d > pressure_drops_pa[j - 1]:
            return GridProblem(
                j, -1, "pressure_drop_bar", f"pressure drops not strictly ascending at {d!r} Pa"
            )
    return None


def _flows_problem(
    flows_m3_s: Sequence[Sequence[float]], n_dp: int, n_i: int
) -> GridProblem | None:
    """The first problem of the flow matrix: its shape, finite flows >= 0, monotone rows."""
    if len(flows_m3_s) != n_dp:
        return GridProblem(
            -1, -1, "flow_l_min", f"{len(flows_m3_s)} flow rows for {n_dp} pressure drops"
        )
    for j, row in enumerate(flows_m3_s):
        if len(row) != n_i:
            return GridProblem(j, -1, "flow_l_min", f"{len(row)} flows for {n_i} currents")
        for i, q in enumerate(row):
            if not (math.isfinite(q) and q >= 0.0):
                return GridProblem(j, i, "flow_l_min", f"flow {q!r}: expected finite >= 0")
            if i and q < row[i - 1]:
                return GridProblem(
                    j, i, "flow_l_min", "flow decreases with current (the map must be monotone)"
                )
    return None


def _given_opening(
    currents_ma: Sequence[float], flows_m3_s: Sequence[Sequence[float]], opening_current_ma: float
) -> tuple[int, GridProblem | None]:
    """The grid index of a given opening current, and the first problem with it: not a grid
    current, or flow at or below it."""
    i_open = -1
    for i, c in enumerate(currents_ma):
        if c == opening_current_ma:
            i_open = i
    if i_open < 0:
        return i_open, GridProblem(
            -1,
            -1,
            "current_mA",
            f"opening current {opening_current_ma!r} mA is not a grid current",
        )
    for j, row in enumerate(flows_m3_s):
        for i in range(i_open + 1):
            if row[i] != 0.0:
                return i_open, GridProblem(
                    j,
                    i,
                    "flow_l_min",
                    f"flow {row[i]!r} at or below the opening current "
                    f"{opening_current_ma!r} mA: expected 0",
                )
    return i_open, None


def _derived_opening_index(flows: Sequence[Sequence[float]], n_i: int) -> int:
    i_open = -1
    for i in range(n_i):
        if all(row[i] == 0.0 for row in flows):
            i_open = i
        else:
            break
    return i_open


class MeasuredValveMap:
    """A measured static characteristic (Fig. 7b) on a grid, interpolated and inverted.

    Args:
        currents_ma: strictly ascending currents, mA; the last one is I_max.
        pressure_drops_pa: strictly ascending pressure drops, Pa, all > 0.
        flows_m3_s: flows, m^3/s, one row per pressure drop, one column per current; >= 0,
            non-decreasing along each row, zero at or below the opening current.
        opening_current_ma: a grid current; default: the largest current with zero flow at every
            pressure drop.
        source: free text describing where the data came from (kept for reports).

    Raises:
        ValveMapError: naming the pressure-drop row and current column at fault.
    """

    __slots__ = (
        "_coeff",
        "_currents",
        "_dps",
        "_i_open",
        "_last",
        "_last_dp",
        "_span_ma",
        "max_current_ma",
        "opening_current_ma",
        "source",
    )

    def __init__(
        self,
        currents_ma: Sequence[float],
        pressure_drops_pa: Sequence[float],
        flows_m3_s: Sequence[Sequence[float]],
        opening_current_ma: float | None = None,
        source: str = "",
    ) -> None:
        currents = [float(c) for c in currents_ma]
        dps = [float(d) for d in pressure_drops_pa]
        flows = [[float(q) for q in row] for row in flows_m3_s]
        problem = check_grid(currents, dps, flows, opening_current_ma)
        if problem is not None:
            where = []
            if problem.row >= 0:
                where.append(f"pressure drop {dps[problem.row] / 1e5:g} bar (row {problem.row})")
            if problem.col >= 0 and problem.col < len(currents):
                where.append(f"current {currents[problem.col]:g} mA (column {problem.col})")
            at = (" at " + ", ".join(where)) if where else ""
            raise ValveMapError(f"valve map{at}: {problem.column}: {problem.message}")
        if opening_current_ma is None:
            i_open = _derived_opening_index(flows, len(currents))
        else:
            i_open = currents.index(float(opening_current_ma))
        self._currents = currents
        self._dps = dps
        self._last = len(currents) - 1
        self._last_dp = len(dps) - 1
        self._i_open = i_open
        # Flow coefficient k = q / sqrt(dp): nearly independent of dp for an orifice, so linear
        # interpolation between pressure-drop rows is accurate and the end rows extrapolate
        # with the square-root law.
        self._coeff = [
            [q / orifice_root(d, 1.0) for q in row] for row, d in zip(flows, dps, strict=True)
        ]
        self.opening_current_ma = currents[i_open]
        self.max_current_ma = currents[-1]
        self._span_ma = self.max_current_ma - self.opening_current_ma
        self.source = source

    def __repr__(self) -> str:
        return (
            f"MeasuredValveMap({len(self._dps)} pressure drops x {len(self._currents)} currents, "
            f"opening_current_ma={self.opening_current_ma!r}, "
            f"max_current_ma={self.max_current_ma!r})"
        )

    @property
    def currents_ma(self) -> tuple[float, ...]:
        """The current grid, mA."""
        return tuple(self._currents)

    @property
    def pressure_drops_pa(self) -> tuple[float, ...]:
        """The pressure-drop grid, Pa."""
        return tuple(self._dps)

    def opening(self, current_ma: float) -> float:
        """Normalised opening xi in [0, 1] (0 at <= I_open, 1 at >= I_max)."""
        return _opening(current_ma, self.opening_current_ma, self.max_current_ma)

    def _dp_cell(self, dp_abs_pa: float) -> tuple[int, float]:
        dps = self._dps
        if dp_abs_pa <= dps[0]:
            return 0, 0.0
        if dp_abs_pa >= dps[-1]:
            return self._last_dp, 0.0
        j = bisect_right(dps, dp_abs_pa) - 1
        return j, (dp_abs_pa - dps[j]) / (dps[j + 1] - dps[j])

    def flow_m3_s(self, current_ma: float, dp_pa: float) -> float:
        """Flow in m^3/s, odd in ``dp_pa``; 0 for current <= I_open; NaN dp gives NaN."""
        if not current_ma > self.opening_current_ma:
            return 0.0
        currents = self._currents
        if current_ma >= self.max_current_ma:
            i = self._last - 1
            t = 1.0
        else:
            i = bisect_right(currents, current_ma) - 1
            t = (current_ma - currents[i]) / (currents[i + 1] - currents[i])
        dp_abs = abs(dp_pa)
        if dp_abs != dp_abs:
            return math.nan
        j, w = self._dp_cell(dp_abs)
        row = self._coeff[j]
        k = row[i] + t * (row[i + 1] - row[i])
        if w > 0.0:
            row1 = self._coeff[j + 1]
            k1 = row1[i] + t * (row1[i + 1] - row1[i])
            k += w * (k1 - k)
        # orifice_root with p_N = 1 Pa is sign(dp) sqrt(|dp|): the coefficient is per sqrt(Pa).
        return k * orifice_root(dp_pa, 1.0)

    def current_ma(self, flow_m3_s: float, dp_pa: float) -> float:
        """Current in mA passing ``flow_m3_s`` at ``dp_pa``; see the module docstring."""
        if not flow_m3_s > 0.0:
            return 0.0
        if not dp_pa > 0.0:
            return self.max_current_ma
        target = flow_m3_s / orifice_root(dp_pa, 1.0)  # per sqrt(Pa), as the coefficients
        j, w = self._dp_cell(dp_pa)
        row = self._coeff[j]
        row1 = self._coeff[j + 1] if w > 0.0 else row
        hi = self._last
        if not target <= row[hi] + w * (row1[hi] - row[hi]):  # out of reach (or NaN)
            return self.max_current_ma
        lo = self._i_open  # the coefficient is 0 here, below any target > 0
        # Smallest column whose coefficient reaches the target: rows are non-decreasing.
        while hi - lo > 1:
            mid = (lo + hi) >> 1
            if row[mid] + w * (row1[mid] - row[mid]) >= target:
                hi = mid
            else:
                lo = mid
        k_lo = row[lo] + w * (row1[lo] - row[lo])
        k_hi = row[hi] + w * (row1[hi] - row[hi])
        currents = self._currents
        if not k_hi > k_lo:  # target underflowed to 0 (huge dp): the smallest opening
            return currents[lo]
        return currents[lo] + (target - k_lo) / (k_hi - k_lo) * (currents[hi] - currents[lo])
