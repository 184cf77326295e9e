"""Orifice law, ideal valve, measured map: forward, inverse, loading and validation."""

from __future__ import annotations

import math
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cps_controller.cycle.parts import characteristic_from_config
from cps_controller.errors import ValveMapError
from cps_controller.hydraulics.orifice import orifice_root, orifice_root_regularised
from cps_controller.hydraulics.valve_map import (
    IdealValve,
    MeasuredValveMap,
    ValveCharacteristicModel,
)
from cps_controller.hydraulics.valve_map_csv import load_valve_map
from test_core_support import MAP_PATH, make_config

P_N = 5e5
Q_N = 20e-3 / 60.0
IDEAL = IdealValve(Q_N, P_N, 500.0, 1600.0)
MAP = load_valve_map(MAP_PATH)
finite = st.floats(allow_nan=False, allow_infinity=False)


@given(st.floats(-1e8, 1e8))
def test_orifice_root_is_odd(dp: float) -> None:
    """r(-dp) = -r(dp) for the exact and the regularised root."""
    assert orifice_root(-dp, P_N) == -orifice_root(dp, P_N)
    assert orifice_root_regularised(-dp, P_N, 2e4) == pytest.approx(
        -orifice_root_regularised(dp, P_N, 2e4)
    )


def test_regularised_root_is_c1_at_gamma_and_finite_at_zero() -> None:
    """At |dp| = Gamma value and slope match the root; the slope at 0 is finite."""
    gamma = 2e4
    eps = 1e-3
    inside = orifice_root_regularised(gamma - eps, P_N, gamma)
    outside = orifice_root(gamma + eps, P_N)
    assert inside == pytest.approx(outside, rel=1e-6)
    slope_in = (
        orifice_root_regularised(gamma - eps, P_N, gamma)
        - orifice_root_regularised(gamma - 3 * eps, P_N, gamma)
    ) / (2 * eps)
    slope_out = (orifice_root(gamma + 3 * eps, P_N) - orifice_root(gamma + eps, P_N)) / (2 * eps)
    assert slope_in == pytest.approx(slope_out, rel=1e-3)
    slope_zero = orifice_root_regularised(1e-3, P_N, gamma) / 1e-3
    assert math.isfinite(slope_zero) and slope_zero > 0.0


def test_regularised_root_with_zero_gamma_is_the_exact_root() -> None:
    """Gamma = 0 gives Eq. 12 exactly."""
    assert orifice_root_regularised(3e4, P_N, 0.0) == orifice_root(3e4, P_N)


def test_ideal_valve_nominal_point() -> None:
    """Fully open at p_N the ideal valve passes Q_N; below I_open nothing."""
    assert IDEAL.flow_m3_s(1600.0, P_N) == pytest.approx(Q_N)
    assert IDEAL.flow_m3_s(500.0, 1e7) == 0.0
    assert IDEAL.flow_m3_s(1600.0, -P_N) == pytest.approx(-Q_N)


@pytest.mark.parametrize("valve", [IDEAL, MAP], ids=["ideal", "map"])
def test_inverse_edge_cases(valve: ValveCharacteristicModel) -> None:
    """No flow -> 0 mA; dp <= 0 or out of reach -> I_max; NaN never divides."""
    assert valve.current_ma(0.0, 1e6) == 0.0
    assert valve.current_ma(-1.0, 1e6) == 0.0
    assert valve.current_ma(math.nan, 1e6) == 0.0
    assert valve.current_ma(1e-4, 0.0) == valve.max_current_ma
    assert valve.current_ma(1e-4, -1e5) == valve.max_current_ma
    assert valve.current_ma(1e-4, math.nan) == valve.max_current_ma
    assert valve.current_ma(1.0, 1e6) == valve.max_current_ma
    assert valve.current_ma(math.inf, 1e6) == valve.max_current_ma


@pytest.mark.parametrize("valve", [IDEAL, MAP], ids=["ideal", "map"])
@settings(max_examples=300, deadline=None)
@given(fraction=st.floats(1e-4, 0.999), dp_bar=st.floats(0.05, 400.0))
def test_forward_of_inverse_is_identity_inside_the_map(
    valve: ValveCharacteristicModel, fraction: float, dp_bar: float
) -> None:
    """forward(inverse(q)) == q for every reachable flow q > 0 at dp > 0."""
    dp = dp_bar * 1e5
    q = fraction * valve.flow_m3_s(valve.max_current_ma, dp)
    current = valve.current_ma(q, dp)
    assert valve.opening_current_ma <= current <= valve.max_current_ma
    assert valve.flow_m3_s(current, dp) == pytest.approx(q, rel=1e-9, abs=1e-15)


