"""Transition management: hysteresis, dwell, loss-aware limits, cross-over window, ramp-in."""

from __future__ import annotations

import itertools

import pytest

from cps_controller.core.controller import Controller
from cps_controller.core.state import StepResult
from cps_controller.core.types import ControlState, FaultFlag
from test_core_support import (
    F_0,
    F_RAPID,
    good_inputs,
    make_config,
    make_controller,
    run,
    unmanaged,
)

S = ControlState
I_MAX = 1600.0


def managed(**sections: dict[str, object]):  # type: ignore[no-untyped-def]
    sections.setdefault("dither", {})["enabled"] = False
    return make_config(**sections)


def test_braking_state_left_for_rapid_mode_once_its_valve_saturates() -> None:
    """Unloaded extension: starts in IV; when BT saturates (load too small) it goes to I_R."""
    ctrl = make_controller(managed())
    dwell = ctrl.transitions.dwell_cycles
    # The rod accelerates: B's pressure falls towards tank, BT saturates at dp -> 0.
    seq = [good_inputs(k, 50.0, F_0 - 2000.0) for k in range(5)]
    seq += [good_inputs(k, 50.0, F_0 - 5.0) for k in range(5, dwell + 10)]
    states = [r.outputs.state for r in run(ctrl, seq)]
    assert states[0] is S.IV
    assert S.I_R in states
    first = states.index(S.I_R)
    assert first >= dwell  # not before the minimum dwell
    assert all(s is S.I_R for s in states[first:])  # and it stays


def test_force_noise_around_f0_does_not_toggle_with_management() -> None:
    """F jittering about F_0 past the loss band but by less than loss + hysteresis keeps one
    state with management; without it (no hysteresis, no dwell) it toggles every cycle."""
    v_d = run(make_controller(unmanaged()), [good_inputs(0, -50.0)])[0].outputs.velocity_desired_m_s
    loss_n = make_controller(unmanaged()).transitions.loss_n(v_d)
    jitter_n = loss_n + 300.0  # past the loss-aware limit, 700 N short of limit + hysteresis
    assert jitter_n < loss_n + make_controller(managed()).transitions.hysteresis_n
    forces = [F_0 + (jitter_n if k % 2 else -jitter_n) for k in range(200)]
    seq = [good_inputs(k, -50.0, f) for k, f in enumerate(forces)]
    managed_states = {r.outputs.state for r in run(make_controller(managed()), seq)}
    unmanaged_states = [r.outputs.state for r in run(make_controller(unmanaged()), seq)]
    assert len(managed_states) == 1
    changes = sum(a is not b for a, b in itertools.pairwise(unmanaged_states))
    assert changes > 100


def test_without_management_force_inside_the_loss_band_does_not_switch() -> None:
    """Off, the limits stay loss-aware (the paper's Table 1 for valves that lose force): F
    jittering about F_0 by less than loss(v_d) keeps the driving state, no switching."""
    v_d = run(make_controller(unmanaged()), [good_inputs(0, -50.0)])[0].outputs.velocity_desired_m_s
    jitter_n = 0.8 * make_controller(unmanaged()).transitions.loss_n(v_d)
    assert jitter_n > 200.0  # a jitter plain Table 1 on F_0 would follow every cycle
    forces = [F_0 + (jitter_n if k % 2 else -jitter_n) for k in range(200)]
    seq = [good_inputs(k, -50.0, f) for k, f in enumerate(forces)]
    states = [r.outputs.state for r in run(make_controller(unmanaged()), seq)]
    assert set(states[1:]) == {S.III}


def test_without_management_hysteresis_dwell_window_and_ramp_are_zero() -> None:
    """transitions.enabled = false turns off exactly our anti-toggling measures: no hysteresis,
    no dwell, no cross-over window, no ramp; the loss coefficient is the managed one."""
    off = make_controller(unmanaged()).transitions
    on = make_controller(managed()).transitions
    assert (off.hysteresis_n, off.dwell_cycles, off.crossover_cycles, off.ramp_cycles) == (
        0.0, 0, 0, 0)
    assert min(on.hysteresis_n, on.dwell_cycles, on.crossover_cycles, on.ramp_cycles) > 0
    assert off.loss_coeff_n_s2_m2 == on.loss_coeff_n_s2_m2 > 0.0


def test_without_management_a_saturated_braking_valve_hands_over_at_once() -> None:
    """Unloaded extension off: IV is left for I_R in the cycle after its valve saturates (the
    saturation exit stays, without the dwell that delays it with management)."""
    ctrl = make_controller(unmanaged())
    seq = [good_inputs(k, 50.0, F_0 - 2000.0) for k in range(5)]
    seq += [good_inputs(k, 50.0, F_0 - 5.0) for k in range(5, 40)]
    states = [r.outputs.state for r in run(ctrl, seq)]
    assert states[0] is S.IV
    first = states.index(S.I_R)
    assert first < make_controller(managed()).transitions.dwell_cycles
    assert all(s is S.I_R for s in states[first:])


def test_minimum_dwell_delays_a_change_between_moving_states() -> None:
    """A clear force change is followed only after min_dwell in the present state."""
    ctrl = make_controller(managed())
    dwell = ctrl.transitions.dwell_cycles
    seq = [good_inputs(0, -50.0, 20e3)] + [
        good_inputs(k, -50.0, -15e3) for k in range(1, dwell + 3)
    ]
    states = [r.outputs.state for r in run(ctrl, seq)]
    assert states[0] is S.II
    assert states.index(S.III) == dwell


