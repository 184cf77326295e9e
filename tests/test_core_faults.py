"""Supervision and fault policy: joystick, chamber sensors, supply, external faults, exits."""

from __future__ import annotations

import math
from typing import Any

import pytest

from cps_controller.core.types import ControlState, FaultFlag, Inputs, SensorStatus
from test_core_support import A_P, A_R, P_S, P_T, good_inputs, make_config, make_controller, run

S = ControlState
I_MAX = 1600.0
CLOSED = (0.0, 0.0, 0.0, 0.0)


def cfg(**sections: dict[str, Any]):  # type: ignore[no-untyped-def]
    sections.setdefault("dither", {})["enabled"] = False
    return make_config(**sections)


@pytest.mark.parametrize(
    ("override", "flag"),
    [
        ({"joystick_age_s": 0.2}, FaultFlag.JOYSTICK_STALE),
        ({"joystick_age_s": math.inf}, FaultFlag.JOYSTICK_STALE),
        ({"deflection_percent": math.nan}, FaultFlag.JOYSTICK_INVALID),
        ({"deflection_percent": 180.0}, FaultFlag.JOYSTICK_INVALID),
        ({"enable": False}, FaultFlag.NONE),
    ],
    ids=["stale", "never", "nan", "range", "not-enabled"],
)
def test_unusable_joystick_closes_all_valves_in_o(
    override: dict[str, Any], flag: FaultFlag
) -> None:
    """A stale, invalid or not enabled joystick gives state O with all four valves at 0 mA."""
    ctrl = make_controller(cfg())
    results = run(ctrl, [good_inputs(0, 50.0, 10e3), good_inputs(1, 50.0, 10e3, **override)])
    out = results[-1].outputs
    assert results[0].outputs.state is S.I_R
    assert out.state is S.O and out.currents_ma() == CLOSED
    assert out.fault_flags & flag == flag
    if flag:
        assert any(e.kind == "fault_raised" for e in results[-1].events)


def test_joystick_e2e_error_is_flagged_but_last_accepted_values_are_used() -> None:
    """A rejected joystick frame raises JOYSTICK_E2E without stopping the drive."""
    ctrl = make_controller(cfg())
    out = run(ctrl, [good_inputs(0, 50.0, 10e3, joystick_e2e_error=True)])[-1].outputs
    assert out.fault_flags & FaultFlag.JOYSTICK_E2E
    assert out.state is S.I_R


CHAMBER_FAULTS = [
    ({"status_a": SensorStatus.ERROR}, FaultFlag.SENSOR_A),
    ({"status_b": SensorStatus.NOT_AVAILABLE}, FaultFlag.SENSOR_B),
    ({"pressure_a_pa": math.nan}, FaultFlag.SENSOR_A),
    ({"pressure_b_pa": -1e5}, FaultFlag.SENSOR_B),
    ({"pressure_b_pa": 600e5}, FaultFlag.SENSOR_B),  # beyond the sensor range
    ({"chamber_age_s": 0.05}, FaultFlag.CHAMBER_STALE),
    ({"pressure_a_pa": 460e5}, FaultFlag.SENSOR_A),  # beyond pressure_max_bar = 450
]
IDS = ["status-a", "status-b", "nan", "negative", "range-b", "stale", "range-a"]


@pytest.mark.parametrize(("override", "flag"), CHAMBER_FAULTS, ids=IDS)
def test_chamber_fault_enters_coupled_fallback(override: dict[str, Any], flag: FaultFlag) -> None:
    """A faulty chamber reading extends on PA and BT with xi_PA = alpha xi_BT (Eq. 4)."""
    ctrl = make_controller(cfg(faults={"fallback_alpha": 1.5}, transitions={"opening_ramp_ms": 0}))
    out = run(ctrl, [good_inputs(0, 100.0, 10e3, **override)])[-1].outputs
    assert out.state is S.FALLBACK
    assert out.fault_flags & flag
    assert out.current_at_ma == 0.0 and out.current_pb_ma == 0.0
    xi_bt = (out.current_bt_ma - 500.0) / 1100.0
    xi_pa = (out.current_pa_ma - 500.0) / 1100.0
    assert xi_pa == pytest.approx(1.5 * xi_bt)
    # Outlet sized for the fallback speed limit at dp_ref = p_S - p_T.
    q_n = 20e-3 / 60.0
    expected = 0.1 * A_R / q_n * math.sqrt(5e5 / (P_S - P_T))
    assert xi_bt == pytest.approx(expected)
    assert out.velocity_desired_m_s == pytest.approx(0.1)


