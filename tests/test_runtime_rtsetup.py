"""Real-time set-up: every measure yields an outcome, none raises, the loop's GC pause undoes."""

from __future__ import annotations

import gc
import os
from pathlib import Path

from cps_controller.config import RuntimeConfig
from cps_controller.runtime.clock import MonotonicClock, SimulatedClock
from cps_controller.runtime.rtsetup import (
    RealtimeSession,
    hold_cpu_dma_latency,
    set_affinity,
    set_sched_fifo,
)


def test_priority_zero_does_not_ask_for_sched_fifo() -> None:
    """sched_fifo_priority = 0 leaves the scheduler alone and says so."""
    outcome = set_sched_fifo(0)
    assert not outcome.applied and "not requested" in outcome.detail


def test_empty_affinity_is_not_applied() -> None:
    """An empty cpu_affinity list leaves the affinity unchanged."""
    before = os.sched_getaffinity(0)
    assert not set_affinity([]).applied
    assert os.sched_getaffinity(0) == before


def test_affinity_to_an_allowed_cpu_is_applied_and_reported() -> None:
    """Pinning to a CPU already allowed succeeds and reports the CPU set."""
    before = os.sched_getaffinity(0)
    cpu = min(before)
    try:
        outcome = set_affinity([cpu])
        assert outcome.applied and str(cpu) in outcome.detail
    finally:
        os.sched_setaffinity(0, before)


def test_affinity_to_a_cpu_that_does_not_exist_is_reported_not_raised() -> None:
    """An impossible CPU number gives a not-applied outcome, not an exception."""
    assert not set_affinity([4095]).applied


def test_a_missing_dma_latency_file_is_reported_not_raised(tmp_path: Path) -> None:
    """Without /dev/cpu_dma_latency the outcome says why and no handle is kept."""
    outcome, handle = hold_cpu_dma_latency(str(tmp_path / "missing" / "cpu_dma_latency"))
    assert not outcome.applied and handle is None


def test_the_session_reports_every_measure_and_releases_cleanly(tmp_path: Path) -> None:
    """apply() returns one outcome per measure without raising; release() is idempotent."""
    runtime = RuntimeConfig(sched_fifo_priority=0, cpu_affinity=[], lock_memory=False)
    session = RealtimeSession(runtime, dma_latency_path=str(tmp_path / "latency"))
    outcomes = session.apply()
    assert [o.measure for o in outcomes] == [
        "cpu_affinity", "sched_fifo", "mlockall", "timer_slack", "cpu_dma_latency"]
    assert all(isinstance(o.applied, bool) and o.detail for o in outcomes)
    session.release()
    session.release()


def test_gc_is_disabled_during_the_loop_and_enabled_after() -> None:
    """pause_gc disables and freezes the collector; release re-enables it."""
    session = RealtimeSession(RuntimeConfig())
    try:
        assert session.pause_gc().applied
        assert not gc.isenabled() and gc.get_freeze_count() > 0
    finally:
        session.release()
    assert gc.isenabled() and gc.get_freeze_count() == 0


def test_the_monotonic_clock_never_returns_before_the_deadline() -> None:
    """sleep_until_ns returns at or after the deadline (a correctness bound, not a timing one)."""
    clock = MonotonicClock(spin_margin_ns=200_000)
    deadline_ns = clock.now_ns() + 300_000
    clock.sleep_until_ns(deadline_ns)
    assert clock.now_ns() >= deadline_ns


def test_the_simulated_clock_wakes_at_the_deadline_plus_the_injected_stall() -> None:
    """A queued stall delays exactly one wake-up; time never goes back."""
    clock = SimulatedClock(start_ns=0)
    clock.inject_stall_ns(700)
    clock.sleep_until_ns(1000)
    assert clock.now_ns() == 1700
    clock.sleep_until_ns(1500)  # already past: returns at once
    assert clock.now_ns() == 1700
    clock.sleep_until_ns(2000)
    assert clock.now_ns() == 2000