def test_stop_is_never_delayed_by_dwell() -> None:
    """Joystick neutral closes everything in the same cycle, whatever the dwell."""
    ctrl = make_controller(managed())
    out = run(ctrl, [good_inputs(0, 50.0, 10e3), good_inputs(1, 0.0, 10e3)])[-1].outputs
    assert out.state is S.O and out.currents_ma() == (0.0, 0.0, 0.0, 0.0)


def test_rapid_to_force_mode_before_the_rapid_limit_with_hysteresis() -> None:
    """I_R -> I_F once F nears p_S (A_P - A_R) less the valve losses; back only below it - 2h."""
    ctrl = make_controller(managed())
    dwell = ctrl.transitions.dwell_cycles
    v = ctrl.step(ctrl.initial_state(), good_inputs(0, 50.0, 10e3)).outputs.velocity_desired_m_s
    limit = F_RAPID - ctrl.transitions.loss_n(v)
    h = ctrl.transitions.hysteresis_n
    seq = [good_inputs(k, 50.0, 10e3) for k in range(dwell + 1)]
    seq += [good_inputs(k, 50.0, limit - 0.5 * h) for k in range(dwell + 1, 2 * dwell + 3)]
    seq += [good_inputs(k, 50.0, limit - 1.5 * h) for k in range(2 * dwell + 3, 4 * dwell)]
    seq += [good_inputs(k, 50.0, limit - 2.5 * h) for k in range(4 * dwell, 6 * dwell)]
    states = [r.outputs.state for r in run(ctrl, seq)]
    assert states[dwell] is S.I_R
    assert states[2 * dwell + 2] is S.I_F
    assert states[4 * dwell - 1] is S.I_F  # inside the hysteresis: stays
    assert states[-1] is S.I_R


def crossover_run(
    cfg_sections: dict[str, dict[str, object]],
) -> tuple[list[tuple[float, float, float, float]], list[StepResult], Controller]:
    ctrl = make_controller(managed(**cfg_sections))
    dwell = ctrl.transitions.dwell_cycles
    seq = [good_inputs(k, 50.0, 10e3) for k in range(dwell + 1)]
    seq += [good_inputs(k, 50.0, 40e3) for k in range(dwell + 1, dwell + 20)]
    results = run(ctrl, seq)
    return [r.outputs.currents_ma() for r in results], results, ctrl


def test_crossover_window_holds_old_valve_for_the_configured_cycles() -> None:
    """At I_R -> I_F, BT opens at once and PB stays open for exactly the window, reported."""
    currents, results, ctrl = crossover_run({})
    window = ctrl.crossover_cycles
    assert window == 6  # 9 ms at 1.5 ms
    switch = next(i for i, r in enumerate(results) if r.outputs.state is S.I_F)
    for k in range(switch, switch + window):
        assert currents[k][2] == I_MAX and currents[k][3] == I_MAX
        assert results[k].outputs.fault_flags & FaultFlag.CROSSOVER
    assert currents[switch + window][2] == 0.0 and currents[switch + window][3] == I_MAX
    kinds = [e.kind for r in results for e in r.events]
    assert "crossover_started" in kinds and "crossover_ended" in kinds


def test_without_management_the_valves_swap_in_one_cycle() -> None:
    """Unmanaged: PB closes the cycle BT opens (the paper's switching), no cross-over."""
    ctrl = make_controller(unmanaged())
    results = run(ctrl, [good_inputs(0, 50.0, 10e3), good_inputs(1, 50.0, 40e3)])
    assert results[1].outputs.currents_ma()[2:] == (0.0, I_MAX)
    assert not results[1].outputs.fault_flags & FaultFlag.CROSSOVER


def test_metering_ramps_in_from_closed() -> None:
    """From O the metering opening rises at most 1/ramp per cycle until it reaches its target."""
    ctrl = make_controller(managed())
    ramp = ctrl.transitions.ramp_cycles
    results = run(ctrl, [good_inputs(k, 100.0, 10e3) for k in range(ramp + 2)])
    xis = [r.outputs.metering for r in results]
    for before, after in itertools.pairwise(xis):
        assert after - before <= 1.0 / ramp + 1e-12
    assert xis[0] == pytest.approx(1.0 / ramp)
    unlimited = run(make_controller(unmanaged()), [good_inputs(0, 100.0, 10e3)])[0]
    assert xis[-1] == pytest.approx(unlimited.outputs.metering)


def test_retraction_loaded_then_unloaded_goes_from_ii_to_iii() -> None:
    """A compressive load retracts braking in II; once unloaded, II saturates and III follows."""
    ctrl = make_controller(managed())
    dwell = ctrl.transitions.dwell_cycles
    seq = [good_inputs(k, -50.0, 40e3) for k in range(dwell + 2)]
    seq += [good_inputs(k, -50.0, F_0 + 1.0) for k in range(dwell + 2, 3 * dwell)]
    states = [r.outputs.state for r in run(ctrl, seq)]
    assert states[0] is S.II
    assert states[-1] is S.III
