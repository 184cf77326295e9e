"""Properties of the step over arbitrary inputs: ranges, chamber exclusivity, determinism."""

from __future__ import annotations

import math

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cps_controller.config import CpsConfig
from cps_controller.core.controller import Controller
from cps_controller.core.types import ControlState, FaultFlag, Inputs
from test_core_support import CHECKS_ON, MAP_PATH, make_config, make_controller, run

any_float = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-1e3, 1e3),
    st.floats(0.0, 5e7),  # pressures, Pa: 0..500 bar
    st.sampled_from([0.0, -0.0, 2e6, 2e7, 1e-300, -1e9]),
)
pressure = st.one_of(st.floats(0.0, 4e7), any_float)
age = st.one_of(st.floats(0.0, 0.02), any_float)
deflection = st.one_of(st.floats(-100.0, 100.0), any_float, st.sampled_from([0.0, 50.0, -50.0]))


@st.composite
def input_sequences(draw: st.DrawFn) -> list[Inputs]:
    n = draw(st.integers(1, 60))
    items = []
    for cycle in range(n):
        items.append(
            Inputs(
                cycle=cycle,
                time_s=cycle * 1.5e-3,
                deflection_percent=draw(deflection),
                enable=draw(st.booleans()),
                joystick_age_s=draw(age),
                joystick_e2e_error=draw(st.booleans()),
                pressure_a_pa=draw(pressure),
                pressure_b_pa=draw(pressure),
                status_a=draw(st.integers(-1, 3)),
                status_b=draw(st.integers(-1, 3)),
                chamber_age_s=draw(age),
                chamber_e2e_error=draw(st.booleans()),
                pressure_s_pa=draw(pressure),
                pressure_t_pa=draw(pressure),
                status_s=draw(st.integers(0, 2)),
                status_t=draw(st.integers(0, 2)),
                supply_age_s=draw(age),
                supply_e2e_error=draw(st.booleans()),
                external_faults=draw(st.sampled_from([0, 0, 0, 0, 1 << 13, 1 << 14, -1, 1 << 40])),
            )
        )
    return items


CONFIGS: list[CpsConfig] = [
    make_config(),
    make_config(faults=CHECKS_ON),
    make_config(supply={"source": "measured"}, faults={"exit": "latched", **CHECKS_ON}),
    make_config(faults={"chamber_sensor_policy": "safe"}, transitions={"enabled": False}),
    make_config(valves={"characteristic": "map", "map_file": str(MAP_PATH)}),
]
CONTROLLERS: list[Controller] = [make_controller(cfg) for cfg in CONFIGS]


def check_invariants(ctrl: Controller, inputs: list[Inputs]) -> None:
    i_max = ctrl.characteristic.max_current_ma
    both_open_run = [0, 0]
    for result in run(ctrl, inputs):
        out = result.outputs
        currents = out.currents_ma()
        for current in currents:
            assert math.isfinite(current) and 0.0 <= current <= i_max
        assert 0.0 <= out.metering <= 1.0
        # NaN load force means "no estimate": only while the chamber readings are unusable.
        no_estimate = FaultFlag.SENSOR_A | FaultFlag.SENSOR_B | FaultFlag.CHAMBER_STALE
        assert math.isfinite(out.load_force_n) or (
            math.isnan(out.load_force_n) and out.fault_flags & no_estimate
        )
        assert math.isfinite(out.velocity_desired_m_s)
        assert isinstance(out.state, ControlState)
        for chamber, (a, b) in enumerate(((0, 1), (2, 3))):
            both = currents[a] > 0.0 and currents[b] > 0.0
            both_open_run[chamber] = both_open_run[chamber] + 1 if both else 0
            assert both_open_run[chamber] <= ctrl.crossover_cycles
            if both:
                assert out.fault_flags & FaultFlag.CROSSOVER
        if out.state in (ControlState.SAFE, ControlState.O):
            assert currents == (0.0, 0.0, 0.0, 0.0)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seq=input_sequences(), which=st.integers(0, len(CONTROLLERS) - 1))
def test_currents_stay_in_range_and_chambers_are_exclusive(seq: list[Inputs], which: int) -> None:
    """For any inputs every current is in [0, I_max] and a chamber's two valves are open
    together only within the bounded cross-over window; O and SAFE close everything."""
    check_invariants(CONTROLLERS[which], seq)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seq=input_sequences(), which=st.integers(0, len(CONTROLLERS) - 1))
def test_same_inputs_give_the_same_outputs(seq: list[Inputs], which: int) -> None:
    """Two runs over the same input sequence produce identical outputs and events."""
    cfg = CONFIGS[which]
    first = run(make_controller(cfg), seq)
    second = run(CONTROLLERS[which], seq)
    # repr: exact for floats and NaN-equal (== on tuples only equates a NaN with itself, which
    # compiled code, boxing a new float each time, does not keep)
    assert [repr(r.outputs) for r in first] == [repr(r.outputs) for r in second]
    assert [repr(r.events) for r in first] == [repr(r.events) for r in second]
    assert [repr(r.state) for r in first] == [repr(r.state) for r in second]


@settings(max_examples=60, deadline=None)
@given(
    deflections=st.lists(st.floats(-100.0, 100.0), min_size=5, max_size=200),
    forces=st.lists(st.floats(-20e3, 60e3), min_size=5, max_size=200),
)
def test_crossover_bound_holds_for_plausible_sequences(
    deflections: list[float], forces: list[float]
) -> None:
    """With valid sensors and any operator / load sequence the cross-over bound holds."""
    from test_core_support import good_inputs

    seq = [good_inputs(k, d, f) for k, (d, f) in enumerate(zip(deflections, forces, strict=False))]
    check_invariants(CONTROLLERS[0], seq)
