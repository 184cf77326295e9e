"""The arm controller (arm/controller.py) on the shipped 20 t arm: one core per axis, stops
across axes, flow sharing through ``Inputs.velocity_scale``, the LS demand."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import pytest

from cps_controller.arm.controller import ARM_STOP, ArmController, ArmParams, AxisParams
from cps_controller.config.arm import load_arm
from cps_controller.core.flags import JOYSTICK_STALE, RUNTIME_FAULT
from cps_controller.core.types import ControlState as S
from cps_controller.core.types import Inputs, SensorStatus
from cps_controller.cycle.arm_parts import ArmParts, build_arm_parts

ARM = Path(__file__).resolve().parents[1] / "config" / "arm" / "excavator_20t.toml"
P_S, P_T = 300e5, 11e5
#: Chamber pressures per axis at rest: compressive loads, B at tank.
P_A = (150e5, 80e5, 40e5)


@pytest.fixture(scope="module")
def parts() -> ArmParts:
    return build_arm_parts(load_arm(ARM))


def inputs(k: int, deflections: Sequence[float], **changes: object) -> list[Inputs]:
    """Fresh, valid frames for every axis (the supply measured at P_S); the chamber readings
    wander by a few mbar, as a real transducer's do (a bit-identical one is frozen)."""
    out = []
    wander = (k % 7) * 300.0
    for i, d in enumerate(deflections):
        out.append(Inputs(
            cycle=k, time_s=k * 1.5e-3, deflection_percent=d, enable=True,
            joystick_age_s=0.001, pressure_a_pa=P_A[i] + wander, pressure_b_pa=P_T + wander,
            status_a=SensorStatus.OK, status_b=SensorStatus.OK, chamber_age_s=0.0005,
            pressure_s_pa=P_S, pressure_t_pa=P_T, status_s=SensorStatus.OK,
            status_t=SensorStatus.OK, supply_age_s=0.002)._replace(**changes))
    return out


def drive(arm: ArmController, levers: Sequence[Sequence[float]], start: int = 0,
          states: tuple | None = None, per_axis: dict[int, dict[str, object]] | None = None,
          neutral: int = 400):
    """Step ``arm`` through ``levers`` (one row of deflections per cycle) after ``neutral``
    neutral cycles (400 release the restart interlock); returns every step's result."""
    states = arm.initial_states() if states is None else states
    results = []
    rows = [[0.0] * len(levers[0])] * neutral + [list(r) for r in levers]
    for k, row in enumerate(rows, start=start):
        ins = inputs(k, row)
        for i, change in (per_axis or {}).items():
            if k - start >= neutral:
                ins[i] = ins[i]._replace(**change)
        result = arm.step(states, ins)
        states = result.states
        results.append(result)
    return results


def test_axes_that_fit_the_pump_are_not_scaled(parts: ArmParts) -> None:
    last = drive(parts.controller, [[20.0, 0.0, 0.0]] * 300)[-1]
    assert last.outputs[0].state in (S.I_F, S.I_R)
    assert last.scales == (1.0, 1.0, 1.0)
    assert not last.standby and last.demand_pa > P_A[0]


def test_saturating_axes_are_scaled_alike_and_keep_their_command_ratio(parts: ArmParts) -> None:
    last = drive(parts.controller, [[100.0, 100.0, 0.0]] * 300)[-1]
    boom, stick = last.outputs[0], last.outputs[1]
    assert last.scales[0] == last.scales[1] < 1.0
    flows = [f * s for f, s in zip(last.flows_m3_s, last.scales, strict=True)]
    assert sum(flows) == pytest.approx(parts.loaded.arm.pump.available_flow_m3_s)
    v_max = [a.cfg.joystick.max_velocity_m_s for a in parts.loaded.axes]
    ratio = (boom.velocity_desired_m_s / stick.velocity_desired_m_s) / (v_max[0] / v_max[1])
    assert ratio == pytest.approx(1.0, rel=1e-9)


def test_a_braking_axis_takes_no_flow_and_is_not_scaled(parts: ArmParts) -> None:
    # boom lowering its compressive load: II; stick and bucket saturate the pump meanwhile
    last = drive(parts.controller, [[-100.0, 100.0, 100.0]] * 300)[-1]
    assert last.outputs[0].state is S.II
    assert last.flows_m3_s[0] == 0.0 and last.scales[0] == 1.0
    assert last.scales[1] < 1.0


def test_one_axis_with_a_stale_joystick_stops_every_axis(parts: ArmParts) -> None:
    results = drive(parts.controller, [[30.0, 30.0, 30.0]] * 300)
    moving = results[-1]
    assert all(o.state is not S.O for o in moving.outputs)
    after = drive(parts.controller, [[30.0, 30.0, 30.0]] * 5, start=700, states=moving.states,
                  per_axis={1: {"joystick_age_s": 1.0}}, neutral=0)[-1]
    assert all(o.state is S.O for o in after.outputs)
    assert all(o.fault_flags & JOYSTICK_STALE for o in after.outputs)
    # the joystick back, still deflected: the restart interlock holds every axis in O
    again = drive(parts.controller, [[30.0, 30.0, 30.0]] * 300, start=1200,
                  states=after.states, neutral=0)[-1]
    assert all(o.state is S.O for o in again.outputs)
    released = drive(parts.controller, [[30.0, 30.0, 30.0]] * 300, start=1500,
                     states=again.states)[-1]  # neutral first: then they move again
    assert all(o.state is not S.O for o in released.outputs)


