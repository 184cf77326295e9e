"""Physics of the plant model (Eq. 6, four-valve law, stops, cavitation)."""

from __future__ import annotations

import ast
import math
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from cps_controller.config import load_config
from cps_controller.hydraulics.orifice import orifice_root_regularised
from cps_controller.hydraulics.valve_map import IdealValve
from cps_controller.plant.driver import run_currents
from cps_controller.plant.model import Plant, regularised_root

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "config" / "paper_simulation.toml"
DT = 0.0015


def make(position_m: float = 0.3, **kw: float) -> Plant:
    cfg = load_config(PAPER)
    v = cfg.valves
    ch = IdealValve(
        v.nominal_flow_m3_s, v.nominal_pressure_drop_pa, v.opening_current_ma, v.max_current_ma
    )
    return Plant(cfg, ch, position_m=position_m, **kw)


@given(st.floats(-5e6, 5e6, allow_nan=False))
def test_inlined_root_equals_the_shared_regularised_root(dp_pa: float) -> None:
    """The plant's root (and so its hot loop) is hydraulics.orifice_root_regularised."""
    value, slope = regularised_root(dp_pa, 5e5, 2e4)
    assert value == pytest.approx(orifice_root_regularised(dp_pa, 5e5, 2e4), rel=1e-12, abs=1e-15)
    assert slope > 0.0


def test_regularised_root_slope_is_the_derivative() -> None:
    """The slope returned with the root is its derivative, inside and outside the band."""
    for dp in (-3e5, -1.5e4, -10.0, 0.0, 7e3, 1.9e4, 2.1e4, 4e6):
        h = 1e-3
        up = regularised_root(dp + h, 5e5, 2e4)[0]
        down = regularised_root(dp - h, 5e5, 2e4)[0]
        numeric = (up - down) / (2 * h)
        assert regularised_root(dp, 5e5, 2e4)[1] == pytest.approx(numeric, rel=1e-5)


def test_flow_coefficient_reproduces_the_ideal_valve_flow() -> None:
    """Mean flow through an open valve equals the characteristic's forward flow at that dp."""
    plant = make()
    plant.valves.reset((1000.0, 0.0, 0.0, 0.0))
    k = plant._flow_coefficients((1000.0, 0.0, 0.0, 0.0))
    dp = plant.pressure_s_pa - plant.pressure_a_pa
    expected = plant.characteristic.flow_m3_s(1000.0, dp)
    assert k[0] * math.sqrt(dp / plant.nominal_dp_pa) == pytest.approx(expected, rel=1e-12)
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
    held = s.pressure_a_pa * plant.piston_area_m2 - s.pressure_b_pa * plant.rod_area_m2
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
    assert min(pressures) >= plant.cavitation_pa
    assert min(pressures) == plant.cavitation_pa
    assert trace.samples[-1].cavitation_events >= 1
    assert trace.samples[-1].cavitation_cycles >= 1


def test_plant_package_never_imports_the_core() -> None:
    """No module of cps_controller.plant imports cps_controller.core."""
    for path in (ROOT / "src" / "cps_controller" / "plant").glob("*.py"):
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            names: list[str] = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module]
            for name in names:
                assert not name.startswith("cps_controller.core"), f"{path.name} imports {name}"
