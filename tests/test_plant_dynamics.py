"""The plant as a pure derivative plus an integrator: derivative(), ros2_step() and their pieces."""

from __future__ import annotations

from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cps_controller.config import load_config
from cps_controller.hydraulics.orifice import (
    orifice_root_regularised,
    regularised_flow,
    regularised_flow_conductance,
)
from cps_controller.hydraulics.valve_map import IdealValve
from cps_controller.plant.dynamics import (
    PlantInputs,
    PlantState,
    chamber_capacitances,
    derivative,
    equilibrium_pressures_pa,
    flow_coefficients,
    valve_drops_pa,
    valve_flows,
)
from cps_controller.plant.integrator import ros2_step
from cps_controller.plant.model import Plant
from cps_controller.plant.params import PlantParams, plant_params
from cps_controller.plant.valves import ValveDynamics

PAPER = Path(__file__).resolve().parents[1] / "config" / "paper_simulation.toml"
PARAMS: PlantParams = plant_params(load_config(PAPER))
DT = 0.0015
LAW = PARAMS.orifice
CONSTANTS = (LAW.gamma_pa, LAW.inv_sqrt_nominal, LAW.band_scale_per_pa, LAW.inv_gamma_sq_per_pa2)
GAMMA = LAW.gamma_pa

drops = st.one_of(
    st.floats(-3 * GAMMA, 3 * GAMMA, allow_nan=False),
    st.floats(-4e7, 4e7, allow_nan=False),
)


@given(st.floats(1e-7, 1e-2), drops)
def test_flow_and_conductance_share_the_flow_bit_for_bit(k_m3_s: float, dp_pa: float) -> None:
    """The substep's two evaluators of the orifice law give the same flow, to the bit."""
    flow, conductance = regularised_flow_conductance(k_m3_s, dp_pa, *CONSTANTS)
    assert flow == regularised_flow(k_m3_s, dp_pa, *CONSTANTS)
    assert conductance > 0.0


def test_conductance_is_the_slope_of_the_flow() -> None:
    """The conductance returned with the flow is its derivative, inside and outside the band."""
    k = 3e-4
    for dp in (-3e5, -1.5e4, -10.0, 0.0, 7e3, 1.9e4, 2.1e4, 4e6):
        h = 1e-3
        numeric = (regularised_flow(k, dp + h, *CONSTANTS)
                   - regularised_flow(k, dp - h, *CONSTANTS)) / (2 * h)
        assert regularised_flow_conductance(k, dp, *CONSTANTS)[1] == pytest.approx(
            numeric, rel=1e-5
        )


@given(drops)
def test_the_two_spellings_of_the_root_agree_to_rounding(dp_pa: float) -> None:
    """The plant's root (1/sqrt(p_N) built once) and the maps' sqrt(|dp|/p_N) differ by rounding
    only, inside the band and out."""
    ours = regularised_flow(1.0, dp_pa, *CONSTANTS)
    theirs = orifice_root_regularised(dp_pa, PARAMS.nominal_dp_pa, GAMMA)
    assert ours == pytest.approx(theirs, rel=1e-14, abs=1e-300)


pressures = st.floats(1e5, 3.2e7)
states = st.builds(
    PlantState,
    # At a stop, or clear of both (a stop reached within the step is an event, not a rate).
    st.sampled_from([0.0, PARAMS.stroke_m]) | st.floats(1e-4, PARAMS.stroke_m - 1e-4),
    st.sampled_from([0.0]) | st.floats(-0.5, 0.5),
    pressures,
    pressures,
)
coefficients = st.sampled_from([0.0]) | st.floats(1e-6, 5e-4)
inputs = st.builds(
    PlantInputs, coefficients, coefficients, coefficients, coefficients,
    st.floats(-1e5, 1e5), st.floats(5e6, 3.2e7), st.floats(1e5, 5e5),
)


@settings(max_examples=300, deadline=None)
@given(states, inputs)
def test_the_integrator_integrates_the_derivative(state: PlantState, u: PlantInputs) -> None:
    """Over a step short against every time constant, ros2_step moves the state as the
    trapezoidal rule on derivative() does (both second order): the two state the same Eq. 6,
    end stops included."""
    if state.position_m in (0.0, PARAMS.stroke_m) and state.velocity_m_s != 0.0:
        state = state._replace(velocity_m_s=0.0)  # at a stop the piston rests (the integrator's)
    dt = 1e-9
    result = ros2_step(state, u, PARAMS, dt)
    end = PlantState(*result[:4])
    start_rates = derivative(0.0, state, u, PARAMS)
    end_rates = derivative(0.0, end, u, PARAMS)
    moved = [(b - a) / dt for a, b in zip(state, end, strict=True)]
    # Absolute floors: the rounding of the state's own digits over dt = 1 ns.
    floors = (1e-6, 1e-3, 1e2, 1e2)
    for k in range(4):
        trapezoid = 0.5 * (start_rates[k] + end_rates[k])
        assert moved[k] == pytest.approx(trapezoid, rel=1e-3, abs=floors[k]), k


