"""Energy accounting of CPS, APV and REG, per phase and in total."""

from __future__ import annotations

import pytest

from cps_controller.plant.energy import EnergyAccumulator

AP, AR, PS = 31e-4, 15e-4, 200e5


def test_extending_under_compressive_load_apv_draws_piston_flow() -> None:
    """Extending against a compressive load: APV and REG both draw p_S*A_P*v."""
    acc = EnergyAccumulator(AP, AR)
    acc.add(1.0, "I_F", PS, 0.2 * AP, 0.0, 0.2, 40e3)
    assert acc.totals.apv_j == pytest.approx(PS * AP * 0.2)
    assert acc.totals.reg_j == pytest.approx(acc.totals.apv_j)
    assert acc.totals.cps_j == pytest.approx(PS * AP * 0.2)


def test_regenerative_spool_draws_only_rod_volume_under_tensile_load() -> None:
    """Extending under a pulling load (F < 0), REG draws p_S*(A_P - A_R)*v; CPS braking none."""
    acc = EnergyAccumulator(AP, AR)
    acc.add(0.5, "IV", PS, 0.0, 0.0, 0.1, -10e3)
    assert acc.totals.reg_j == pytest.approx(PS * (AP - AR) * 0.1 * 0.5)
    assert acc.totals.apv_j == pytest.approx(PS * AP * 0.1 * 0.5)
    assert acc.totals.cps_j == 0.0


def test_retracting_draws_annulus_flow_and_return_to_supply_is_not_credited() -> None:
    """Retracting, APV draws p_S*A_R*|v|; a net flow back into the supply counts as zero."""
    acc = EnergyAccumulator(AP, AR)
    acc.add(1.0, "III", PS, -1e-4, 0.5e-4, -0.1, 0.0)
    assert acc.totals.apv_j == pytest.approx(PS * AR * 0.1)
    assert acc.totals.cps_j == 0.0


def test_phases_are_maximal_spans_of_one_label() -> None:
    """Consecutive steps with the same label form one phase; totals are the sum of phases."""
    acc = EnergyAccumulator(AP, AR)
    for label in ("O", "O", "I_R", "I_R", "I_R", "O"):
        acc.add(0.1, label, PS, 1e-4, 0.0, 0.05, 0.0)
    assert [p.phase for p in acc.phases] == ["O", "I_R", "O"]
    assert acc.phases[1].start_s == pytest.approx(0.2)
    assert acc.phases[1].end_s == pytest.approx(0.5)
    assert sum(p.cps_j for p in acc.phases) == pytest.approx(acc.totals.cps_j)
    assert sum(p.apv_j for p in acc.phases) == pytest.approx(acc.totals.apv_j)


def test_regenerative_spool_does_not_regenerate_under_a_small_compressive_load() -> None:
    """Fig. 10 regenerates only at pulling loads: with 0 < F < F_0, REG draws what APV draws."""
    acc = EnergyAccumulator(AP, AR)
    acc.add(1.0, "IV", PS, 0.0, 0.0, 0.2, 3e3)
    assert acc.totals.reg_j == pytest.approx(acc.totals.apv_j)
