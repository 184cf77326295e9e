"""Spike filter, frozen readings and hydraulic plausibility, on the pure core.

Inputs are physically consistent for the state they drive (I_R: p_B at p_S, the rod at v_d)
with a 0.05 bar alternation on both readings (one LSB of the contract), as a real transducer
never repeats itself exactly; each test then breaks one thing.
"""

from __future__ import annotations

import math
from typing import Any

from cps_controller.core.controller import Controller
from cps_controller.core.plausibility import Plausibility
from cps_controller.core.state import StepResult
from cps_controller.core.types import ControlState, FaultFlag, Inputs
from test_core_support import (
    CHECKS_ON,
    P_S,
    make_config,
    make_controller,
    pressures_for_force,
    run,
)
from test_core_support import good_inputs as base_inputs

S = ControlState
F = FaultFlag
DEFLECTION = 50.0  # 97.96 mm/s with Table A1a's joystick
FORCE_N = 10e3  # I_R: F_0 < F < p_S (A_P - A_R)
LSB_PA = 0.05e5


def checked(**faults: Any) -> Controller:
    """The core with the filters and checks as shipped (dither off for exact currents)."""
    return make_controller(make_config(faults={**CHECKS_ON, **faults}, dither={"enabled": False}))


def v_desired(ctrl: Controller, deflection: float = DEFLECTION) -> float:
    return ctrl._joystick.velocity_m_s(deflection)


def drive(k: int, ctrl: Controller, deflection: float = DEFLECTION, *, p_a_pa: float | None = None,
          p_b_pa: float = P_S, velocity_m_s: float | None = None, position_m: float = 0.4,
          noise: bool = True, **overrides: Any) -> Inputs:
    """Cycle ``k`` of a healthy I_R extension; ``velocity_m_s`` defaults to v_d, a given
    ``p_a_pa`` is sent as it is (no wobble)."""
    p_a, p_b = pressures_for_force(FORCE_N, p_b_pa)
    wobble = LSB_PA * (k % 2) if noise else 0.0
    fields: dict[str, Any] = {
        "pressure_a_pa": p_a + wobble if p_a_pa is None else p_a_pa,  # given: exactly
        "pressure_b_pa": p_b + wobble,
        "position_m": position_m,
        "velocity_m_s": v_desired(ctrl, deflection) if velocity_m_s is None else velocity_m_s,
        "position_age_s": 0.0005,
    }
    fields.update(overrides)
    return base_inputs(k, deflection, **fields)


def settle_cycles(ctrl: Controller) -> int:
    return ctrl.params.plausibility_settle_cycles


def states(results: list[StepResult]) -> list[ControlState]:
    return [r.outputs.state for r in results]


def first(results: list[StepResult], flag: FaultFlag) -> int:
    return next((k for k, r in enumerate(results) if r.outputs.fault_flags & flag), -1)


def test_a_healthy_extension_raises_no_plausibility_or_sensor_fault() -> None:
    """Consistent readings and motion for 2 s: I_R throughout, no SENSOR_x, no
    HYDRAULIC_PLAUSIBILITY."""
    ctrl = checked()
    results = run(ctrl, [drive(k, ctrl) for k in range(1400)])
    assert set(states(results)) == {S.I_R}
    assert all(not r.outputs.fault_flags & (F.HYDRAULIC_PLAUSIBILITY | F.SENSOR_A | F.SENSOR_B)
               for r in results)


# --- spike filter ------------------------------------------------------------------------


def test_a_single_in_range_spike_never_changes_the_state() -> None:
    """One p_A reading 100 bar low (F below F_0: IV for the plain core) leaves the filtered core
    in I_R; without the filter the same spike changes the state."""
    spike_k = 150
    def seq(ctrl: Controller) -> list[Inputs]:
        p_a, _ = pressures_for_force(FORCE_N, P_S)
        return [drive(k, ctrl, p_a_pa=p_a - 100e5 if k == spike_k else None)
                for k in range(spike_k + 20)]
    filtered = checked()
    assert set(states(run(filtered, seq(filtered)))) == {S.I_R}
    plain = checked(spike_filter=False)
    assert states(run(plain, seq(plain)))[spike_k] is not S.I_R


def test_a_spike_outside_the_sensor_range_is_still_flagged_in_its_cycle() -> None:
    """The filter feeds force and metering; the range check sees the raw reading: a 480 bar
    spike raises SENSOR_A and FALLBACK in its own cycle."""
    ctrl = checked()
    results = run(ctrl, [drive(k, ctrl, p_a_pa=480e5 if k == 100 else None) for k in range(101)])
    assert results[100].outputs.fault_flags & F.SENSOR_A
    assert results[100].outputs.state is S.FALLBACK


# --- frozen readings ---------------------------------------------------------------------


def frozen_cycles(ctrl: Controller) -> int:
    return ctrl.params.frozen_cycles


