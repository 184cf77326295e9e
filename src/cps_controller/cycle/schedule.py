"""When periodic frames are due on the cycle grid: one rule for simulate, run and replay.

A frame with period P is sent in the first cycle of each P-long slot of the integer-ns cycle
grid (cycle 0 included), so a 10 ms status frame over a 1.5 ms cycle goes out in cycles
0, 7, 14, 20, 27, ... - on average every 10 ms, never drifting.
"""

from __future__ import annotations


def status_due(cycle: int, period_ns: int, status_period_ns: int) -> bool:
    """True if a frame of period ``status_period_ns`` is due in ``cycle`` (grid ``period_ns``)."""
    if cycle <= 0:
        return True
    return (cycle * period_ns) // status_period_ns != ((cycle - 1) * period_ns) // status_period_ns
