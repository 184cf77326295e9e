"""Physics of the plant model (Eq. 6, four-valve law, stops, cavitation) through the Plant."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from cps_controller.config import load_config
from cps_controller.errors import ConfigError
from cps_controller.hydraulics.valve_map import IdealValve
from cps_controller.plant.dynamics import flow_coefficients
from cps_controller.plant.model import Plant
from cps_controller.plant.params import plant_params
from plant_trace import run_currents

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "config" / "paper_simulation.toml"
DT = 0.0015


def make(position_m: float = 0.3, **kw: float) -> Plant:
    cfg = load_config(PAPER)
    v = cfg.valves
    ch = IdealValve(
        v.nominal_flow_m3_s, v.nominal_pressure_drop_pa, v.opening_current_ma, v.max_current_ma
    )
    return Plant(plant_params(cfg), ch, position_m=position_m, **kw)


def test_flow_coefficient_reproduces_the_ideal_valve_flow() -> None:
    """Mean flow through an open valve equals the characteristic's forward flow at that dp."""
    plant = make()
    p = plant.params
    dp = plant.pressure_s_pa - plant.pressure_a_pa
    drops = (dp, plant.pressure_a_pa - plant.pressure_t_pa, 1e5, 1e5)
    k = flow_coefficients(plant.characteristic, (1000.0, 0.0, 0.0, 0.0), drops, p.nominal_dp_pa,
                          p.coefficient_dp_floor_pa)
    expected = plant.characteristic.flow_m3_s(1000.0, dp)
    assert k[0] * math.sqrt(dp / p.nominal_dp_pa) == pytest.approx(expected, rel=1e-12)
    assert k[1:] == (0.0, 0.0, 0.0)


def test_closed_valves_hold_a_load_without_drift() -> None:
    """With all valves closed a 20 kN load only compresses the oil: the piston settles and stays."""
    plant = make()
    trace = run_currents(plant, DT, 2000, lambda t: (0.0, 0.0, 0.0, 0.0), lambda t: 20e3)
    late = [s.position_m for s in trace.samples[-400:]]
    assert max(late) - min(late) < 1e-6
    assert abs(trace.samples[-1].velocity_m_s) < 1e-4
    # Force balance in the held state: p_A*A_P - p_B*A_R = F.
    s = trace.samples[-1]
    p = plant.params
    held = s.pressure_a_pa * p.piston_area_m2 - s.pressure_b_pa * p.rod_area_m2
    assert held == pytest.approx(20e3, rel=1e-3)


def test_end_stop_is_inelastic_and_carries_the_force() -> None:
    """Driven into x = 0 the piston stops there, velocity 0, the stop bearing the net force."""
    plant = make(position_m=0.02)
    retract = (0.0, 1600.0, 1600.0, 0.0)  # A to tank, supply to B
    trace = run_currents(plant, DT, 800, lambda t: retract)
    s = trace.samples[-1]
    assert s.position_m == 0.0
    assert s.velocity_m_s == 0.0
    assert min(x.position_m for x in trace.samples) >= 0.0
    assert s.contact_force_n > 0.0  # the stop pushes outwards against the rod-side pressure


def test_pulling_load_on_closed_inlet_cavitates_and_is_counted() -> None:
    """A tensile load pulling out with only B metered out drives p_A to the clamp, never below."""
    plant = make(position_m=0.1)
    trace = run_currents(plant, DT, 600, lambda t: (0.0, 0.0, 0.0, 1600.0), lambda t: -30e3)
    pressures = [s.pressure_a_pa for s in trace.samples]
    assert min(pressures) >= plant.params.cavitation_pa
    assert min(pressures) == plant.params.cavitation_pa
    assert trace.samples[-1].cavitation_events >= 1
    assert trace.samples[-1].cavitation_cycles >= 1


def test_initial_position_outside_the_stroke_is_a_config_error() -> None:
    """A plant started beyond its stroke fails at construction and names the stroke."""
    with pytest.raises(ConfigError, match=r"outside the stroke 0\.\.800 mm"):
        make(position_m=0.9)


def test_plant_params_need_a_plant_section() -> None:
    """A parameter set without [plant] cannot build a plant: ConfigError naming the section."""
    cfg = load_config(PAPER)
    with pytest.raises(ConfigError, match=r"needs a \[plant\] section"):
        plant_params(cfg.model_copy(update={"plant": None}))
