"""Live playback of a recorded log onto a bus at recorded speed, like canplayer.

Each frame's send deadline is absolute: ``start + (t_frame - t_first) / speed`` on the monotonic
clock, so a late frame never delays the ones after it and long logs do not drift (a relative
``sleep(dt)`` per frame would accumulate every wake-up's lateness). ``--loop`` replays the log
again with the next pass's deadlines continuing the same grid. ``--filter`` keeps only the listed
arbitration IDs. Clock and sleep are injected so tests run on a simulated clock.

Not a control cycle: send errors are counted, never raised, except ``BusError`` at open.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field

import can

from cps_controller.errors import ConfigError


@dataclass
class PlaybackStats:
    """What a playback did; lateness in seconds against the absolute deadline."""

    frames_sent: int = 0
    frames_filtered: int = 0
    send_errors: int = 0
    passes: int = 0
    max_late_s: float = 0.0
    late_sum_s: float = 0.0
    errors: list[str] = field(default_factory=list)

    @property
    def mean_late_s(self) -> float:
        return self.late_sum_s / self.frames_sent if self.frames_sent else 0.0


def parse_filter(text: str | None) -> frozenset[int] | None:
    """``"0x100,0x101,512"`` -> IDs; None/empty -> no filter. ConfigError on a bad ID."""
    if not text:
        return None
    ids = set()
    for part in text.replace(" ", "").split(","):
        if not part:
            continue
        try:
            ids.add(int(part, 0))
        except ValueError as err:
            raise ConfigError(f"--filter {text!r}: {part!r} is not a CAN ID (e.g. 0x123)") from err
    return frozenset(ids)


class Player:
    """Sends frames at their recorded times (scaled by ``speed``) onto ``bus``."""

    def __init__(self, bus: can.BusABC, *, speed: float = 1.0,
                 id_filter: frozenset[int] | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        if not speed > 0:
            raise ConfigError(f"--speed {speed}: must be > 0")
        self.bus = bus
        self.speed = speed
        self.id_filter = id_filter
        self._clock = clock
        self._sleep = sleep
        self.stats = PlaybackStats()

    def play(self, passes: Callable[[], Iterable[can.Message]], *, loop: int = 1) -> PlaybackStats:
        """Play ``passes()`` (a fresh iterable of frames per pass) ``loop`` times (0 = forever)."""
        start = self._clock()
        offset_s = 0.0  # log time of previous passes, so deadlines stay on one grid
        n = 0
        while loop == 0 or n < loop:
            first_t: float | None = None
            last_t = 0.0
            for msg in passes():
                t = float(msg.timestamp)
                if first_t is None:
                    first_t = t
                last_t = max(last_t, t)
                if self.id_filter is not None and msg.arbitration_id not in self.id_filter:
                    self.stats.frames_filtered += 1
                    continue
                deadline = start + (offset_s + t - first_t) / self.speed
                now = self._clock()
                if deadline > now:
                    self._sleep(deadline - now)
                    now = self._clock()
                late = max(0.0, now - deadline)
                self._send(msg, late)
            n += 1
            self.stats.passes = n
            if first_t is None:
                break  # nothing to play: do not spin forever on an empty log
            # The next pass starts one mean frame gap after this one's last frame.
            offset_s += (last_t - first_t) + self._gap_s(first_t, last_t)
        return self.stats

    def _gap_s(self, first_t: float, last_t: float) -> float:
        frames = self.stats.frames_sent + self.stats.frames_filtered
        if frames <= 1 or last_t <= first_t:
            return 0.001
        return (last_t - first_t) / max(1, frames // max(1, self.stats.passes) - 1)

    def _send(self, msg: can.Message, late_s: float) -> None:
        try:
            self.bus.send(msg)
        except (can.CanError, OSError, ValueError) as err:
            self.stats.send_errors += 1
            if len(self.stats.errors) < 10:
                self.stats.errors.append(f"{type(err).__name__}: {err}")
            return
        self.stats.frames_sent += 1
        self.stats.late_sum_s += late_s
        if late_s > self.stats.max_late_s:
            self.stats.max_late_s = late_s