def test_fallback_retracts_on_pb_and_at_with_beta() -> None:
    """Retracting in fallback meters AT and PB with xi_PB = beta xi_AT (Eq. 5)."""
    ctrl = make_controller(cfg(faults={"fallback_beta": 0.5}, transitions={"opening_ramp_ms": 0}))
    out = run(ctrl, [good_inputs(0, -100.0, status_a=SensorStatus.ERROR)])[-1].outputs
    assert out.state is S.FALLBACK
    assert out.current_pa_ma == 0.0 and out.current_bt_ma == 0.0
    xi_at = (out.current_at_ma - 500.0) / 1100.0
    assert (out.current_pb_ma - 500.0) / 1100.0 == pytest.approx(0.5 * xi_at)
    q_n = 20e-3 / 60.0
    assert xi_at == pytest.approx(0.1 * A_P / q_n * math.sqrt(5e5 / (P_S - P_T)))


def test_safe_policy_closes_everything_on_chamber_fault() -> None:
    """With policy 'safe' a chamber fault gives SAFE and 0 mA on every valve."""
    ctrl = make_controller(cfg(faults={"chamber_sensor_policy": "safe"}))
    out = run(ctrl, [good_inputs(0, 50.0, 10e3, status_b=SensorStatus.ERROR)])[-1].outputs
    assert out.state is S.SAFE and out.currents_ma() == CLOSED


def test_auto_exit_after_recovery_cycles_of_good_readings() -> None:
    """Auto exit: the fallback ends after exactly recovery_cycles good readings."""
    ctrl = make_controller(cfg(faults={"recovery_cycles": 5}))
    seq = [good_inputs(0, 50.0, 10e3, status_a=SensorStatus.ERROR)]
    seq += [good_inputs(k, 50.0, 10e3) for k in range(1, 8)]
    states = [r.outputs.state for r in run(ctrl, seq)]
    assert states[:5] == [S.FALLBACK] * 5
    assert states[5] is S.I_R


def latched_sequence() -> list[Inputs]:
    seq = [good_inputs(0, 50.0, 10e3, status_a=SensorStatus.ERROR)]
    seq += [good_inputs(k, 50.0, 10e3) for k in range(1, 10)]  # sensor good again
    return seq


def test_latched_exit_waits_for_neutral_and_enable_repress() -> None:
    """Latched: good readings alone do not clear; neutral + enable re-press does."""
    ctrl = make_controller(cfg(faults={"exit": "latched", "recovery_cycles": 2}))
    seq = latched_sequence()
    seq.append(good_inputs(10, 0.0, 10e3, enable=False))  # release
    # pressed while deflected: the release armed the restart interlock, nothing moves
    seq.append(good_inputs(11, 50.0, 10e3, enable=True))
    seq.append(good_inputs(12, 0.0, 10e3, enable=False))
    seq.append(good_inputs(13, 0.0, 10e3, enable=True))  # neutral re-press: clears
    seq.append(good_inputs(14, 50.0, 10e3))
    results = run(ctrl, seq)
    states = [r.outputs.state for r in results]
    assert states[:10] == [S.FALLBACK] * 10
    assert all(r.outputs.fault_flags & FaultFlag.LATCHED for r in results[:13])
    assert states[10] is S.O and states[11] is S.O
    assert results[11].outputs.currents_ma() == (0.0, 0.0, 0.0, 0.0)
    assert not results[13].outputs.fault_flags & FaultFlag.LATCHED
    assert states[14] is S.I_R


def test_latched_repress_while_sensor_still_faulty_does_not_clear() -> None:
    """A neutral re-press while the reading is still bad keeps the latch."""
    ctrl = make_controller(cfg(faults={"exit": "latched"}))
    bad = {"status_a": SensorStatus.ERROR}
    seq = [
        good_inputs(0, 50.0, **bad),
        good_inputs(1, 0.0, enable=False, **bad),
        good_inputs(2, 0.0, enable=True, **bad),
        good_inputs(3, 50.0),
    ]
    results = run(ctrl, seq)
    assert results[-1].outputs.state is S.FALLBACK
    assert results[-1].outputs.fault_flags & FaultFlag.LATCHED


