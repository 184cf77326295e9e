"""When periodic frames are due on the cycle grid: one rule for simulate, run and replay.

A frame with period P is sent in the first cycle of each P-long slot of the integer-ns cycle
grid (cycle 0 included), so a 10 ms status frame over a 1.5 ms cycle goes out in cycles
0, 7, 14, 20, 27, ... - on average every 10 ms, never drifting.

:func:`status_due` answers for one cycle of a grid stepped cycle by cycle (lockstep, replay);
:class:`PeriodicSchedule` applies the same rule to the cycles actually run, which the live loop
needs: after a stall that skipped slots, the first cycle run in a new P-long slot sends once,
not a burst for every slot missed. On consecutive cycles the two agree (a test proves it).
"""

from __future__ import annotations


def frame_slot(cycle: int, period_ns: int, frame_period_ns: int) -> int:
    """The index of the ``frame_period_ns``-long slot that cycle ``cycle`` starts in."""
    return (cycle * period_ns) // frame_period_ns


def status_due(cycle: int, period_ns: int, status_period_ns: int) -> bool:
    """True if a frame of period ``status_period_ns`` is due in ``cycle`` (grid ``period_ns``)."""
    if cycle <= 0:
        return True
    return (frame_slot(cycle, period_ns, status_period_ns)
            != frame_slot(cycle - 1, period_ns, status_period_ns))


class PeriodicSchedule:
    """The rule of :func:`status_due` over the cycles actually run (which may skip slots).

    ``due(cycle)`` is True for the first cycle run in each frame slot; cycles must not go
    backwards. Real-time safe: two integer operations and a compare.
    """

    def __init__(self, period_ns: int, frame_period_ns: int) -> None:
        self.period_ns = period_ns
        self.frame_period_ns = frame_period_ns
        self._last_slot = -1

    def due(self, cycle: int) -> bool:
        """Whether the frame goes out in ``cycle``; remembers the slot when it does."""
        slot = (cycle * self.period_ns) // self.frame_period_ns
        if slot != self._last_slot:
            self._last_slot = slot
            return True
        return False
