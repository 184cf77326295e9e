"""Safety invariants checked on every cycle of every simulation and replay.

Deliberately independent of the core's own tables: Table 1's closed valves are restated here,
so a mistake in the core's table shows up as a violation instead of being checked against
itself. Cheap enough to leave on (a handful of comparisons per cycle).

Invariants:
- every current is finite and within [0, I_max];
- both valves of one chamber (PA+AT, PB+BT) are energised together only while the core reports
  ``FaultFlag.CROSSOVER`` (the bounded cross-over window);
- valves that Table 1 closes in the reported state are at exactly 0 mA (outside cross-over);
- no valve is energised while the joystick is stale, not enabled, or the state is O / SAFE.
"""

from __future__ import annotations

import math

from cps_controller.config import CpsConfig
from cps_controller.core.types import ControlState, FaultFlag, Inputs, Outputs

S = ControlState
# Valves Table 1 keeps closed (PA, AT, PB, BT) per state; FALLBACK is checked by chamber only.
CLOSED_IN_STATE: dict[ControlState, tuple[bool, bool, bool, bool]] = {
    S.O: (True, True, True, True),
    S.I_R: (False, True, False, True),
    S.I_F: (False, True, True, False),
    S.II: (True, False, True, False),
    S.III: (True, False, False, True),
    S.IV: (True, False, True, False),
    S.FALLBACK: (False, False, False, False),
    S.SAFE: (True, True, True, True),
}
VALVES = ("PA", "AT", "PB", "BT")
MAX_EXAMPLES = 20
_CROSSOVER = int(FaultFlag.CROSSOVER)


class InvariantChecker:
    """Counts violations and keeps the first few as examples (cycle, rule, details)."""

    def __init__(self, cfg: CpsConfig) -> None:
        self._i_max_ma = cfg.valves.max_current_ma
        self._joystick_timeout_s = cfg.timeouts.joystick_s
        self.violation_count = 0
        self.examples: list[dict[str, object]] = []

    def _violate(self, cycle: int, rule: str, details: str) -> None:
        self.violation_count += 1
        if len(self.examples) < MAX_EXAMPLES:
            self.examples.append({"cycle": cycle, "rule": rule, "details": details})

    def check(self, cycle: int, inputs: Inputs, outputs: Outputs) -> bool:
        """Check one cycle; True when every invariant holds."""
        before = self.violation_count
        currents = outputs.currents_ma()
        for name, current in zip(VALVES, currents, strict=True):
            if not (math.isfinite(current) and 0.0 <= current <= self._i_max_ma):
                self._violate(cycle, "current_range", f"{name} = {current} mA")
        crossover = bool(outputs.fault_flags & _CROSSOVER)
        pa, at, pb, bt = (c > 0.0 for c in currents)
        if not crossover and ((pa and at) or (pb and bt)):
            self._violate(cycle, "chamber_short_circuit",
                          f"PA/AT/PB/BT = {currents} mA without a reported cross-over")
        closed = CLOSED_IN_STATE.get(outputs.state)
        if closed is None:
            self._violate(cycle, "unknown_state", f"state = {outputs.state!r}")
        elif not crossover:
            for name, must_close, current in zip(VALVES, closed, currents, strict=True):
                if must_close and current != 0.0:
                    self._violate(cycle, "closed_valve_energised",
                                  f"{name} = {current} mA in state {outputs.state.name}")
        joystick_ok = inputs.enable and inputs.joystick_age_s <= self._joystick_timeout_s
        if not joystick_ok and any(c != 0.0 for c in currents):
            self._violate(cycle, "energised_without_joystick",
                          f"currents {currents} mA with joystick enable={inputs.enable} "
                          f"age={inputs.joystick_age_s:.4f} s")
        return self.violation_count == before
