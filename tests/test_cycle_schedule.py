"""The status rule (cycle/schedule.py): one rule on the grid and over the cycles actually run."""

from __future__ import annotations

from hypothesis import given, settings
from hypothesis import strategies as st

from cps_controller.cycle.schedule import PeriodicSchedule, status_due

PERIOD_NS = 1_500_000
STATUS_NS = 10_000_000


def test_a_10_ms_frame_over_1_5_ms_cycles_goes_out_in_cycles_0_7_14_20_27() -> None:
    """The first cycle of each 10 ms slot carries the frame, cycle 0 included."""
    due = [k for k in range(30) if status_due(k, PERIOD_NS, STATUS_NS)]
    assert due == [0, 7, 14, 20, 27]


@settings(max_examples=200, deadline=None)
@given(st.integers(100_000, 50_000_000), st.integers(100_000, 200_000_000),
       st.integers(1, 2000))
def test_on_consecutive_cycles_the_schedule_equals_the_grid_rule(
        period_ns: int, frame_ns: int, cycles: int) -> None:
    """PeriodicSchedule.due and status_due agree cycle for cycle on a stepped grid."""
    schedule = PeriodicSchedule(period_ns, frame_ns)
    for k in range(cycles):
        assert schedule.due(k) == status_due(k, period_ns, frame_ns)


def test_after_skipped_slots_the_first_cycle_run_sends_once() -> None:
    """Cycles 1..8 skipped (a stall over cycle 7, which the grid gives the frame): cycle 9, the
    first one run in that slot, sends once; 10 does not; the next slot starts at 14."""
    schedule = PeriodicSchedule(PERIOD_NS, STATUS_NS)
    assert schedule.due(0)
    assert not status_due(9, PERIOD_NS, STATUS_NS)
    assert schedule.due(9)
    assert not schedule.due(10)
    assert schedule.due(14)