@pytest.mark.parametrize("valve", [IDEAL, MAP], ids=["ideal", "map"])
@given(current=finite, dp=finite, flow=finite)
def test_results_stay_in_range_for_any_input(
    valve: ValveCharacteristicModel, current: float, dp: float, flow: float
) -> None:
    """opening in [0, 1]; inverse in {0} U [I_open, I_max] for any finite inputs."""
    assert 0.0 <= valve.opening(current) <= 1.0
    i = valve.current_ma(flow, dp)
    assert i == 0.0 or valve.opening_current_ma <= i <= valve.max_current_ma


@given(current=st.floats(0.0, 2000.0), dp=st.floats(1e3, 4e7))
def test_map_flow_is_monotone_in_current(current: float, dp: float) -> None:
    """More current never gives less flow at the same pressure drop."""
    assert MAP.flow_m3_s(current + 10.0, dp) >= MAP.flow_m3_s(current, dp)


def test_shipped_map_has_a_fine_control_range() -> None:
    """The shipped synthetic map says so and meters small flows over a wide current range."""
    assert "SYNTHETIC" in MAP.source
    assert MAP.opening_current_ma == 500.0 and MAP.max_current_ma == 1600.0
    assert MAP.flow_m3_s(1600.0, 5e5) == pytest.approx(Q_N, rel=1e-3)
    # 5 % of Q_N needs a quarter of the proportional range: the notch.
    assert MAP.current_ma(0.05 * Q_N, 5e5) == pytest.approx(500.0 + 0.25 * 1100.0, rel=1e-3)


def _write(tmp_path: Path, body: str) -> Path:
    path = tmp_path / "map.csv"
    path.write_text(body, encoding="utf-8")
    return path


GOOD = (
    "# source: test\ncurrent_mA,pressure_drop_bar,flow_l_min\n"
    "0,1,0\n500,1,0\n1000,1,2\n1600,1,5\n0,10,0\n500,10,0\n1000,10,6\n1600,10,15\n"
)


def test_loads_a_small_valid_map(tmp_path: Path) -> None:
    """A full, monotone grid loads with its opening current derived."""
    valve_map = load_valve_map(_write(tmp_path, GOOD))
    assert valve_map.opening_current_ma == 500.0
    assert valve_map.source == "test"


@pytest.mark.parametrize(
    ("body", "needle"),
    [
        (GOOD.replace("flow_l_min", "flow_m3_s"), "flow_m3_s"),
        (GOOD.replace("1000,10,6\n", ""), "incomplete grid"),
        (GOOD.replace("1000,10,6", "1000,10,20"), "line 10, column flow_l_min"),
        (GOOD.replace("1000,1,2", "1000,1,abc"), "line 5, column flow_l_min"),
        (
            GOOD.replace("# source: test", "# opening_current_mA: 500").replace(
                "500,10,0", "500,10,1"
            ),
            "line 8, column flow_l_min",
        ),
        (GOOD.replace("0,1,0\n", "0,1,0\n0,1,0\n"), "duplicate"),
        ("current_mA,pressure_drop_bar,flow_l_min\n0,1,0\n500,1,1\n", "pressure drop"),
        (GOOD.replace("# source: test", "# opening_current_mA: 1000"), "opening current"),
        (GOOD.replace("1600,10,15", "1600,-10,15"), "pressure_drop_bar"),
    ],
    ids=["unit", "grid", "monotone", "number", "opening", "dup", "points", "header", "neg"],
)
def test_bad_maps_fail_naming_file_and_place(tmp_path: Path, body: str, needle: str) -> None:
    """Every defect raises ValveMapError naming the file and what is wrong where."""
    path = _write(tmp_path, body)
    with pytest.raises(ValveMapError) as info:
        load_valve_map(path)
    assert str(path) in str(info.value)
    assert needle in str(info.value)


def test_missing_map_file_is_a_valve_map_error(tmp_path: Path) -> None:
    """A missing file raises ValveMapError naming it."""
    with pytest.raises(ValveMapError, match=r"nope\.csv"):
        load_valve_map(tmp_path / "nope.csv")


def test_characteristic_from_config_picks_ideal_or_map() -> None:
    """'ideal' builds an IdealValve, 'map' loads the configured file."""
    assert isinstance(characteristic_from_config(make_config()), IdealValve)
    cfg = make_config(valves={"characteristic": "map", "map_file": str(MAP_PATH)})
    assert isinstance(characteristic_from_config(cfg), MeasuredValveMap)


def test_map_with_other_max_current_than_config_is_rejected() -> None:
    """A map ending at another I_max than valves.max_current_ma is refused."""
    cfg = make_config(
        valves={"characteristic": "map", "map_file": str(MAP_PATH), "max_current_ma": 1500.0}
    )
    with pytest.raises(ValveMapError, match="max_current_ma"):
        characteristic_from_config(cfg)


def test_measured_map_constructor_rejects_non_monotone_rows() -> None:
    """Building a map from arrays checks monotonicity too, naming row and column."""
    with pytest.raises(ValveMapError, match="column 3"):
        MeasuredValveMap([0, 500, 1000, 1600], [1e5, 1e6], [[0, 0, 2e-5, 1e-5], [0, 0, 1, 2]])
