"""CoreParams: built once from the configuration, SI units, durations in whole cycles."""

from __future__ import annotations

from enum import StrEnum

import pytest

from cps_controller import config
from cps_controller.core import params as core
from cps_controller.cycle.core_params import core_params
from test_core_support import make_config


def test_table_a1a_counts_at_one_and_a_half_milliseconds() -> None:
    """At T = 1.5 ms: dwell 100 ms -> 67 cycles (at least), cross-over 9 ms -> 6 (at most),
    ramp 30 ms -> 20, frozen 400 ms -> 267, settling 3 t_V = 300 ms -> 200, valve-line
    persistence 30 ms -> 20, first chamber frame 500 ms -> 334, dither 83.3 Hz -> 8."""
    p = core_params(make_config(faults={"frozen_reading_ms": 400.0}))
    assert p.period.s == 1.5e-3
    assert (p.dwell_cycles, p.crossover_cycles, p.ramp_cycles) == (67, 6, 20)
    assert (p.frozen_cycles, p.plausibility_settle_cycles, p.valve_persist_cycles) == (267, 200, 20)
    assert p.chamber_await_cycles == 334
    assert p.dither_period_cycles == 8


def test_a_ramp_on_a_half_cycle_rounds_to_even_in_milliseconds() -> None:
    """21.75 ms / 1.5 ms is exactly 14.5 cycles: 14 (ties to even). The same ratio taken in
    seconds is a little above 14.5 and would give 15; the counts keep the millisecond ratio."""
    p = core_params(make_config(transitions={"opening_ramp_ms": 21.75}))
    assert p.ramp_cycles == 14


def test_persistence_and_frozen_counts_are_at_least_one_cycle() -> None:
    """A zero valve-check persistence still needs one cycle of excess; so does a frozen reading
    shorter than a cycle."""
    p = core_params(make_config(faults={"valve_check_persist_ms": 0.0, "frozen_reading_ms": 1.0}))
    assert p.valve_persist_cycles == 1
    assert p.frozen_cycles == 1


def test_units_are_converted_once_to_si() -> None:
    """bar -> Pa, mm -> m, mm/s -> m/s, % -> fraction, kN -> N, cm^2 -> m^2, ms -> s."""
    p = core_params(make_config(faults={"pressure_min_bar": 0.5, "pressure_max_bar": 400.0,
                                        "motion_end_margin_mm": 5.0}))
    assert (p.pressure_min_pa, p.pressure_max_pa) == (0.5e5, 400e5)
    assert (p.supply_pressure_pa, p.tank_pressure_pa) == (200e5, 20e5)
    assert (p.piston_area_m2, p.rod_area_m2, p.stroke_m) == pytest.approx((31e-4, 15e-4, 0.8))
    assert (p.position_min_m, p.position_max_m) == pytest.approx((5e-3, 0.8 - 5e-3))
    assert p.max_velocity_m_s == pytest.approx(0.2)
    assert p.error_rel == pytest.approx(0.3)
    assert p.hysteresis_n == 1000.0
    assert p.joystick_timeout_s == pytest.approx(0.05)
    assert p.valve_response_time_s == pytest.approx(0.1)


@pytest.mark.parametrize(("ours", "theirs"), [
    (core.SupplySource, config.SupplySource),
    (core.SensorFaultPolicy, config.SensorFaultPolicy),
    (core.FaultExit, config.FaultExit),
    (core.DitherWaveform, config.DitherWaveform),
], ids=lambda e: e.__name__)  # fmt: skip
def test_the_cores_enums_have_every_value_of_the_configurations(
    ours: type[StrEnum], theirs: type[StrEnum]
) -> None:
    """Each choice the file offers has the core's counterpart of the same value, and no more."""
    assert {e.value for e in ours} == {e.value for e in theirs}


def test_the_choices_carry_over() -> None:
    """Non-default choices in the file arrive in the core's own enums."""
    p = core_params(make_config(supply={"source": "measured"},
                                faults={"chamber_sensor_policy": "safe", "exit": "latched"},
                                dither={"waveform": "sine"}))
    assert p.supply_source is core.SupplySource.MEASURED
    assert p.chamber_sensor_policy is core.SensorFaultPolicy.SAFE
    assert p.fault_exit is core.FaultExit.LATCHED
    assert p.dither_waveform is core.DitherWaveform.SINE


def test_params_are_frozen() -> None:
    """CoreParams cannot be changed after it is built (FrozenInstanceError is an
    AttributeError; the compiled build raises the latter)."""
    p = core_params(make_config())
    with pytest.raises(AttributeError):
        p.recovery_cycles = 1  # type: ignore[misc]