@pytest.mark.parametrize("bits", [int(FaultFlag.RUNTIME_FAULT), 1 << 20])
def test_external_fault_forces_safe_while_set_with_auto_exit(bits: int) -> None:
    """External faults give SAFE (all closed) as long as they are set; auto exit after, once
    the joystick has been back in neutral."""
    ctrl = make_controller(cfg())
    seq = [
        good_inputs(0, 50.0, 10e3, external_faults=bits),
        good_inputs(1, 50.0, 10e3),
        good_inputs(2, 0.0, 10e3),
        good_inputs(3, 50.0, 10e3),
    ]
    results = run(ctrl, seq)
    assert results[0].outputs.state is S.SAFE and results[0].outputs.currents_ma() == CLOSED
    assert [r.outputs.state for r in results[1:]] == [S.O, S.O, S.I_R]


def test_external_fault_latched_until_neutral_repress() -> None:
    """With latched exit an external fault keeps SAFE after it clears, until re-press."""
    ctrl = make_controller(cfg(faults={"exit": "latched"}))
    seq = [
        good_inputs(0, 50.0, 10e3, external_faults=int(FaultFlag.RUNTIME_FAULT)),
        good_inputs(1, 50.0, 10e3),
        good_inputs(2, 0.0, 10e3, enable=False),
        good_inputs(3, 0.0, 10e3, enable=True),
        good_inputs(4, 50.0, 10e3),
    ]
    states = [r.outputs.state for r in run(ctrl, seq)]
    assert states == [S.SAFE, S.SAFE, S.SAFE, S.O, S.I_R]


def test_measured_supply_is_used_when_plausible() -> None:
    """With supply.source = measured the measured p_S sets the metering pressure drop."""
    ctrl = make_controller(cfg(supply={"source": "measured"}, transitions={"enabled": False}))
    fixed = make_controller(cfg(transitions={"enabled": False}))
    low = {"pressure_s_pa": 150e5}
    measured = run(ctrl, [good_inputs(0, 50.0, 10e3, **low)])[-1].outputs
    configured = run(fixed, [good_inputs(0, 50.0, 10e3, **low)])[-1].outputs
    assert measured.metering > configured.metering


@pytest.mark.parametrize(
    "override",
    [
        {"status_s": SensorStatus.ERROR},
        {"supply_age_s": 1.0},
        {"pressure_s_pa": math.nan},
        {"pressure_t_pa": 250e5},
    ],
    ids=["status", "stale", "nan", "tank-above-supply"],
)
def test_faulty_measured_supply_falls_back_to_configured_values(
    override: dict[str, Any],
) -> None:
    """A faulty measured supply raises SUPPLY_FAULT and the configured p_S / p_T are used."""
    ctrl = make_controller(cfg(supply={"source": "measured"}, transitions={"enabled": False}))
    fixed = make_controller(cfg(transitions={"enabled": False}))
    out = run(ctrl, [good_inputs(0, 50.0, 10e3, **override)])[-1].outputs
    ref = run(fixed, [good_inputs(0, 50.0, 10e3)])[-1].outputs
    assert out.fault_flags & FaultFlag.SUPPLY_FAULT
    assert out.metering == ref.metering and out.state is ref.state


def test_fault_cleared_event_when_a_fault_goes_away() -> None:
    """Each fault bit reports raised and cleared events."""
    ctrl = make_controller(cfg())
    results = run(ctrl, [good_inputs(0, joystick_age_s=1.0), good_inputs(1)])
    raised = [e.fields["fault"] for e in results[0].events if e.kind == "fault_raised"]
    cleared = [e.fields["fault"] for e in results[1].events if e.kind == "fault_cleared"]
    assert raised == ["joystick_stale"] and cleared == ["joystick_stale"]


@pytest.mark.parametrize("p_b_pa", [math.inf, P_S, math.nan])
def test_no_load_force_estimate_while_the_first_chamber_frame_is_awaited(p_b_pa: float) -> None:
    """At start-up, before any chamber frame (age inf), the drive waits in O with CHAMBER_STALE
    and reports no load force (NaN), whatever values the inputs carry."""
    ctrl = make_controller(cfg())
    inputs = good_inputs(0, 50.0, pressure_a_pa=P_T, pressure_b_pa=p_b_pa, chamber_age_s=math.inf)
    out = run(ctrl, [inputs])[-1].outputs
    assert out.state is S.O
    assert out.fault_flags & FaultFlag.CHAMBER_STALE
    assert math.isnan(out.load_force_n)
