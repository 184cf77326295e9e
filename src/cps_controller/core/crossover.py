"""Cross-over windows: a chamber's old valve held open while its partner takes over (bounded).

When the open valve of a chamber moves to its partner (e.g. PB -> BT at I_R -> I_F), the new
valve opens at once and the old one keeps its last current for at most
``transitions.crossover_ms`` (rounded down to whole cycles), so the chamber is never blocked
while the piston moves (a blocked chamber spikes or cavitates); transition management's
measure 5 (core/transitions.py). Each window is reported (``crossover_started`` /
``crossover_ended``; the controller raises CROSSOVER while one is open). A window ends early
when the pattern changes again. Chambers: A = (PA, AT), B = (PB, BT). Currents in mA.
Real-time safe.
"""

from __future__ import annotations

from cps_controller.core.params import CoreParams
from cps_controller.core.quadrant import AT, BT, PA, PB, VALVE_NAMES
from cps_controller.core.types import Event

__all__ = ["Crossover"]


def _hands_over(c_first: float, c_second: float, prev_first: float, prev_second: float) -> bool:
    """True when one valve of a chamber closes (mA) while its partner opens."""
    return (c_first == 0.0 and c_second > 0.0 and prev_first > 0.0) or (
        c_second == 0.0 and c_first > 0.0 and prev_second > 0.0)


class Crossover:
    """The cross-over windows of both chambers, their length resolved once.

    Reads ``params``' cross-over length (0, never a window, when transition management is off)
    and the period (for the event's window length in s).
    """

    __slots__ = ("_cycles", "_period_s")

    def __init__(self, params: CoreParams) -> None:
        self._cycles = params.crossover_cycles if params.transitions_enabled else 0
        self._period_s = params.period.s

    @property
    def cycles(self) -> int:
        """Longest run of cycles in which both valves of a chamber may be open (0: never)."""
        return self._cycles

    def windows(
        self,
        prev_ma: tuple[float, float, float, float],
        c_pa: float,
        c_at: float,
        c_pb: float,
        c_bt: float,
        held_a: int,
        left_a: int,
        held_b: int,
        left_b: int,
        cycle: int,
    ) -> tuple[float, float, float, float, int, int, int, int, Event | None, Event | None]:
        """The cross-over stage: both chambers' windows for this cycle's currents.

        Reads last cycle's currents (PA, AT, PB, BT, mA), this cycle's pattern currents, each
        chamber's held valve (-1: no window) and the cycles its window may still last, and the
        cycle index. Returns (the four currents with any held valve, chamber A's held valve and
        cycles left, chamber B's, chamber A's event, chamber B's event; None: no event).
        A window can only start where a chamber's open valve closes while its partner opens;
        elsewhere :meth:`window` is not called (it would return the same). The controller
        calls this stage only when a window is open or the state changes (see there).
        """
        n = self._cycles
        ev_a = ev_b = None
        if held_a >= 0 or (n > 0 and _hands_over(c_pa, c_at, prev_ma[PA], prev_ma[AT])):
            c_pa, c_at, held_a, left_a, ev_a = self.window(
                "A", PA, AT, c_pa, c_at, prev_ma[PA], prev_ma[AT], held_a, left_a, cycle
            )
        if held_b >= 0 or (n > 0 and _hands_over(c_pb, c_bt, prev_ma[PB], prev_ma[BT])):
            c_pb, c_bt, held_b, left_b, ev_b = self.window(
                "B", PB, BT, c_pb, c_bt, prev_ma[PB], prev_ma[BT], held_b, left_b, cycle
            )
        return c_pa, c_at, c_pb, c_bt, held_a, left_a, held_b, left_b, ev_a, ev_b

    def window(
        self,
        chamber: str,
        first: int,
        second: int,
        c_first: float,
        c_second: float,
        prev_first: float,
        prev_second: float,
        held: int,
        left: int,
        cycle: int,
    ) -> tuple[float, float, int, int, Event | None]:
        """One chamber's window: hold the old valve open while its partner takes over.

        ``first`` / ``second`` are the chamber's valve indices, ``c_*`` this cycle's currents,
        ``prev_*`` last cycle's (mA), ``held`` the valve held (-1: none) with ``left`` further
        cycles. Returns (the two currents, held valve, cycles left, event or None).
        """
        if held >= 0:
            if left > 0:
                if held == first and c_first == 0.0 and c_second > 0.0:
                    return prev_first, c_second, held, left - 1, None
                if held == second and c_second == 0.0 and c_first > 0.0:
                    return c_first, prev_second, held, left - 1, None
            return (
                c_first,
                c_second,
                -1,
                0,
                Event(
                    cycle,
                    "crossover_ended",
                    {"chamber": chamber, "held_valve": VALVE_NAMES[held], "completed": left == 0},
                ),
            )
        n = self._cycles
        if n <= 0:
            return c_first, c_second, -1, 0, None
        if prev_first > 0.0 and prev_second == 0.0 and c_first == 0.0 and c_second > 0.0:
            held, c_first = first, prev_first
        elif prev_second > 0.0 and prev_first == 0.0 and c_second == 0.0 and c_first > 0.0:
            held, c_second = second, prev_second
        else:
            return c_first, c_second, -1, 0, None
        other = second if held == first else first
        return (
            c_first,
            c_second,
            held,
            n - 1,
            Event(
                cycle,
                "crossover_started",
                {
                    "chamber": chamber,
                    "held_valve": VALVE_NAMES[held],
                    "opening_valve": VALVE_NAMES[other],
                    "window_cycles": n,
                    "window_s": n * self._period_s,
                },
            ),
        )
