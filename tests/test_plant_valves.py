"""Valve dynamics: play (hysteresis), first-order lag, and dither removing the hysteresis."""

from __future__ import annotations

import math

from hypothesis import given
from hypothesis import strategies as st

from cps_controller.hydraulics.valve_map import IdealValve
from cps_controller.plant.valves import ValveDynamics, play

DT = 0.0015


@given(st.lists(st.floats(0, 3000), min_size=1, max_size=50), st.floats(0, 200))
def test_play_output_stays_within_half_width_of_input(inputs: list[float], width: float) -> None:
    """After each input the play output is within +-width/2 of it."""
    out = 0.0
    for u in inputs:
        out = play(out, u, 0.5 * width)
        assert abs(out - u) <= 0.5 * width + 1e-9


def test_lag_reaches_63_percent_after_one_time_constant() -> None:
    """A step command reaches 1 - 1/e of its value after t_V (exact discretisation)."""
    dyn = ValveDynamics(hysteresis_ma=0.0, response_time_s=0.1)
    steps = round(0.1 / DT)
    for _ in range(steps):
        dyn.advance(DT, (1000.0, 0.0, 0.0, 0.0))
    expected = 1000.0 * (1.0 - math.exp(-steps * DT / 0.1))
    assert abs(dyn.effective_ma[0] - expected) < 1e-9


def _flow_error_rms(dither_ma: float) -> float:
    """RMS flow error of a slowly ramped valve vs the hysteresis-free characteristic."""
    valve = IdealValve(20.0 / 60000.0, 5e5, 500.0, 1600.0)
    with_hyst = ValveDynamics(hysteresis_ma=80.0, response_time_s=0.03)
    without = ValveDynamics(hysteresis_ma=0.0, response_time_s=0.03)
    dp = 20e5
    period_cycles = 8  # the default 83 Hz triangle at 1.5 ms
    sq = 0.0
    n = 4000
    for k in range(n):
        t = k * DT
        # Slow triangle 700..1200 mA, 3 s period: low-speed tracking with reversals.
        phase = (t % 3.0) / 3.0
        base = 700.0 + 500.0 * (2 * phase if phase < 0.5 else 2 - 2 * phase)
        p = (k % period_cycles) / period_cycles
        tri = 4 * p - 1 if p < 0.5 else 3 - 4 * p  # zero-mean triangle in [-1, 1]
        command = base + dither_ma * tri
        a = with_hyst.advance(DT, (command, 0.0, 0.0, 0.0))[0]
        b = without.advance(DT, (base, 0.0, 0.0, 0.0))[0]
        if k > 400:
            sq += (valve.flow_m3_s(a, dp) - valve.flow_m3_s(b, dp)) ** 2
    return math.sqrt(sq / (n - 401))


def test_dither_removes_the_hysteresis_effect_at_low_speed() -> None:
    """With a zero-mean triangle dither larger than the half width, the flow error of a slowly
    varying current shrinks to less than a third of the undithered error."""
    undithered = _flow_error_rms(0.0)
    dithered = _flow_error_rms(60.0)
    assert undithered > 0.0
    assert dithered < undithered / 3.0


def test_end_stops_override_the_hysteresis() -> None:
    """A command at I_max opens the valve fully and 0 mA closes it, whatever the play's state."""
    from cps_controller.plant.valves import ValveDynamics

    valves = ValveDynamics(hysteresis_ma=80.0, response_time_s=0.0, max_current_ma=1600.0)
    valves.advance(0.0015, (1600.0, 1000.0, 0.0, 0.0))
    assert valves.effective_ma[0] == 1600.0
    assert valves.effective_ma[1] == 960.0  # inside the range the play still lags by half width
    valves.advance(0.0015, (0.0, 0.0, 0.0, 0.0))
    assert valves.effective_ma == [0.0, 0.0, 0.0, 0.0]
