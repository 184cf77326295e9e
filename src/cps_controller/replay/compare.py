"""Compare a re-run with the controller outputs recorded in the same log.

Recorded ``CPS_ValveCurrents`` and ``CPS_Status`` frames are paired with the re-run's cycle of
the same index (``round((t - origin) / period)``). Both sides are compared as decoded from frames,
so the DBC's quantisation is the same on each side; currents agree within ``tolerance_ma``
(default 0.5 mA, half the DBC's 1 mA resolution). States and fault flags are compared at the
cycles that carry a recorded status frame.

Recorded frames may arrive before or after their cycle ran (file order); the comparator keeps a
short window of either side. Pure bookkeeping, no I/O; ``O(1)`` per frame.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any, Final

from cps_controller.core.types import FaultFlag

VALVES: Final = ("PA", "AT", "PB", "BT")
DEFAULT_TOLERANCE_MA: Final = 0.5
WINDOW_CYCLES: Final = 512  # how long either side waits for its partner

Currents = tuple[float, float, float, float]


@dataclass(slots=True)
class _Rerun:
    time_s: float
    currents_ma: Currents | None
    state: int
    fault_flags: int


@dataclass
class CompareResult:
    """What differed between the recorded and the re-run controller (JSON-ready via ``as_dict``)."""

    current_cycles_compared: int
    status_cycles_compared: int
    first_divergence_s: float | None
    first_divergence_cycle: int | None
    max_current_diff_ma: dict[str, float]
    rms_current_diff_ma: dict[str, float]
    state_agreement_percent: float | None
    fault_cycles_differing: int
    faults_only_recorded: list[str]
    faults_only_rerun: list[str]
    recorded_unmatched: int
    tolerance_ma: float
    verdict: str  # "identical", "different", "nothing_to_compare"

    @property
    def identical(self) -> bool:
        return self.verdict == "identical"

    def as_dict(self) -> dict[str, object]:
        return {
            "verdict": self.verdict,
            "first_divergence_s": self.first_divergence_s,
            "first_divergence_cycle": self.first_divergence_cycle,
            "current_cycles_compared": self.current_cycles_compared,
            "status_cycles_compared": self.status_cycles_compared,
            "max_current_diff_ma": self.max_current_diff_ma,
            "rms_current_diff_ma": self.rms_current_diff_ma,
            "state_agreement_percent": self.state_agreement_percent,
            "fault_cycles_differing": self.fault_cycles_differing,
            "faults_only_recorded": self.faults_only_recorded,
            "faults_only_rerun": self.faults_only_rerun,
            "recorded_unmatched": self.recorded_unmatched,
            "tolerance_ma": self.tolerance_ma,
        }


@dataclass
class Comparator:
    """Accumulates differences; feed recorded frames and re-run cycles in any interleaving."""

    tolerance_ma: float = DEFAULT_TOLERANCE_MA
    _reruns: OrderedDict[int, _Rerun] = field(default_factory=OrderedDict)
    _pending_currents: OrderedDict[int, Currents] = field(default_factory=OrderedDict)
    _pending_status: OrderedDict[int, tuple[int, int]] = field(default_factory=OrderedDict)
    _max: list[float] = field(default_factory=lambda: [0.0] * 4)
    _sum_sq: list[float] = field(default_factory=lambda: [0.0] * 4)
    _n_currents: int = 0
    _n_status: int = 0
    _state_agree: int = 0
    _fault_differ: int = 0
    _fault_only_recorded: int = 0
    _fault_only_rerun: int = 0
    _first_cycle: int | None = None
    _first_time_s: float | None = None
    _unmatched: int = 0

    # --- feeding ----------------------------------------------------------------------------

    def recorded_currents(self, cycle: int, currents_ma: Currents) -> None:
        """A recorded CPS_ValveCurrents frame belonging to ``cycle``."""
        rerun = self._reruns.get(cycle)
        if rerun is not None and rerun.currents_ma is not None:
            self._compare_currents(cycle, rerun, currents_ma)
        else:
            self._pending_currents[cycle] = currents_ma
            self._trim(self._pending_currents, cycle)

    def recorded_status(self, cycle: int, state: int, fault_flags: int) -> None:
        """A recorded CPS_Status frame belonging to ``cycle``."""
        rerun = self._reruns.get(cycle)
        if rerun is not None:
            self._compare_status(cycle, rerun, state, fault_flags)
        else:
            self._pending_status[cycle] = (state, fault_flags)
            self._trim(self._pending_status, cycle)

    def rerun(self, cycle: int, time_s: float, currents_ma: Currents | None, state: int,
              fault_flags: int) -> None:
        """The re-run's result of ``cycle`` (currents as decoded from its own frame)."""
        entry = _Rerun(time_s, currents_ma, state, fault_flags)
        self._reruns[cycle] = entry
        if len(self._reruns) > WINDOW_CYCLES:
            self._reruns.popitem(last=False)
        recorded = self._pending_currents.pop(cycle, None)
        if recorded is not None and currents_ma is not None:
            self._compare_currents(cycle, entry, recorded)
        status = self._pending_status.pop(cycle, None)
        if status is not None:
            self._compare_status(cycle, entry, status[0], status[1])

    # --- comparing --------------------------------------------------------------------------

    def _trim(self, pending: OrderedDict[int, Any], cycle: int) -> None:
        while pending:
            oldest = next(iter(pending))
            if cycle - oldest <= WINDOW_CYCLES:
                break
            pending.popitem(last=False)
            self._unmatched += 1

    def _diverged(self, cycle: int, time_s: float) -> None:
        if self._first_cycle is None or cycle < self._first_cycle:
            self._first_cycle = cycle
            self._first_time_s = time_s

    def _compare_currents(self, cycle: int, rerun: _Rerun, recorded: Currents) -> None:
        assert rerun.currents_ma is not None
        self._n_currents += 1
        worst = 0.0
        for i in range(4):
            diff = abs(rerun.currents_ma[i] - recorded[i])
            if diff != diff:  # NaN on one side: a difference by definition
                diff = math.inf
            worst = max(worst, diff)
            self._sum_sq[i] += diff * diff
            if diff > self._max[i]:
                self._max[i] = diff
        if worst > self.tolerance_ma:
            self._diverged(cycle, rerun.time_s)

    def _compare_status(self, cycle: int, rerun: _Rerun, state: int, fault_flags: int) -> None:
        self._n_status += 1
        differs = False
        if state == rerun.state:
            self._state_agree += 1
        else:
            differs = True
        if fault_flags != rerun.fault_flags:
            differs = True
            self._fault_differ += 1
            self._fault_only_recorded |= fault_flags & ~rerun.fault_flags
            self._fault_only_rerun |= rerun.fault_flags & ~fault_flags
        if differs:
            self._diverged(cycle, rerun.time_s)

    def result(self) -> CompareResult:
        """The differences so far; recorded frames still waiting count as unmatched."""
        unmatched = self._unmatched + len(self._pending_currents) + len(self._pending_status)
        n = self._n_currents
        max_diff = {v: self._max[i] for i, v in enumerate(VALVES)}
        rms = {v: (math.sqrt(self._sum_sq[i] / n) if n else 0.0) for i, v in enumerate(VALVES)}
        agreement = 100.0 * self._state_agree / self._n_status if self._n_status else None
        if n == 0:
            # No current cycle compared: a gate that compared nothing must not pass.
            verdict = "nothing_to_compare"
        elif self._first_cycle is None and unmatched == 0:
            verdict = "identical"
        else:
            verdict = "different"
        return CompareResult(
            current_cycles_compared=n,
            status_cycles_compared=self._n_status,
            first_divergence_s=self._first_time_s,
            first_divergence_cycle=self._first_cycle,
            max_current_diff_ma=max_diff,
            rms_current_diff_ma=rms,
            state_agreement_percent=agreement,
            fault_cycles_differing=self._fault_differ,
            faults_only_recorded=fault_names(self._fault_only_recorded),
            faults_only_rerun=fault_names(self._fault_only_rerun),
            recorded_unmatched=unmatched,
            tolerance_ma=self.tolerance_ma,
            verdict=verdict,
        )


def fault_names(bits: int) -> list[str]:
    """Names of the FaultFlag bits set in ``bits`` (unknown bits as ``bit_N``)."""
    names = []
    for n in range(32):
        if bits & (1 << n):
            try:
                names.append(str(FaultFlag(1 << n).name))
            except ValueError:
                names.append(f"bit_{n}")
    return names

