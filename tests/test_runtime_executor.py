"""The cyclic executor on a simulated clock: grid, overruns, re-alignment, the SAFE trigger."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from cps_controller.core.types import FaultFlag
from cps_controller.runtime.clock import SimulatedClock
from cps_controller.runtime.executor import CyclicExecutor, ExecutorCounters, Tick
from cps_controller.runtime.stats import CycleStats

PERIOD_NS = 1_500_000
TOLERANCE_NS = 500_000


def make_executor(clock: SimulatedClock, safe_after: int = 3,
                  interval_ns: int = 10**12) -> CyclicExecutor:
    return CyclicExecutor(clock, PERIOD_NS, TOLERANCE_NS, safe_after, CycleStats(4096),
                          interval_ns)


class Recorder:
    """A body that records every tick and spends a scripted compute time."""

    def __init__(self, clock: SimulatedClock, compute_ns: dict[int, int] | None = None,
                 default_compute_ns: int = 100_000) -> None:
        self.clock = clock
        self.compute_ns = compute_ns or {}
        self.default_compute_ns = default_compute_ns
        self.ticks: list[tuple[int, int, int, int]] = []

    def __call__(self, tick: Tick) -> None:
        self.ticks.append((tick.slot, tick.deadline_ns, tick.lateness_ns, tick.external_faults))
        index = len(self.ticks) - 1
        self.clock.advance_ns(self.compute_ns.get(index, self.default_compute_ns))


def test_deadlines_lie_on_the_integer_grid_whatever_the_compute_time() -> None:
    """Every deadline is origin + slot * period exactly, with a wake latency inside tolerance."""
    clock = SimulatedClock(start_ns=123_456_789, wake_latency_ns=40_000)
    executor = make_executor(clock)
    body = Recorder(clock, default_compute_ns=333_333)
    executor.run(body, lambda: False, max_cycles=1000)
    slots = [slot for slot, *_ in body.ticks]
    assert slots == list(range(1000))
    assert all(deadline == executor.origin_ns + slot * PERIOD_NS
               for slot, deadline, _, _ in body.ticks)
    assert executor.counters.overruns == 0
    assert executor.counters.missed_slots == 0


def test_a_stall_is_one_overrun_and_the_loop_skips_the_missed_slots() -> None:
    """A 10-period stall counts one overrun, skips the missed slots and does not burst."""
    clock = SimulatedClock()
    executor = make_executor(clock)
    body = Recorder(clock)
    for stall_ns in (0, 0, 0, 0, 0, 10 * PERIOD_NS):  # the sixth wake-up stalls
        clock.inject_stall_ns(stall_ns)
    counters = executor.run(body, lambda: False, max_cycles=20)
    assert counters.overruns == 1
    assert counters.late_starts == 1
    stalled = body.ticks[5]
    assert stalled[2] == 10 * PERIOD_NS
    following = body.ticks[6]
    assert following[0] == stalled[0] + 11  # first slot whose deadline lies ahead
    assert following[2] == 0
    assert counters.missed_slots == 10
    assert counters.cycles + counters.missed_slots == body.ticks[-1][0] + 1


def test_a_start_within_tolerance_is_not_an_overrun_and_runs_the_next_slot() -> None:
    """A wake-up late by less than the tolerance is neither an overrun nor a skipped slot."""
    clock = SimulatedClock()
    executor = make_executor(clock)
    body = Recorder(clock)
    for stall_ns in (0, 0, 0, TOLERANCE_NS):
        clock.inject_stall_ns(stall_ns)
    executor.run(body, lambda: False, max_cycles=10)
    assert executor.counters.overruns == 0
    assert [slot for slot, *_ in body.ticks] == list(range(10))


def test_compute_past_the_period_is_an_overrun() -> None:
    """A body that takes longer than one period counts as an overrun (a long compute)."""
    clock = SimulatedClock()
    executor = make_executor(clock)
    body = Recorder(clock, compute_ns={4: PERIOD_NS + 1})
    counters = executor.run(body, lambda: False, max_cycles=10)
    assert counters.long_computes == 1
    assert counters.overruns == 1


def test_consecutive_overruns_raise_the_overrun_fault_and_on_time_cycles_clear_it() -> None:
    """safe_after consecutive overruns set FaultFlag.RUNTIME_FAULT; as many good cycles clear it."""
    clock = SimulatedClock()
    executor = make_executor(clock, safe_after=3)
    long_ns = PERIOD_NS * 2
    body = Recorder(clock, compute_ns={2: long_ns, 3: long_ns, 4: long_ns})
    executor.run(body, lambda: False, max_cycles=12)
    flags = [faults for *_, faults in body.ticks]
    # The third long compute ends cycle 4; the fault is in force from cycle 5 on.
    assert flags[:5] == [0, 0, 0, 0, 0]
    assert flags[5] == FaultFlag.RUNTIME_FAULT
    assert flags[5:8] == [FaultFlag.RUNTIME_FAULT] * 3
    assert flags[8:] == [0] * 4
    assert executor.counters.overrun_fault_raised == 1


def test_fewer_consecutive_overruns_than_configured_do_not_raise_the_fault() -> None:
    """Overruns separated by an on-time cycle never reach the SAFE threshold."""
    clock = SimulatedClock()
    executor = make_executor(clock, safe_after=2)
    long_ns = PERIOD_NS * 2
    body = Recorder(clock, compute_ns={1: long_ns, 3: long_ns, 5: long_ns})
    executor.run(body, lambda: False, max_cycles=10)
    assert executor.counters.overruns == 3
    assert all(faults == 0 for *_, faults in body.ticks)


def test_the_interval_hook_sees_one_interval_of_samples_each_time() -> None:
    """The stats hook runs once per interval with that interval's cycles, then the ring clears."""
    clock = SimulatedClock()
    seen: list[int] = []

    def hook(stats: CycleStats, counters: ExecutorCounters) -> None:
        seen.append(len(stats))

    executor = CyclicExecutor(clock, PERIOD_NS, TOLERANCE_NS, 3, CycleStats(200),
                              100 * PERIOD_NS, hook)
    executor.run(Recorder(clock), lambda: False, max_cycles=450)
    assert seen == [100, 100, 100, 100]


