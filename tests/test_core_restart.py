"""The restart interlock (issue 16, item 2): after any stop that closed the valves nothing moves
until the joystick has been seen neutral, with enable held, for ``faults.restart_neutral_ms``."""

from __future__ import annotations

import itertools
import math

from tests.test_core_support import good_inputs, make_config, make_controller, run

from cps_controller.core.types import ControlState, FaultFlag, Inputs

S = ControlState
NEUTRAL_MS = 30.0
NEUTRAL_CYCLES = 20  # 30 ms at 1.5 ms
CLOSED = (0.0, 0.0, 0.0, 0.0)


def controller(**faults: object):  # type: ignore[no-untyped-def]
    return make_controller(make_config(faults={"restart_neutral_ms": NEUTRAL_MS,
                                               "neutral_at_start": True, **faults}))


def seq(start: int, count: int, deflection: float, **fields: object) -> list[Inputs]:
    return [good_inputs(k, deflection, 10e3, **fields) for k in range(start, start + count)]


def test_the_configured_time_becomes_whole_cycles() -> None:
    """30 ms at 1.5 ms is 20 cycles of neutral with enable held."""
    assert controller().params.restart_neutral_cycles == NEUTRAL_CYCLES


def test_enable_pressed_with_the_lever_deflected_never_moves() -> None:
    """Toggling enable with the lever deflected (120 presses) never opens a valve."""
    ctrl = controller()
    inputs = [good_inputs(k, 60.0, 10e3, enable=k % 10 >= 5) for k in range(1200)]
    results = run(ctrl, inputs)
    assert all(r.outputs.currents_ma() == CLOSED for r in results)
    assert {r.outputs.state for r in results} == {S.O}
    assert all(r.outputs.fault_flags & FaultFlag.LATCHED for r in results)


def test_neutral_with_enable_for_the_configured_time_releases_and_one_cycle_less_does_not() -> None:
    """NEUTRAL_CYCLES - 1 cycles of neutral then a deflection: O; NEUTRAL_CYCLES: it moves."""
    short = run(controller(), seq(0, NEUTRAL_CYCLES - 1, 0.0) + seq(NEUTRAL_CYCLES - 1, 5, 50.0))
    assert all(r.outputs.currents_ma() == CLOSED for r in short)
    full = run(controller(), seq(0, NEUTRAL_CYCLES, 0.0) + seq(NEUTRAL_CYCLES, 5, 50.0))
    assert all(r.outputs.state is S.O for r in full[:NEUTRAL_CYCLES])
    assert full[NEUTRAL_CYCLES].outputs.state is not S.O
    assert any(c > 0.0 for c in full[NEUTRAL_CYCLES].outputs.currents_ma())
    # the count of a neutral, enabled joystick is no fault: no LATCHED meanwhile
    assert not any(r.outputs.fault_flags & FaultFlag.LATCHED for r in full)


def test_neutral_without_enable_does_not_release() -> None:
    """Neutral with enable released does not count: the operator must hold enable."""
    ctrl = controller()
    results = run(ctrl, seq(0, 3 * NEUTRAL_CYCLES, 0.0, enable=False)
                  + seq(3 * NEUTRAL_CYCLES, 5, 50.0))
    assert all(r.outputs.currents_ma() == CLOSED for r in results)


def started(ctrl, start: int = 0) -> tuple[list, object]:  # type: ignore[no-untyped-def]
    """A drive released by the interlock and moving: its results and last state."""
    results = run(ctrl, seq(start, NEUTRAL_CYCLES, 0.0) + seq(start + NEUTRAL_CYCLES, 10, 50.0))
    assert results[-1].outputs.state is not S.O
    return results, results[-1].state


def test_after_a_release_an_old_deflected_frame_does_not_move() -> None:
    """Enable released, then one old frame (deflected, enable pressed, counter passing): O."""
    ctrl = controller()
    _, state = started(ctrl)
    results = run(ctrl, seq(30, 3, 0.0, enable=False) + seq(33, 12, 50.0), state)
    assert all(r.outputs.currents_ma() == CLOSED for r in results)
    assert results[-1].outputs.fault_flags & FaultFlag.LATCHED


def test_after_a_safe_stop_the_drive_restarts_only_after_neutral_with_enable() -> None:
    """A stall (STALL|RUNTIME_FAULT for 5 cycles) forces SAFE; with the lever still deflected
    the drive stays closed; after NEUTRAL_CYCLES of neutral it follows the lever again."""
    ctrl = controller()
    _, state = started(ctrl)
    stall = int(FaultFlag.STALL | FaultFlag.RUNTIME_FAULT)
    after = (seq(30, 5, 50.0, external_faults=stall) + seq(35, 100, 50.0)
             + seq(135, NEUTRAL_CYCLES, 0.0) + seq(135 + NEUTRAL_CYCLES, 5, 50.0))
    results = run(ctrl, after, state)
    assert all(r.outputs.state is S.SAFE for r in results[:5])
    assert results[0].outputs.fault_flags & FaultFlag.STALL
    assert all(r.outputs.currents_ma() == CLOSED for r in results[:105 + NEUTRAL_CYCLES])
    assert results[-1].outputs.state is not S.O


def test_a_stale_joystick_arms_the_interlock_and_fresh_deflected_frames_do_not_move() -> None:
    """30 s without joystick frames, then fresh frames with the lever deflected: still O."""
    ctrl = controller()
    _, state = started(ctrl)
    results = run(ctrl, seq(30, 5, 50.0, joystick_age_s=30.0) + seq(35, 50, 50.0), state)
    assert all(r.outputs.currents_ma() == CLOSED for r in results)


def test_an_invalid_reading_latches_instead_of_flapping() -> None:
    """A deflection alternating between NaN and valid (deflected) stays in O: no flapping."""
    ctrl = controller()
    _, state = started(ctrl)
    inputs = [good_inputs(k, math.nan if k % 2 else 50.0, 10e3) for k in range(31, 831)]
    results = run(ctrl, inputs, state)
    assert {r.outputs.state for r in results} == {S.O}
    changes = sum(a.outputs.state is not b.outputs.state
                  for a, b in itertools.pairwise(results))
    assert changes == 0