def test_derivative_is_pure() -> None:
    """Same arguments, same rates; nothing of the arguments changes."""
    state = PlantState(0.3, 0.05, 80e5, 30e5)
    u = PlantInputs(2e-4, 0.0, 0.0, 3e-4, 12e3, 250e5, 2e5)
    first = derivative(0.0, state, u, PARAMS)
    assert derivative(1.0, state, u, PARAMS) == first  # time-invariant
    assert state == PlantState(0.3, 0.05, 80e5, 30e5)
    assert ros2_step(state, u, PARAMS, 0.0015) == ros2_step(state, u, PARAMS, 0.0015)


def test_closed_valves_at_equilibrium_rest() -> None:
    """At the equilibrium pressures of the load, at rest, with every valve shut: no motion."""
    load = 25e3
    pa, pb = equilibrium_pressures_pa(load, 2e5, PARAMS.piston_area_m2, PARAMS.rod_area_m2)
    state = PlantState(0.4, 0.0, pa, pb)
    u = PlantInputs(0.0, 0.0, 0.0, 0.0, load, 250e5, 2e5)
    x_rate, acceleration, pa_rate, pb_rate = derivative(0.0, state, u, PARAMS)
    assert (x_rate, pa_rate, pb_rate) == (0.0, 0.0, 0.0)
    assert acceleration == pytest.approx(0.0, abs=1e-9)
    assert valve_flows(pa, pb, u, LAW) == (0.0, 0.0, 0.0, 0.0)


def test_end_stop_holds_the_piston_pushed_into_it() -> None:
    """Retracted with the net force pushing in, the stop holds: no velocity, no acceleration;
    pushed out, the piston accelerates away."""
    into = PlantInputs(0.0, 0.0, 0.0, 0.0, 50e3, 250e5, 2e5)
    state = PlantState(0.0, 0.0, 10e5, 10e5)
    assert derivative(0.0, state, into, PARAMS)[:2] == (0.0, 0.0)
    away = into._replace(load_force_n=-50e3)
    assert derivative(0.0, state, away, PARAMS)[1] > 0.0


def test_capacitance_is_largest_where_the_chamber_is_smallest() -> None:
    """E/V of chamber A falls as the piston extends, that of B rises; clamped to the stroke."""
    a0, b0 = chamber_capacitances(0.0, PARAMS)
    a1, b1 = chamber_capacitances(PARAMS.stroke_m, PARAMS)
    assert a0 > a1 and b1 > b0
    assert chamber_capacitances(-0.1, PARAMS) == (a0, b0)
    assert chamber_capacitances(PARAMS.stroke_m + 0.1, PARAMS) == (a1, b1)


def test_the_plant_wrapper_steps_the_pure_functions() -> None:
    """Plant.step is flow_coefficients then ros2_step on Plant.state, bit for bit: the wrapper
    only carries state from one step to the next."""
    cfg = load_config(PAPER)
    v = cfg.valves
    ch = IdealValve(
        v.nominal_flow_m3_s, v.nominal_pressure_drop_pa, v.opening_current_ma, v.max_current_ma
    )
    plant = Plant(PARAMS, ch, position_m=0.2)
    for k in range(200):
        command = (900.0, 0.0, 0.0, 1600.0) if k < 120 else (0.0, 1600.0, 800.0, 0.0)
        before = plant.state
        ps, pt = plant.pressure_s_pa, plant.pressure_t_pa
        drops = valve_drops_pa(before.pressure_a_pa, before.pressure_b_pa, ps, pt)
        mirror = ValveDynamics(PARAMS.valve_hysteresis_ma, PARAMS.valve_time_constant_s,
                               PARAMS.max_current_ma, ch.opening_current_ma, PARAMS.valve_lag)
        mirror.played_ma = list(plant.valves.played_ma)
        mirror.effective_ma = list(plant.valves.effective_ma)
        mirror.stroke = list(plant.valves.stroke)
        k_m3_s = flow_coefficients(ch, mirror.advance(DT, command), drops, PARAMS.nominal_dp_pa,
                                   PARAMS.coefficient_dp_floor_pa)
        expected = ros2_step(before, (*k_m3_s, 15e3, ps, pt), PARAMS, DT,
                             plant._cavitating_a, plant._cavitating_b)
        plant.step(DT, command, 15e3)
        assert plant.flow_coefficients_m3_s == k_m3_s
        assert tuple(plant.state) == expected[:4]
        assert plant.mean_flows_m3_s == expected[8]
        assert plant.contact_force_n == expected[9]
