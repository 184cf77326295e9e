"""Injectable clocks for the cyclic executor: the host's monotonic clock and a simulated one.

Time is an integer number of nanoseconds on a monotonic axis (``time.monotonic_ns`` for the
real clock). Integers keep the cycle grid exact: deadline_k = origin + k * period never drifts,
whatever k. Only the executor sleeps, and only to an absolute deadline; the clock is injected,
so tests run on a simulated one.
"""

from __future__ import annotations

import time
from collections import deque
from typing import Protocol


class Clock(Protocol):
    """What the executor needs from a clock. Both methods are real-time safe."""

    def now_ns(self) -> int:
        """Current time, ns on a monotonic axis."""
        ...

    def sleep_until_ns(self, deadline_ns: int) -> None:
        """Return at (not before) ``deadline_ns``, or at once if it has passed."""
        ...

    def cpu_ns(self) -> int:
        """CPU time the calling thread has used, ns (compute minus what was taken from it)."""
        ...


class MonotonicClock:
    """The host's monotonic clock, sleeping then spinning to each deadline.

    ``time.sleep(deadline - now)`` sleeps at least as long as asked and usually overshoots by
    the timer slack and wake-up latency (~50-100 us on a stock kernel). So the clock sleeps
    until ``spin_margin_ns`` before the deadline and busy-waits the rest: a median lateness
    near zero, paid for with up to ``spin_margin_ns`` of CPU per cycle.

    Args:
        spin_margin_ns: busy-wait window before each deadline, ns, >= 0 (0 = sleep only).
    """

    def __init__(self, spin_margin_ns: int = 200_000) -> None:
        if spin_margin_ns < 0:
            raise ValueError(f"spin_margin_ns = {spin_margin_ns} must be >= 0")
        self.spin_margin_ns = spin_margin_ns

    def now_ns(self) -> int:
        return time.monotonic_ns()

    def cpu_ns(self) -> int:
        # CLOCK_THREAD_CPUTIME_ID: on a VM with steal accounting, time the hypervisor took the
        # vCPU away, and time other threads ran, is not counted. Interrupts that hit the thread
        # are, unless the kernel has CONFIG_IRQ_TIME_ACCOUNTING (this VM's kernel has not).
        return time.thread_time_ns()

    def sleep_until_ns(self, deadline_ns: int) -> None:
        monotonic_ns = time.monotonic_ns
        remaining_ns = deadline_ns - self.spin_margin_ns - monotonic_ns()
        if remaining_ns > 0:
            time.sleep(remaining_ns * 1e-9)
        while monotonic_ns() < deadline_ns:
            pass


class SimulatedClock:
    """A clock that only moves when told to: for tests and lockstep runs, never sleeps.

    ``sleep_until_ns`` jumps to the deadline (plus any injected wake-up delay); the cycle body
    advances the clock by its simulated compute time with :meth:`advance_ns`. Stalls (a VM
    pausing the guest, a page fault) are injected with :meth:`inject_stall_ns`: the next sleep
    wakes that much late.

    Args:
        start_ns: initial time, ns.
        wake_latency_ns: constant lateness added to every wake-up, ns, >= 0.
    """

    def __init__(self, start_ns: int = 0, wake_latency_ns: int = 0) -> None:
        if wake_latency_ns < 0:
            raise ValueError(f"wake_latency_ns = {wake_latency_ns} must be >= 0")
        self._now_ns = start_ns
        self.wake_latency_ns = wake_latency_ns
        self._stalls_ns: deque[int] = deque()
        self.sleeps = 0

    def now_ns(self) -> int:
        return self._now_ns

    def cpu_ns(self) -> int:
        """Simulated compute is all CPU: the simulated time itself."""
        return self._now_ns

    def sleep_until_ns(self, deadline_ns: int) -> None:
        self.sleeps += 1
        stall_ns = self._stalls_ns.popleft() if self._stalls_ns else 0
        self._now_ns = max(self._now_ns, deadline_ns) + self.wake_latency_ns + stall_ns

    def advance_ns(self, duration_ns: int) -> None:
        """Let ``duration_ns`` (>= 0) of simulated time pass, as compute or I/O would."""
        if duration_ns < 0:
            raise ValueError(f"duration_ns = {duration_ns} must be >= 0: time does not go back")
        self._now_ns += duration_ns

    def inject_stall_ns(self, duration_ns: int) -> None:
        """Make the next (not yet consumed) wake-up ``duration_ns`` late; stalls queue up."""
        if duration_ns < 0:
            raise ValueError(f"duration_ns = {duration_ns} must be >= 0")
        self._stalls_ns.append(duration_ns)