def test_a_constant_reading_in_steady_motion_is_not_a_fault() -> None:
    """p_A bit-identical for 2 s with v_d and the state unchanged: the true pressure may well be
    constant (noise-free simulation), so no SENSOR_A."""
    ctrl = checked()
    seq = [drive(k, ctrl, p_a_pa=130e5 if k >= 50 else None) for k in range(1400)]
    assert first(run(ctrl, seq), F.SENSOR_A) == -1


def test_a_reading_frozen_while_the_command_changes_raises_sensor_a_after_its_time() -> None:
    """p_A frozen from cycle 50, v_d changed by more than faults.frozen_excitation_mm_s at cycle
    100: SENSOR_A (and FALLBACK) exactly faults.frozen_reading_ms later; it clears once the
    reading moves again."""
    ctrl = checked()
    n = frozen_cycles(ctrl)
    assert n == math.ceil(CHECKS_ON["frozen_reading_ms"] / 1.5 - 1e-9)
    seq = [drive(k, ctrl, 80.0 if k >= 100 else DEFLECTION, p_a_pa=130e5 if k >= 50 else None,
                 velocity_m_s=0.0 if k >= 100 else None, position_age_s=math.inf)
           for k in range(100 + n + 10)]
    seq += [drive(k, ctrl, 80.0, position_age_s=math.inf)
            for k in range(len(seq), len(seq) + 20)]
    results = run(ctrl, seq)
    assert first(results, F.SENSOR_A) == 100 + n - 1
    assert results[100 + n - 1].outputs.state is S.FALLBACK
    assert not results[-1].outputs.fault_flags & F.SENSOR_A  # reading moves: cleared
    assert not any(r.outputs.fault_flags & F.SENSOR_B for r in results)


def test_a_reading_frozen_across_a_state_change_is_caught() -> None:
    """A state change (I_R -> I_F) is excitation too: p_A frozen across it raises SENSOR_A."""
    ctrl = checked()
    n = frozen_cycles(ctrl)
    p_a_high, _ = pressures_for_force(40e3, 20e5)  # I_F load, p_B at tank
    seq = [drive(k, ctrl, p_a_pa=p_a_high if k >= 100 else None,
                 p_b_pa=20e5 if k >= 100 else P_S, position_age_s=math.inf)
           for k in range(100)]
    seq += [base_inputs(k, DEFLECTION, pressure_a_pa=p_a_high,
                        pressure_b_pa=20e5 + LSB_PA * (k % 2))
            for k in range(100, 100 + 2 * n)]
    results = run(ctrl, seq)
    changed = next(k for k, r in enumerate(results) if r.outputs.state is S.I_F)
    assert 0 <= first(results, F.SENSOR_A) <= changed + n


def test_readings_at_a_line_pressure_are_not_counted_as_frozen() -> None:
    """Retracting against the end stop: p_A exactly p_T (AT open), p_B exactly p_S (no flow
    through PB), both bit-identical while v_d changes: a chamber open to a line without flow
    sits at it (faults.frozen_line_band_bar), so no SENSOR_x."""
    ctrl = checked()
    seq = [base_inputs(k, -50.0 if k < 100 else -80.0, pressure_a_pa=20e5, pressure_b_pa=P_S,
                       position_m=0.0, velocity_m_s=0.0, position_age_s=0.0005)
           for k in range(100 + 2 * frozen_cycles(ctrl))]
    results = run(ctrl, seq)
    assert {r.outputs.state for r in results[1:]} == {S.III}
    assert all(not r.outputs.fault_flags & (F.SENSOR_A | F.SENSOR_B) for r in results)


# --- valve line --------------------------------------------------------------------------


def test_a_fully_open_valve_off_its_line_goes_safe_until_the_joystick_is_neutral() -> None:
    """I_R with p_B 60 bar below p_S (BT leaking into the regenerating chamber): once settled,
    HYDRAULIC_PLAUSIBILITY and SAFE after faults.valve_check_persist_ms; the event names BT;
    SAFE holds while the joystick stays deflected, O once it is neutral, then I_R again."""
    ctrl = checked()
    persist = ctrl.params.valve_persist_cycles
    settle = settle_cycles(ctrl)
    start = 10
    trip = max(settle, start) + persist  # dwell counted from the first I_R cycle (cycle 0)
    seq = [drive(k, ctrl, p_b_pa=P_S - 60e5 if k >= start else P_S) for k in range(trip + 50)]
    seq += [drive(k, ctrl, 0.0) for k in range(len(seq), len(seq) + 3)]
    seq += [drive(k, ctrl) for k in range(len(seq), len(seq) + 3)]
    results = run(ctrl, seq)
    k_trip = first(results, F.HYDRAULIC_PLAUSIBILITY)
    assert k_trip == trip
    assert all(r.outputs.state is S.SAFE and r.outputs.currents_ma() == (0.0,) * 4
               for r in results[k_trip:trip + 50])
    event = next(e for e in results[k_trip].events if e.kind == "plausibility_fault")
    assert event.fields["check"] == "valve_line" and event.fields["chamber"] == "B"
    assert event.fields["open_valve"] == "PB"
    assert event.fields["suspects"][0].startswith("BT")
    neutral = trip + 50
    assert results[neutral].outputs.state is S.O
    assert not results[neutral].outputs.fault_flags & F.HYDRAULIC_PLAUSIBILITY
    assert results[-1].outputs.state is S.I_R


