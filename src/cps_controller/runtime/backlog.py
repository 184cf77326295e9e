"""The frames queued on the bus before the first cycle, dropped (the live services' start).

Set-up (the bus opens before the real-time measures, which take a while) leaves frames in the
receive queue that are older than the loop: drained in the first cycle they would pass as
fresh, and a queue that overflowed meanwhile would show as alive-counter jumps. Not real-time:
called once, before the loop.
"""

from __future__ import annotations

from typing import Any

#: How many cycles' worth of frames a start may drop at the most (a flooded bus cannot hold
#: the start).
BACKLOG_LIMIT_CYCLES = 100


def drop_backlog(bus: Any, limit: int) -> tuple[int, BaseException | None]:
    """Receive and drop up to ``limit`` frames already queued on ``bus`` (None: nothing to
    drop); (how many, the receive error that ended it or None). Never raises."""
    dropped = 0
    try:
        while bus is not None and dropped < limit and bus.recv(0.0) is not None:
            dropped += 1
    except Exception as err:  # python-can, remote and OS errors alike
        return dropped, err
    return dropped, None
