"""Dither: zero mean, deterministic phase, closed at 0 mA, fully open at I_max, in range."""

from __future__ import annotations

from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from cps_controller.core.dither import Dither, waveform_table
from cps_controller.core.params import DitherWaveform
from cps_controller.cycle.core_params import core_params
from test_core_support import good_inputs, make_config, make_controller

I_MAX = 1600.0


def make_dither(**dither: Any) -> Dither:
    """Table A1a's dither at 1.5 ms with the given ``[dither]`` keys, built as the core does."""
    p = core_params(make_config(dither=dither))
    return Dither(p.dither_waveform, p.dither_period_cycles, p.dither_amplitude_ma, I_MAX,
                  p.dither_enabled)


@pytest.mark.parametrize("waveform", list(DitherWaveform))
@pytest.mark.parametrize("period", [2, 3, 4, 5, 8, 13])
def test_waveform_has_zero_mean_and_unit_peak(waveform: DitherWaveform, period: int) -> None:
    """Every tabulated waveform has an exact zero mean over its period and peak 1."""
    table = waveform_table(waveform, period)
    assert len(table) == period
    assert sum(table) == pytest.approx(0.0, abs=1e-12)
    assert max(abs(v) for v in table) == pytest.approx(1.0)


@given(current=st.floats(0.0, I_MAX), cycle=st.integers(0, 10**9))
def test_dithered_current_stays_in_range(current: float, cycle: int) -> None:
    """A dithered current stays in [0, I_max]; 0 and I_max pass unchanged."""
    dither = make_dither(amplitude_ma=200.0)
    out = dither.apply(current, cycle)
    assert 0.0 <= out <= I_MAX
    if current in (0.0, I_MAX):
        assert out == current


@given(current=st.floats(1.0, I_MAX - 1.0))
def test_dither_mean_over_a_period_is_the_command(current: float) -> None:
    """Averaged over one period the dithered current equals the undithered one."""
    dither = make_dither(amplitude_ma=60.0, waveform="square")
    n = dither.period_cycles
    mean = sum(dither.apply(current, k) for k in range(n)) / n
    assert mean == pytest.approx(current, abs=1e-9)


def test_dither_phase_follows_the_cycle_index() -> None:
    """The same cycle index gives the same dither, one period later too."""
    dither = make_dither()
    n = dither.period_cycles
    assert [dither.apply(800.0, k) for k in range(n)] == [
        dither.apply(800.0, k + 7 * n) for k in range(n)
    ]
    assert len({dither.apply(800.0, k) for k in range(n)}) > 1


def test_controller_dithers_only_the_metering_valve() -> None:
    """In I_R the metering PA is dithered, PB stays at exactly I_max, AT and BT at 0 mA."""
    ctrl = make_controller(make_config(transitions={"enabled": False}))
    state = ctrl.initial_state()
    pa = set()
    for k in range(20):
        result = ctrl.step(state, good_inputs(k, 50.0, 10e3))
        state = result.state
        out = result.outputs
        assert (out.current_at_ma, out.current_pb_ma, out.current_bt_ma) == (0.0, I_MAX, 0.0)
        pa.add(out.current_pa_ma)
    assert len(pa) > 1