def test_the_stop_predicate_ends_the_loop_before_the_next_cycle() -> None:
    """When should_stop() turns true the loop returns without running another cycle."""
    clock = SimulatedClock()
    executor = make_executor(clock)
    body = Recorder(clock)
    executor.run(body, lambda: len(body.ticks) >= 7)
    assert len(body.ticks) == 7


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 12 * PERIOD_NS), st.integers(0, 3 * PERIOD_NS)),
                min_size=1, max_size=60))
def test_under_any_stalls_the_loop_stays_on_the_grid_and_never_catches_up(
        script: list[tuple[int, int]]) -> None:
    """For any stalls and compute times: grid deadlines, increasing slots, no burst of late runs."""
    clock = SimulatedClock()
    executor = make_executor(clock)
    for stall_ns, _ in script:
        clock.inject_stall_ns(stall_ns)
    body = Recorder(clock, compute_ns={i: c for i, (_, c) in enumerate(script)})
    counters = executor.run(body, lambda: False, max_cycles=len(script) + 5)
    slots = [slot for slot, *_ in body.ticks]
    assert slots == sorted(set(slots))
    assert all(d == executor.origin_ns + s * PERIOD_NS for s, d, _, _ in body.ticks)
    assert all(lateness >= 0 for _, _, lateness, _ in body.ticks)
    assert counters.cycles + counters.missed_slots == slots[-1] + 1
    for previous, current in zip(body.ticks, body.ticks[1:], strict=False):
        # A slot run late beyond tolerance is never followed by another slot that was already
        # due before the late one started (no catch-up burst) - unless that one's own compute
        # pushed it there.
        if current[0] > previous[0] + 1:
            assert current[1] > previous[1] + PERIOD_NS
