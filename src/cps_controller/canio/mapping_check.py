"""``config check``'s look at the CAN mapping: what a resolved contract cannot show by itself.

The contract already refuses a missing role, message or signal, an unknown unit, a non-finite
scale, an E2E layout that does not fit and (through cantools' strict loading) overlapping
signals and signals beyond the message's length. Here: a signal used by two roles, and a
signal whose physical range cannot carry what the configuration needs (currents up to
``valves.max_current_ma``, pressures up to ``faults.pressure_max_bar``, the deflection over
+-100 %). Every problem names the role, the message, the signal, what it is and what is needed,
in the user's names and the controller's units. Set-up only.
"""

from __future__ import annotations

from cps_controller.canio.contract import Contract
from cps_controller.config import CpsConfig

_PRESSURES = ("pressure_a", "pressure_b", "pressure_s", "pressure_t")
_CURRENTS = ("current_pa", "current_at", "current_pb", "current_bt")


def mapping_problems(contract: Contract, cfg: CpsConfig) -> list[str]:
    """Every problem of the mapping (empty: none)."""
    problems: list[str] = []
    seen: dict[tuple[str, str], str] = {}
    for binding in contract.bindings():
        where = (binding.message, binding.signal.name)
        other = seen.get(where)
        if other is not None:
            problems.append(
                f"roles {other!r} and {binding.role!r} both map to {where[0]}.{where[1]}: "
                f"each role needs a signal of its own")
        seen[where] = binding.role
    needs: list[tuple[tuple[str, ...], float, float, str]] = [
        (_CURRENTS, 0.0, cfg.valves.max_current_ma,
         f"0..{cfg.valves.max_current_ma:g} mA (valves.max_current_ma)"),
        (_PRESSURES, 0.0, cfg.faults.pressure_max_bar,
         f"up to {cfg.faults.pressure_max_bar:g} bar (faults.pressure_max_bar, the sensor "
         f"range)"),
        (("deflection",), -100.0, 100.0, "-100..100 % (full deflection both ways)"),
    ]
    for roles, low, high, what in needs:
        for role in roles:
            binding = contract.binding(role)
            sig = binding.signal
            if sig.low > low + 1e-9 or sig.high < high - 1e-9:
                problems.append(
                    f"role {role!r} -> {binding.message}.{sig.name}: the signal carries "
                    f"{sig.low:g}..{sig.high:g} {sig.unit}; the configuration needs {what}")
    return problems