def test_a_chamber_pushed_above_its_open_line_suspects_the_open_valve() -> None:
    """I_R with p_B 40 bar above p_S (B cut off from supply and compressed): PB is the suspect."""
    ctrl = checked()
    seq = [drive(k, ctrl, p_b_pa=P_S + 40e5) for k in range(400)]
    results = run(ctrl, seq)
    k = first(results, F.HYDRAULIC_PLAUSIBILITY)
    assert k > 0
    event = next(e for e in results[k].events if e.kind == "plausibility_fault")
    assert event.fields["suspects"][0] == "PB stuck closed"


def test_the_valve_line_check_waits_for_the_valves_to_settle() -> None:
    """Off-line readings from the first cycle count only after plausibility_settle_t_v t_V."""
    ctrl = checked()
    assert settle_cycles(ctrl) == math.ceil(3.0 * 100.0 / 1.5 - 1e-9)
    results = run(ctrl, [drive(k, ctrl, p_b_pa=P_S - 60e5) for k in range(settle_cycles(ctrl))])
    assert first(results, F.HYDRAULIC_PLAUSIBILITY) == -1


def test_a_valve_line_excess_within_the_open_valves_loss_is_healthy() -> None:
    """p_B above p_S by the loss of a fully open PB at v_d (plus 15 bar) is no excess."""
    ctrl = checked()
    plaus: Plausibility = ctrl.plausibility
    v = v_desired(ctrl)
    loss_pa = plaus.lines[S.I_R].loss_coeff_pa_s2_m2 * v * v
    seq = [drive(k, ctrl, p_b_pa=P_S + loss_pa + 15e5) for k in range(800)]
    assert first(run(ctrl, seq), F.HYDRAULIC_PLAUSIBILITY) == -1


# --- motion ------------------------------------------------------------------------------


def test_motion_against_the_command_goes_safe_after_its_travel() -> None:
    """Extending, the rod retracts at 100 mm/s: SAFE once the travel beyond the allowance
    reaches motion_against_travel_mm (the check starts with the direction, no settling)."""
    ctrl = checked()
    p = ctrl.params
    per_cycle_m = (0.1 - p.against_allowance_m_s) * 1.5e-3
    expected = math.floor(p.against_travel_m / per_cycle_m) + 1
    results = run(ctrl, [drive(k, ctrl, velocity_m_s=-0.1) for k in range(expected + 10)])
    k = first(results, F.HYDRAULIC_PLAUSIBILITY)
    assert abs(k - expected) <= 1
    event = next(e for e in results[k].events if e.kind == "plausibility_fault")
    assert event.fields["check"] == "motion_against"
    assert results[k].outputs.state is S.SAFE


def test_motion_checks_do_not_run_without_fresh_position_frames() -> None:
    """A machine without the cord sensor: the same retraction with the position stale (or never
    received) raises nothing."""
    ctrl = checked()
    for age in (math.inf, 0.05):
        seq = [drive(k, ctrl, velocity_m_s=-0.1, position_age_s=age) for k in range(600)]
        assert first(run(ctrl, seq), F.HYDRAULIC_PLAUSIBILITY) == -1


def test_a_stalled_rod_in_a_settled_state_is_a_fault_but_not_at_the_end_stop() -> None:
    """v = 0 while I_R meters for v_d: motion_stall once settled; the same at the end stop
    (within motion_end_margin_mm of the stroke) is not a fault."""
    ctrl = checked()
    results = run(ctrl, [drive(k, ctrl, velocity_m_s=0.0) for k in range(600)])
    k = first(results, F.HYDRAULIC_PLAUSIBILITY)
    assert settle_cycles(ctrl) < k < 600
    assert next(e for e in results[k].events
                if e.kind == "plausibility_fault").fields["check"] == "motion_stall"
    at_stop = [drive(k, ctrl, velocity_m_s=0.0, position_m=0.798) for k in range(600)]
    assert first(run(ctrl, at_stop), F.HYDRAULIC_PLAUSIBILITY) == -1


def test_overspeed_is_a_fault() -> None:
    """The rod at twice v_d in a settled I_R (a stuck-open metering valve): motion_overspeed."""
    ctrl = checked()
    results = run(ctrl, [drive(k, ctrl, velocity_m_s=2.0 * v_desired(ctrl)) for k in range(600)])
    k = first(results, F.HYDRAULIC_PLAUSIBILITY)
    assert k > 0
    assert next(e for e in results[k].events
                if e.kind == "plausibility_fault").fields["check"] == "motion_overspeed"


def test_plausibility_checks_can_be_switched_off() -> None:
    """faults.plausibility_checks = false: the same stall and off-line chamber raise nothing."""
    ctrl = checked(plausibility_checks=False)
    seq = [drive(k, ctrl, velocity_m_s=0.0, p_b_pa=P_S - 60e5) for k in range(600)]
    assert first(run(ctrl, seq), F.HYDRAULIC_PLAUSIBILITY) == -1