def test_a_sensor_fault_stops_its_own_axis_and_leaves_the_others_moving(
        parts: ArmParts) -> None:
    last = drive(parts.controller, [[30.0, 30.0, 30.0]] * 300,
                 per_axis={0: {"status_a": SensorStatus.ERROR}})[-1]
    assert last.outputs[0].state in (S.FALLBACK, S.SAFE)
    assert last.outputs[1].state not in (S.O, S.SAFE, S.FALLBACK)
    assert last.outputs[2].state not in (S.O, S.SAFE, S.FALLBACK)


def test_axis_fault_stops_all_when_configured(parts: ArmParts) -> None:
    base = parts.controller
    arm = ArmController(base.controllers, base.axes,
                        ArmParams(base.params.available_flow_m3_s, base.params.standby_pa,
                                  base.params.max_demand_pa, axis_fault_stops_all=True))
    last = drive(arm, [[30.0, 30.0, 30.0]] * 300,
                 per_axis={0: {"status_a": SensorStatus.ERROR}})[-1]
    assert last.outputs[0].state in (S.FALLBACK, S.SAFE)
    assert last.outputs[1].state is S.SAFE and last.outputs[2].state is S.SAFE
    assert last.outputs[1].fault_flags & RUNTIME_FAULT


def test_the_arm_stop_bit_is_not_a_fault_flag() -> None:
    from cps_controller.core.flags import ALL

    assert not ARM_STOP & ALL


def test_one_axis_steps_exactly_as_its_core_alone(parts: ArmParts) -> None:
    """An arm of one axis whose pump keeps up is the one-cylinder core, bit for bit."""
    core = parts.axes[0].controller
    axis = parts.controller.axes[0]
    arm = ArmController([core], [axis], ArmParams(1.0, 25e5, 340e5))
    state = core.initial_state()
    states = arm.initial_states()
    for k in range(900):
        d = 0.0 if k < 400 else 60.0 * min(1.0, (k - 400) / 100)
        one = core.step(state, inputs(k, [d])[0])
        many = arm.step(states, inputs(k, [d]))
        # repr: float-exact and NaN-equal (the state holds NaN before the first reading; two
        # NaN objects are unequal, and the compiled build boxes each float anew)
        assert repr(many.outputs[0]) == repr(one.outputs)
        assert repr(many.states[0]) == repr(one.state)
        state, states = one.state, many.states


def test_arm_params_reject_a_mismatch() -> None:
    with pytest.raises(ValueError, match="one controller per axis"):
        ArmController([], [AxisParams("a", 1.0, 0.5, 1.0, 1.0, 1.0)], ArmParams(1.0, 1.0, 2.0))


def test_the_ls_demand_is_the_reference_functions_bit_for_bit(parts: ArmParts) -> None:
    """ArmController.step finds each driving axis's flow and LS need inline (its tables); the
    demand it sends is exactly demand_pa over axis_need_pa at pump_flow_m3_s, whatever the
    axes do: extending, retracting, braking, one axis without a chamber reading (FALLBACK's
    unknown load), the pump saturated."""
    from cps_controller.arm.ls_demand import axis_need_pa, demand_pa
    from cps_controller.arm.sharing import pump_flow_m3_s

    arm, params = parts.controller, parts.controller.params
    levers = ([[60.0, -40.0, 0.0]] * 150 + [[-50.0, 80.0, 90.0]] * 150
              + [[100.0, 100.0, -100.0]] * 150 + [[30.0, 0.0, -20.0]] * 150)
    no_reading = {2: {"pressure_b_pa": float("nan"), "status_b": SensorStatus.ERROR}}
    checked = driving = saturated = 0
    for per_axis in (None, no_reading):
        states = arm.initial_states()
        rows = [[0.0, 0.0, 0.0]] * 400 + levers
        for k, row in enumerate(rows):
            ins = inputs(k, row)
            for i, change in (per_axis or {}).items():
                if k >= 400:
                    ins[i] = ins[i]._replace(**change)
            result = arm.step(states, ins)
            needs = []
            for i, (out, a) in enumerate(zip(result.outputs, arm.axes, strict=True)):
                # the flow asked before sharing: the outputs' own where the axis was not
                # scaled (a scaled axis's outputs meter its share)
                flow = result.flows_m3_s[i]
                if result.scales[i] == 1.0:
                    assert flow == pump_flow_m3_s(out.state, out.velocity_desired_m_s,
                                                  a.piston_area_m2, a.rod_area_m2)
                else:
                    saturated += 1
                if flow > 0.0:
                    driving += 1
                    scaled = ins[i]._replace(velocity_scale=result.scales[i])
                    needs.append(axis_need_pa(
                        out.state, out.velocity_desired_m_s, scaled.pressure_a_pa,
                        scaled.pressure_b_pa, flow * result.scales[i], a.margin_pa,
                        a.nominal_flow_m3_s, a.nominal_drop_pa, params.max_demand_pa))
            assert (result.demand_pa, result.standby) == demand_pa(
                needs, params.standby_pa, params.max_demand_pa)
            checked += 1
            states = result.states
    assert driving > 1000  # the levers drive: the check above is not on standby alone
    assert saturated > 100  # and the full levers saturate the pump
    assert checked == 2 * (400 + len(levers))
