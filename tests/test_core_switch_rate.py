"""The bounded switching rate (issue 16, item 4): a flapping joystick cannot switch any seat
valve more often than ``transitions.max_switch_rate_hz``; closing is never delayed."""

from __future__ import annotations

import itertools

from tests.test_core_support import good_inputs, make_config, make_controller, run

from cps_controller.core.types import FaultFlag
from cps_controller.cycle.invariants import InvariantChecker

PERIOD_S = 1.5e-3


def openings(results: list, valve: int) -> list[int]:  # type: ignore[type-arg]
    """The cycles in which ``valve`` (0 PA .. 3 BT) went from 0 mA to a current."""
    found = []
    before = 0.0
    for k, r in enumerate(results):
        now = r.outputs.currents_ma()[valve]
        if now > 0.0 and before == 0.0:
            found.append(k)
        before = now
    return found


def flapping(period_cycles: int, n: int = 2000) -> list:  # type: ignore[type-arg]
    """The lever flapping between 50 % and neutral every ``period_cycles`` cycles."""
    return [good_inputs(k, 50.0 if (k // period_cycles) % 2 == 0 else 0.0, 10e3)
            for k in range(n)]


def test_a_lever_flapping_every_10_ms_switches_no_valve_faster_than_20_hz() -> None:
    """Flapping every 10 ms (50 Hz of lever changes): each valve opens at most every 50 ms."""
    cfg = make_config()
    ctrl = make_controller(cfg)
    results = run(ctrl, flapping(7))
    interval = ctrl.params.switch_interval_cycles
    assert interval == 34  # 50 ms at 1.5 ms, rounded up
    for valve in range(4):
        ks = openings(results, valve)
        assert all(b - a >= interval for a, b in itertools.pairwise(ks)), (valve, ks)
    pa = openings(results, 0)
    assert len(pa) >= 10  # it does still move: once per interval at most
    rate_hz = (len(pa) - 1) / ((pa[-1] - pa[0]) * PERIOD_S)
    assert rate_hz <= 20.0
    assert any(r.outputs.fault_flags & FaultFlag.SWITCH_RATE for r in results)


def test_a_lever_flapping_every_cycle_is_bounded_too_and_the_invariant_holds() -> None:
    """Flapping every cycle (333 Hz): still <= 20 Hz per valve; the invariant checker, which
    restates the rule, finds no violation."""
    cfg = make_config()
    ctrl = make_controller(cfg)
    inputs = flapping(1)
    results = run(ctrl, inputs)
    checker = InvariantChecker(cfg)
    for k, (i, r) in enumerate(zip(inputs, results, strict=True)):
        checker.check(k, i, r.outputs)
    assert checker.violation_count == 0, checker.by_rule
    for valve in range(4):
        ks = openings(results, valve)
        assert all(b - a >= 34 for a, b in itertools.pairwise(ks))


def test_closing_is_never_delayed() -> None:
    """Neutral after motion closes every valve in that same cycle, whatever the rate limit."""
    ctrl = make_controller(make_config())
    results = run(ctrl, [good_inputs(k, 50.0, 10e3) for k in range(5)]
                  + [good_inputs(5, 0.0, 10e3)])
    assert any(c > 0.0 for c in results[4].outputs.currents_ma())
    assert results[5].outputs.currents_ma() == (0.0, 0.0, 0.0, 0.0)


def test_the_invariant_reports_a_valve_opened_too_soon() -> None:
    """A command sequence that opens PA twice within 10 cycles breaks the switch_rate rule."""
    from cps_controller.core.types import ControlState, Outputs

    cfg = make_config()
    checker = InvariantChecker(cfg)
    on = Outputs(current_pa_ma=1600.0, current_pb_ma=1600.0, state=ControlState.I_R)
    off = Outputs(state=ControlState.O)
    pattern = [on, on, off, off, on]
    for k, outputs in enumerate(pattern):
        checker.check(k, good_inputs(k, 50.0, 10e3), outputs)
    assert checker.by_rule.get("switch_rate", 0) >= 1
