"""A minimal progress bar on stderr, shown only when stderr is a terminal.

Not real-time safe (it writes to a terminal); simulate and replay update it a few times a
second of wall time at most, never per cycle.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO


class ProgressBar:
    """``update(done)`` redraws at most every ``interval_s`` of wall time; ``close()`` ends it."""

    def __init__(self, total: float, label: str, *, stream: TextIO | None = None,
                 interval_s: float = 0.2, enabled: bool | None = None) -> None:
        self._stream = stream if stream is not None else sys.stderr
        self._enabled = self._stream.isatty() if enabled is None else enabled
        self._total = max(total, 1e-12)
        self._label = label
        self._interval_s = interval_s
        self._last_draw = 0.0

    def update(self, done: float) -> None:
        if not self._enabled:
            return
        now = time.monotonic()
        if now - self._last_draw < self._interval_s and done < self._total:
            return
        self._last_draw = now
        fraction = min(1.0, max(0.0, done / self._total))
        filled = int(fraction * 30)
        self._stream.write(
            f"\r{self._label} [{'#' * filled}{'.' * (30 - filled)}] {100 * fraction:5.1f} %"
        )
        self._stream.flush()

    def close(self) -> None:
        if self._enabled:
            self.update(self._total)
            self._stream.write("\n")
            self._stream.flush()
