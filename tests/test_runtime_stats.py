"""The timing ring buffer and its summaries."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from cps_controller.runtime.stats import CHANNELS, PHASES, CycleStats, summarise_ns


def test_the_ring_keeps_the_latest_samples_oldest_first_when_it_wraps() -> None:
    """After more commits than capacity, the ring holds the last `capacity` cycles in order."""
    stats = CycleStats(4)
    for value in range(10):
        stats.commit(lateness_ns=value, compute_ns=10 * value)
    assert len(stats) == 4
    assert stats.channel("lateness").tolist() == [6, 7, 8, 9]
    assert stats.channel("compute").tolist() == [60, 70, 80, 90]


def test_commit_stores_the_phase_times_and_resets_them_for_the_next_cycle() -> None:
    """Phase durations written into phase_ns are stored per phase and zeroed by commit."""
    stats = CycleStats(8)
    stats.phase_ns[:] = [1, 2, 3, 4, 5]
    stats.commit(0, 15, 12)
    assert [stats.channel(name).tolist() for name in PHASES] == [[1], [2], [3], [4], [5]]
    assert stats.channel("compute").tolist() == [15] and stats.channel("cpu").tolist() == [12]
    assert stats.phase_ns == [0, 0, 0, 0, 0]


def test_recording_never_reallocates_the_sample_buffer() -> None:
    """The sample array is the same object, with the same size, after many commits."""
    stats = CycleStats(16)
    buffer = stats._samples
    for value in range(1000):
        stats.commit(value, value)
    assert stats._samples is buffer and buffer.shape == (len(CHANNELS), 16)


def test_an_empty_ring_summarises_to_nothing() -> None:
    """With no samples there is no summary (no NaN figures in the log)."""
    assert CycleStats(4).summary_us() == {}


@given(st.lists(st.integers(0, 10**9), min_size=1, max_size=300))
def test_summary_is_ordered_and_made_of_observed_samples(values: list[int]) -> None:
    """min <= median <= p99 <= max, and every figure is one of the samples (in us)."""
    summary = summarise_ns(values)
    assert summary["min"] <= summary["median"] <= summary["p99"] <= summary["max"]
    observed = {round(v / 1e3, 1) for v in values}
    assert set(summary.values()) <= observed
    assert summary["max"] == round(max(values) / 1e3, 1)


def test_extra_quantiles_can_be_requested() -> None:
    """A p99.9 is reported when asked for: at least 99.9 % of the samples lie at or below it."""
    values = np.arange(1, 10_001, dtype=np.int64) * 1000
    summary = summarise_ns(values, (("median", 0.5), ("p99.9", 0.999)))
    at_or_below = np.count_nonzero(values <= summary["p99.9"] * 1e3)
    assert 0.999 * values.size <= at_or_below < values.size


@given(st.lists(st.integers(0, 10**7), min_size=1, max_size=500))
def test_the_partial_sort_quantiles_equal_numpys_higher_quantiles(values: list[int]) -> None:
    """The O(n) quantiles are exactly numpy's 'higher' quantiles of the same samples."""
    data = np.array(values, dtype=np.int64)
    summary = summarise_ns(data, (("median", 0.5), ("p99", 0.99), ("p99.9", 0.999)))
    for label, q in (("median", 0.5), ("p99", 0.99), ("p99.9", 0.999)):
        assert summary[label] == round(float(np.quantile(data, q, method="higher")) / 1e3, 1)
