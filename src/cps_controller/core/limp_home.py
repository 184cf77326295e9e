"""Limp-home for an outlet seat stuck open under an overrunning load (RELIABILITY open item 9).

Closing every seat holds the load whatever *inlet* is stuck (a stuck-open valve connects only
its own chamber, and the other chamber stays locked), but not when the stuck valve is the
outlet of the chamber that carries the load: with AT stuck open under a compressive load, A
drains to tank through it and the rod sinks with B expanding (B cavitates); BT under a tensile
load the same way round. Detection, with every valve commanded closed the cycle before (SAFE or
O, e.g. after the hydraulic plausibility check has stopped the drive) and usable chamber
readings, for ``limp_persist_cycles`` consecutive cycles:

- AT stuck open: p_B more than ``limp_band_pa`` below p_T (closed, B can only fall below the
  tank line by expanding: the rod moves towards A, so A loses oil) *and* p_A more than the band
  above p_T (A carries an overrunning load and drains), and, where the rod's velocity is known
  (fresh ``CPS_Position``), the rod retracting faster than ``motion_against_allowance_mm_s``;
- BT stuck open: the same with A and B (and the direction) exchanged.

A healthy closed drive holds both chambers at their trapped pressures; a chamber that
cavitates for a moment as a moving mass is stopped recovers within a few milliseconds, hence
the persistence (``faults.stuck_outlet_persist_ms``).

Reaction (``faults.stuck_outlet_reaction = "hold"``): state SAFE, the draining chamber's inlet
(PA for AT, PB for BT) at I_max, the other three valves at 0 mA, flags LIMP_HOME |
HYDRAULIC_PLAUSIBILITY. The chamber is fed from p_S against the leak and settles between p_S
and p_T (about halfway with equal valves), above what the load needs (20 kN on the paper's
cylinder: 64.5 bar); the other chamber stays locked, so the rod stops and the load is held.
Where feeding cannot hold - the draining chamber's pressure (the load's) at detection at or above
(p_S + p_T) / 2 - every valve stays closed instead (SAFE, LIMP_HOME; the ``stuck_outlet`` event
says ``reaction = "safe"``): the load sinks, and only a load-holding valve can hold it.
The diagnosis is kept until the controller restarts (a stuck seat does not heal: repair, then
restart); nothing else moves meanwhile. With ``"safe"`` the fault is only reported (LIMP_HOME,
all valves closed): where feeding the chamber cannot hold (a supply that may fail, a load above
what half the supply holds), the machine's own load-holding valve must.
Real-time safe: a few comparisons per cycle, only while every valve is closed.
"""

from __future__ import annotations

import math
from typing import Final

from cps_controller.core.params import CoreParams
from cps_controller.core.types import Event, Inputs

__all__ = ["AT", "BT", "NOT_HELD", "LimpHome"]

AT: Final = 1  # valve index (PA, AT, PB, BT)
BT: Final = 3
_NAN: Final = math.nan
NOT_HELD: Final = 4  # added to the valve found: feeding through its inlet cannot hold the load


class LimpHome:
    """The stuck-outlet detector and its reaction's currents; limits resolved once."""

    __slots__ = ("_allowance_m_s", "_band_pa", "_cycles", "_i_max", "_position_timeout_s",
                 "hold")

    def __init__(self, params: CoreParams, max_current_ma: float) -> None:
        self.hold = params.limp_home_enabled  # detection always runs; the reaction is configured
        self._band_pa = params.limp_band_pa
        self._cycles = params.limp_persist_cycles
        self._allowance_m_s = params.against_allowance_m_s
        self._i_max = max_current_ma  # I_max, mA: the inlet fully open
        self._position_timeout_s = params.position_timeout_s

    def look(self, run: int, inputs: Inputs, p_a: float, p_b: float, p_s: float,
             p_t: float) -> tuple[int, int, Event | None]:
        """One all-closed cycle: (the pattern's run, the diagnosis or -1, its event).

        The diagnosis is the stuck outlet (AT / BT), plus :data:`NOT_HELD` where feeding its
        chamber cannot hold the load: fed through its inlet, the draining chamber settles about
        halfway between p_S and p_T (two equal seats fully open), so a load pressure at or above
        that needs a load-holding valve. Pressures in Pa (the supervised readings); the rod's
        velocity from ``inputs`` where fresh. The event (``stuck_outlet``) only in the cycle
        of the diagnosis.
        """
        fresh = inputs.position_age_s <= self._position_timeout_s
        run, valve = self.detect(run, p_a, p_b, p_t, inputs.velocity_m_s if fresh else _NAN)
        if valve < 0:
            return run, valve, None
        load_pa = p_a if valve == AT else p_b
        feed_pa = 0.5 * (p_s + p_t)
        holds = self.hold and load_pa < feed_pa
        event = Event(inputs.cycle, "stuck_outlet", {
            "valve": "AT" if valve == AT else "BT", "reaction": "hold" if holds else "safe",
            "load_pressure_pa": load_pa, "feed_pressure_pa": feed_pa})
        return run, valve if holds else valve + NOT_HELD, event

    def currents(self, diagnosis: int) -> tuple[float, float, float, float]:
        """The reaction's currents (mA, PA, AT, PB, BT): the draining chamber's inlet alone at
        I_max where feeding holds, else every valve closed."""
        if diagnosis == AT:
            return self._i_max, 0.0, 0.0, 0.0
        if diagnosis == BT:
            return 0.0, 0.0, self._i_max, 0.0
        return 0.0, 0.0, 0.0, 0.0

    def detect(self, run: int, p_a: float, p_b: float, p_t: float,
               velocity_m_s: float) -> tuple[int, int]:
        """One all-closed cycle's verdict: (run of cycles with a stuck-outlet pattern, > 0 for
        AT and < 0 for BT; the outlet found stuck once the run is long enough (AT / BT) or -1).
        Pressures in Pa; ``velocity_m_s`` the rod's (positive extends), NaN when unknown."""
        band = self._band_pa
        # the run counts one pattern: positive for AT, negative for BT; a change restarts it
        if p_b < p_t - band and p_a > p_t + band and not velocity_m_s > -self._allowance_m_s:
            run = run + 1 if run > 0 else 1
            return run, AT if run >= self._cycles else -1
        if p_a < p_t - band and p_b > p_t + band and not velocity_m_s < self._allowance_m_s:
            run = run - 1 if run < 0 else -1
            return run, BT if -run >= self._cycles else -1
        return 0, -1
