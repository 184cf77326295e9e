"""Timing statistics of the cyclic loop: a fixed-size ring of per-cycle samples and summaries.

Every cycle records its lateness (wake-up minus deadline) and its compute time, whole and per
phase (drain, decode, step, encode, send), all integer ns, and how many frames its drain took
(more than the usual 2-4 means a backlog after a stall). The ring is allocated once; recording
writes into it and never grows anything (built once, run often). Summaries (min, median, p99, max,
optionally more quantiles) are computed once per stats interval, off the per-cycle path.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

PHASES: tuple[str, ...] = ("drain", "decode", "step", "encode", "send")
"""Phases of one controller cycle, in order; indices into :attr:`CycleStats.phase_ns`."""

CHANNELS: tuple[str, ...] = ("lateness", "compute", "cpu", "warm_up", *PHASES)
"""Per-cycle samples: wake-up lateness, compute (wall time of the cycle body), cpu (the thread's
CPU time in the body: compute minus time the thread did not run, such as a VM stall), warm_up
(wall time of the rehearsal before the deadline, 0 when none ran), phases."""
_FIRST_PHASE = CHANNELS.index(PHASES[0])

COUNTS: tuple[str, ...] = ("frames_drained",)
"""Per-cycle counts beside the time channels: frames the cycle's drain took off the bus."""

DUMP_ROWS: tuple[str, ...] = (*CHANNELS, *COUNTS)
"""Rows of ``run --timing-dump`` (.npy), in order: the time channels (ns), then the counts."""

DEFAULT_QUANTILES: tuple[tuple[str, float], ...] = (("median", 0.5), ("p99", 0.99))

MAX_CAPACITY = 1 << 22  # ~1.7 h of 1.5 ms cycles, 224 MiB at most: a hard cap on memory


class CycleStats:
    """Ring buffer of cycle timings, ns.

    The cycle body writes each phase's duration into :attr:`phase_ns` (a preallocated list,
    index per :data:`PHASES`) and its drained frame count into :attr:`frames_drained`; the
    executor then calls :meth:`commit` with lateness and compute time. When more than
    ``capacity`` cycles are committed, the oldest are overwritten.

    Args:
        capacity: samples kept, 1..MAX_CAPACITY (size it to one stats interval of cycles).
    """

    def __init__(self, capacity: int) -> None:
        if not 1 <= capacity <= MAX_CAPACITY:
            raise ValueError(f"capacity = {capacity} must be in 1..{MAX_CAPACITY}")
        self.capacity = capacity
        self._samples: npt.NDArray[np.int64] = np.zeros((len(CHANNELS), capacity), dtype=np.int64)
        self._frames_drained: npt.NDArray[np.int64] = np.zeros(capacity, dtype=np.int64)
        self.phase_ns: list[int] = [0] * len(PHASES)
        self.frames_drained = 0  # written by the cycle body, stored and reset by commit
        self._next = 0
        self._count = 0

    def commit(self, lateness_ns: int, compute_ns: int, cpu_ns: int = 0,
               warm_up_ns: int = 0) -> None:
        """Store one cycle: lateness, compute, CPU time, warm-up and the current
        :attr:`phase_ns`. Real-time safe."""
        column = self._next
        samples = self._samples
        samples[0, column] = lateness_ns
        samples[1, column] = compute_ns
        samples[2, column] = cpu_ns
        samples[3, column] = warm_up_ns
        phase_ns = self.phase_ns
        for index in range(len(phase_ns)):
            samples[_FIRST_PHASE + index, column] = phase_ns[index]
            phase_ns[index] = 0
        self._frames_drained[column] = self.frames_drained
        self.frames_drained = 0
        self._next = column + 1 if column + 1 < self.capacity else 0
        if self._count < self.capacity:
            self._count += 1

    def __len__(self) -> int:
        return self._count

    def clear(self) -> None:
        """Forget the samples (the buffer stays allocated)."""
        self._next = 0
        self._count = 0

    def channel(self, name: str) -> npt.NDArray[np.int64]:
        """A copy of the stored samples of one channel (see :data:`CHANNELS`) or count
        (:data:`COUNTS`), oldest first."""
        row: npt.NDArray[np.int64] = (self._frames_drained if name == COUNTS[0]
                                      else self._samples[CHANNELS.index(name)])
        if self._count < self.capacity:
            return row[: self._count].copy()
        ordered: npt.NDArray[np.int64] = np.concatenate((row[self._next :], row[: self._next]))
        return ordered

    def summary_us(
        self,
        quantiles: Sequence[tuple[str, float]] = DEFAULT_QUANTILES,
        channels: Sequence[str] = CHANNELS,
    ) -> dict[str, dict[str, float]]:
        """Per channel: min, the quantiles, max, in microseconds (empty dict if no samples)."""
        if self._count == 0:
            return {}
        return {name: summarise_ns(self.channel(name), quantiles) for name in channels}


def summarise_ns(
    values_ns: npt.NDArray[np.int64] | Sequence[int],
    quantiles: Sequence[tuple[str, float]] = DEFAULT_QUANTILES,
) -> dict[str, float]:
    """min, named quantiles and max of ns samples, converted to us (rounded to 0.1 us).

    Quantiles use the "higher" method: a reported p99 is a sample that really occurred, and
    it is never optimistic on small windows.
    """
    data = np.asarray(values_ns, dtype=np.int64)
    if data.size == 0:
        return {}
    last = data.size - 1
    # The "higher" quantile is the sample at index ceil(q * (n - 1)) of the sorted data; one
    # partial sort (O(n)) finds them all, where a full sort would cost a cycle's budget.
    indices = [min(last, math.ceil(q * last - 1e-9)) for _, q in quantiles]
    ordered = np.partition(data, sorted({0, last, *indices}))
    result: dict[str, float] = {"min": round(float(ordered[0]) / 1e3, 1)}
    for (label, _), index in zip(quantiles, indices, strict=True):
        result[label] = round(float(ordered[index]) / 1e3, 1)
    result["max"] = round(float(ordered[last]) / 1e3, 1)
    return result
