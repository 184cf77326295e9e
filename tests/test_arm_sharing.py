"""Flow sharing and the load-sensing demand (arm/sharing.py, arm/ls_demand.py): pure functions."""

from __future__ import annotations

import math

import pytest
from hypothesis import given
from hypothesis import strategies as st

from cps_controller.arm.ls_demand import CONTROL_RESERVE, axis_need_pa, demand_pa
from cps_controller.arm.sharing import NO_PUMP_FLOW, flow_areas_m2, pump_flow_m3_s, share
from cps_controller.core.types import ControlState as S

AP, AR = 150e-4, 75e-4


@pytest.mark.parametrize(("state", "v", "expected"), [
    (S.I_F, 0.2, AP * 0.2), (S.I_R, 0.2, (AP - AR) * 0.2), (S.III, -0.2, AR * 0.2),
    (S.II, -0.2, 0.0), (S.IV, 0.2, 0.0), (S.O, 0.0, 0.0), (S.SAFE, 0.3, 0.0),
    (S.FALLBACK, 0.1, AP * 0.1), (S.FALLBACK, -0.1, AR * 0.1), (S.I_F, math.nan, 0.0),
])
def test_pump_flow_by_state(state: S, v: float, expected: float) -> None:
    """Table in arm/sharing.py: driving states draw from the pump, braking ones nothing."""
    assert pump_flow_m3_s(state, v, AP, AR) == pytest.approx(expected)


@given(st.sampled_from(list(S)), st.floats(-2.0, 2.0), st.floats(1e-4, 0.1),
       st.floats(0.1, 0.9))
def test_the_controllers_flow_table_is_pump_flow_exactly(state: S, v: float, piston: float,
                                                          rod_share: float) -> None:
    """ArmController looks the flow up in flow_areas_m2's table: bit for bit pump_flow_m3_s
    for every driving state (the others it skips by NO_PUMP_FLOW, and the table gives 0)."""
    rod = piston * rod_share
    extending, retracting = flow_areas_m2(piston, rod)
    looked_up = (extending if v > 0.0 else retracting)[state] * abs(v)
    assert looked_up == pump_flow_m3_s(state, v, piston, rod)
    if state in NO_PUMP_FLOW:
        assert extending[state] == retracting[state] == 0.0


def test_demands_that_fit_are_not_scaled_at_all() -> None:
    assert share([1e-3, 2e-3, 0.0], [1.0, 1.0, 1.0], 3.0e-3) == (1.0, 1.0, 1.0)


def test_proportional_sharing_keeps_the_ratio_and_fills_the_pump() -> None:
    scales = share([4e-3, 2e-3, 0.0], [1.0, 1.0, 1.0], 3e-3)
    assert scales[0] == scales[1] == pytest.approx(0.5)
    assert scales[2] == 1.0  # braking or resting: never scaled
    assert 4e-3 * scales[0] + 2e-3 * scales[1] == pytest.approx(3e-3)


def test_priority_sharing_gives_the_heavier_weight_more_and_stalls_none() -> None:
    scales = share([4e-3, 4e-3], [3.0, 1.0], 4e-3)
    assert 1.0 >= scales[0] > scales[1] > 0.0
    assert 4e-3 * (scales[0] + scales[1]) == pytest.approx(4e-3)


def test_priority_sharing_saturates_the_first_axis_and_fills_with_the_rest() -> None:
    # the weight-10 axis would get 10 lambda; it is capped at 1, the rest shares what is left
    scales = share([1e-3, 4e-3], [10.0, 1.0], 3e-3)
    assert scales[0] == 1.0
    assert 1e-3 + 4e-3 * scales[1] == pytest.approx(3e-3)


@given(st.lists(st.floats(0.0, 0.02), min_size=1, max_size=6),
       st.lists(st.floats(0.1, 10.0), min_size=6, max_size=6),
       st.floats(1e-4, 0.02))
def test_shared_flow_never_exceeds_the_pump(demands: list[float], weights: list[float],
                                            available: float) -> None:
    """Property: every scale in (0, 1], the shared flow within the pump's (to rounding), all
    of the pump handed out when it is short, and a demanding axis never stalls."""
    weights = weights[:len(demands)]
    scales = share(demands, weights, available)
    total = sum(d * s for d, s in zip(demands, scales, strict=True))
    assert all(0.0 < s <= 1.0 for s in scales)
    assert total <= available * (1 + 1e-9) + 1e-15
    if sum(demands) > available:
        assert total == pytest.approx(available, rel=1e-9)
    if len(set(weights)) == 1 or sum(demands) <= available:
        active = {s for d, s in zip(demands, scales, strict=True) if d > 0.0}
        assert len(active) <= 1 or max(active) - min(active) < 1e-12  # one factor for all


QN, PN = 400 / 6e4, 5e5


def test_ls_need_is_the_load_pressure_plus_the_larger_margin() -> None:
    small = axis_need_pa(S.I_F, 0.1, 150e5, 11e5, 0.1 * QN, 15e5, QN, PN, 350e5)
    assert small == pytest.approx(150e5 + 15e5)  # the configured margin is the larger
    big = axis_need_pa(S.I_F, 0.3, 150e5, 11e5, 2 * QN, 15e5, QN, PN, 350e5)
    assert big == pytest.approx(150e5 + CONTROL_RESERVE * PN * 4)  # the valve needs more
    assert axis_need_pa(S.III, -0.1, 40e5, 120e5, 0.1 * QN, 15e5, QN, PN, 350e5) == (
        pytest.approx(135e5))  # B is the chamber metered into


def test_braking_or_resting_axes_need_nothing_and_unknown_loads_ask_for_full() -> None:
    assert axis_need_pa(S.II, -0.1, 150e5, 11e5, 0.0, 15e5, QN, PN, 350e5) == 0.0
    assert axis_need_pa(S.O, 0.0, 150e5, 11e5, 0.0, 15e5, QN, PN, 350e5) == 0.0
    assert axis_need_pa(S.FALLBACK, 0.1, math.nan, 11e5, 1e-3, 15e5, QN, PN, 350e5) == 350e5


def test_ls_demand_is_the_largest_need_within_standby_and_the_maximum() -> None:
    assert demand_pa([0.0, 0.0], 25e5, 340e5) == (25e5, True)
    assert demand_pa([120e5, 180e5, 0.0], 25e5, 340e5) == (180e5, False)
    assert demand_pa([10e5], 25e5, 340e5) == (25e5, False)
    assert demand_pa([900e5], 25e5, 340e5) == (340e5, False)
