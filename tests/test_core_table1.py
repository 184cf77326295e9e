"""Table 1 rows and the 18 directed transitions, with the paper's (unmanaged) switching."""

from __future__ import annotations

import math

import pytest

from cps_controller.core.quadrant import DIRECTED_TRANSITIONS, STATE_TABLE, Role
from cps_controller.core.types import ControlState, FaultFlag
from test_core_support import (
    A_P,
    A_R,
    F_0,
    P_S,
    P_T,
    good_inputs,
    make_controller,
    pressures_for_force,
    run,
    unmanaged,
)

S = ControlState
Q_N = 20e-3 / 60.0
P_N = 5e5
I_OPEN = 500.0
I_MAX = 1600.0
V_HALF = 0.2 * (48.0 / 98.0)  # 50 % deflection with a 2 % deadband, v_max 200 mm/s

# (deflection %, load force N) that select each state from O.
COMMAND = {
    S.O: (0.0, F_0),
    S.I_R: (50.0, 10e3),
    S.I_F: (50.0, 40e3),
    S.IV: (50.0, -5e3),
    S.II: (-50.0, 20e3),
    S.III: (-50.0, -5e3),
}


def metering_dp(state: ControlState, p_a: float, p_b: float) -> float:
    return {
        S.I_R: P_S - p_a,
        S.I_F: P_S - p_a,
        S.II: p_a - P_T,
        S.III: P_S - p_b,
        S.IV: p_b - P_T,
    }[state]


@pytest.mark.parametrize("state", list(COMMAND))
def test_table1_row_gives_pattern_and_eq3_metering(state: ControlState) -> None:
    """Each Table 1 row: closed valves 0 mA, open ones I_max, the metering valve by Eq. 3."""
    ctrl = make_controller(unmanaged())
    deflection, force = COMMAND[state]
    result = run(ctrl, [good_inputs(0), good_inputs(1, deflection, force)])[-1]
    out = result.outputs
    assert out.state is state
    spec = STATE_TABLE[state]
    currents = out.currents_ma()
    p_a, p_b = pressures_for_force(force)
    for valve, role in enumerate(spec.roles):
        if role is Role.CLOSED:
            assert currents[valve] == 0.0
        elif role is Role.OPEN:
            assert currents[valve] == I_MAX
        else:
            area = A_P if spec.piston_side else A_R
            xi = V_HALF * area / Q_N * math.sqrt(P_N / metering_dp(state, p_a, p_b))
            assert out.metering == pytest.approx(min(1.0, xi), rel=1e-9)
            assert currents[valve] == pytest.approx(I_OPEN + min(1.0, xi) * (I_MAX - I_OPEN))
    if state is S.O:
        assert out.metering == 0.0


def test_unloaded_rod_at_rest_starts_extending_in_braking_state_iv() -> None:
    """With both chambers at the lifted tank pressure (F = F_0), extending starts in IV."""
    ctrl = make_controller(unmanaged())
    inputs = good_inputs(0, 50.0, pressure_a_pa=P_T, pressure_b_pa=P_T)
    assert run(ctrl, [inputs])[-1].outputs.state is S.IV


def test_rapid_mode_disabled_uses_force_mode() -> None:
    """With rapid mode disabled, a driving extension is I_F even inside I_R's band."""
    ctrl = make_controller(unmanaged(transitions={"rapid_mode_enabled": False}))
    assert run(ctrl, [good_inputs(0, 50.0, 10e3)])[-1].outputs.state is S.I_F


def test_the_transition_set_has_eighteen_directed_pairs() -> None:
    """NOTES.md's nine pairs, both ways, are eighteen distinct directed transitions."""
    assert len(set(DIRECTED_TRANSITIONS)) == 18


@pytest.mark.parametrize(("source", "target"), DIRECTED_TRANSITIONS, ids=lambda s: s.name)
def test_directed_transition_happens_in_one_cycle(
    source: ControlState, target: ControlState
) -> None:
    """Every directed transition of the set is taken the cycle its condition holds."""
    ctrl = make_controller(unmanaged())
    sequence = [good_inputs(0)]
    if source is not S.O:
        sequence.append(good_inputs(1, *COMMAND[source]))
    deflection, force = COMMAND[target]
    if target is S.O:
        deflection = 0.0
    elif source is not S.O:
        deflection = COMMAND[source][0]  # same direction: only the force changes
    sequence.append(good_inputs(2, deflection, force))
    results = run(ctrl, sequence)
    assert results[-2].outputs.state is source
    assert results[-1].outputs.state is target
    kinds = [(e.kind, e.fields.get("to_state")) for e in results[-1].events]
    assert ("state_changed", target.name) in kinds


@pytest.mark.parametrize("source", [S.I_R, S.I_F, S.IV])
def test_reversal_passes_through_standstill(source: ControlState) -> None:
    """Reversing the joystick in one cycle gives one cycle of O before the new direction."""
    ctrl = make_controller(unmanaged())
    results = run(
        ctrl,
        [
            good_inputs(0, *COMMAND[source]),
            good_inputs(1, -50.0, COMMAND[source][1]),
            good_inputs(2, -50.0, COMMAND[source][1]),
        ],
    )
    assert [r.outputs.state for r in results[:2]] == [source, S.O]
    assert results[2].outputs.state in (S.II, S.III)


def test_force_beyond_force_mode_band_is_flagged_and_the_supply_valve_holds() -> None:
    """F above p_S A_P - p_T A_R in I_F (p_A above p_S) is reported and PA gets 0 mA."""
    ctrl = make_controller(unmanaged())
    out = run(ctrl, [good_inputs(0, 50.0, 65e3)])[-1].outputs
    assert out.state is S.I_F
    assert out.fault_flags & FaultFlag.FORCE_OUT_OF_BAND
    assert out.fault_flags & FaultFlag.NO_PRESSURE_DROP
    assert out.current_pa_ma == 0.0 and out.metering == 0.0


def test_tensile_force_beyond_band_is_flagged_in_iv() -> None:
    """F below -p_S A_R + p_T A_P in IV is reported as out of band."""
    ctrl = make_controller(unmanaged())
    p_b = (0.5e5 * A_P + 30e3) / A_R  # p_A 0.5 bar, p_B just above p_S: still plausible
    out = run(ctrl, [good_inputs(0, 50.0, pressure_a_pa=0.5e5, pressure_b_pa=p_b)])[-1].outputs
    assert out.state is S.IV
    assert out.fault_flags & FaultFlag.FORCE_OUT_OF_BAND


def test_load_force_output_is_eq2() -> None:
    """The reported load force is p_A A_P - p_B A_R."""
    ctrl = make_controller(unmanaged())
    out = run(ctrl, [good_inputs(0, 0.0, pressure_a_pa=80e5, pressure_b_pa=30e5)])[-1].outputs
    assert out.load_force_n == pytest.approx(80e5 * A_P - 30e5 * A_R)
