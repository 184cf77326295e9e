"""SIGTERM and SIGINT as a stop request, for the commands that run until stopped (run, plant,
hub, the recorder): the loop ends at its next check and the command still cleans up and
reports, instead of the process dying mid-cycle."""

from __future__ import annotations

import contextlib
import signal
from collections.abc import Callable, Iterator
from types import FrameType

#: The signals that ask a running command to stop.
STOP_SIGNALS = (signal.SIGTERM, signal.SIGINT)


@contextlib.contextmanager
def stop_on_signals(stop: Callable[[str], None]) -> Iterator[None]:
    """While the block runs, SIGTERM and SIGINT call ``stop`` with the signal's name
    ("SIGTERM", "SIGINT"); the handlers from before are back when it ends, however it ends."""

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop(signal.Signals(signum).name)

    previous = {sig: signal.signal(sig, on_signal) for sig in STOP_SIGNALS}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
