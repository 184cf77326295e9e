"""Valve dynamics: play (hysteresis), first-order lag, and dither removing the hysteresis."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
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


def test_current_lag_reaches_63_percent_after_one_time_constant() -> None:
    """With the lag on the current, a step reaches 1 - 1/e of its value after tau (exact
    discretisation)."""
    dyn = ValveDynamics(hysteresis_ma=0.0, time_constant_s=0.1)
    steps = round(0.1 / DT)
    for _ in range(steps):
        dyn.advance(DT, (1000.0, 0.0, 0.0, 0.0))
    expected = 1000.0 * (1.0 - math.exp(-steps * DT / 0.1))
    assert abs(dyn.effective_ma[0] - expected) < 1e-9


def _flow_error_rms(dither_ma: float, lag_on: str) -> float:
    """RMS flow error of a slowly ramped valve vs the hysteresis-free characteristic."""
    valve = IdealValve(20.0 / 60000.0, 5e5, 500.0, 1600.0)
    with_hyst = ValveDynamics(80.0, 0.03, 1600.0, 500.0, lag_on)
    without = ValveDynamics(0.0, 0.03, 1600.0, 500.0, lag_on)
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


@pytest.mark.parametrize("lag_on", ["opening", "current"])
def test_dither_removes_the_hysteresis_effect_at_low_speed(lag_on: str) -> None:
    """With a zero-mean triangle dither larger than the half width, the flow error of a slowly
    varying current shrinks to less than a third of the undithered error (either lag)."""
    undithered = _flow_error_rms(0.0, lag_on)
    dithered = _flow_error_rms(60.0, lag_on)
    assert undithered > 0.0
    assert dithered < undithered / 3.0


def test_end_stops_override_the_hysteresis() -> None:
    """A command at I_max opens the valve fully and 0 mA closes it, whatever the play's state."""
    from cps_controller.plant.valves import ValveDynamics

    valves = ValveDynamics(hysteresis_ma=80.0, time_constant_s=0.0, max_current_ma=1600.0)
    valves.advance(0.0015, (1600.0, 1000.0, 0.0, 0.0))
    assert valves.effective_ma[0] == 1600.0
    assert valves.effective_ma[1] == 960.0  # inside the range the play still lags by half width
    valves.advance(0.0015, (0.0, 0.0, 0.0, 0.0))
    assert valves.effective_ma == [0.0, 0.0, 0.0, 0.0]


# -- the lag on the opening (plant.valve_lag = "opening", the default reading of t_V) --------

I_OPEN, I_MAX = 500.0, 1600.0
SPAN = I_MAX - I_OPEN


def opening_valves(tau_s: float, hysteresis_ma: float = 0.0) -> ValveDynamics:
    return ValveDynamics(hysteresis_ma, tau_s, I_MAX, I_OPEN, "opening")


def test_the_plant_reads_t_v_as_the_time_to_95_percent_of_the_opening() -> None:
    """Table A1a's t_V = 100 ms: the default plant lags the opening with tau = t_V / 3, so a
    step to fully open reaches 1 - e^-3 = 95.0 % of the opening after t_V, not before."""
    from pathlib import Path

    from cps_controller.config import load_config
    from cps_controller.plant.model import Plant
    from cps_controller.plant.params import plant_params

    cfg = load_config(Path(__file__).resolve().parents[1] / "config" / "paper_simulation.toml")
    v = cfg.valves
    ch = IdealValve(v.nominal_flow_m3_s, v.nominal_pressure_drop_pa, v.opening_current_ma,
                    v.max_current_ma)
    valves = Plant(plant_params(cfg), ch).valves
    assert valves.lag_on_opening
    assert valves.time_constant_s == pytest.approx(v.response_time_s / 3.0, rel=1e-12)
    dt = v.response_time_s / 100.0
    for _ in range(90):
        valves.advance(dt, (I_MAX, 0.0, 0.0, 0.0))
    assert valves.stroke[0] < 0.95  # 0.9 t_V
    for _ in range(10):
        valves.advance(dt, (I_MAX, 0.0, 0.0, 0.0))
    assert valves.stroke[0] == pytest.approx(1.0 - math.exp(-3.0), abs=1e-12)
    assert ch.opening(valves.effective_ma[0]) == pytest.approx(valves.stroke[0], abs=1e-12)


def test_a_closing_poppet_seats_in_finite_time_and_stays_seated() -> None:
    """From fully open, 0 mA seats the poppet after tau ln((1 + s0) / s0), s0 = I_open / span
    (the spring preload drives it onto the seat), not along an endless exponential tail."""
    tau = 0.1 / 3.0
    valves = opening_valves(tau)
    valves.reset((I_MAX, 0.0, 0.0, 0.0))
    s0 = I_OPEN / SPAN
    t_seat = tau * math.log((1.0 + s0) / s0)
    dt = 1e-4
    steps_before = math.floor(t_seat / dt)
    for _ in range(steps_before):
        valves.advance(dt, (0.0, 0.0, 0.0, 0.0))
    assert valves.stroke[0] > 0.0
    valves.advance(dt, (0.0, 0.0, 0.0, 0.0))
    assert valves.stroke[0] == 0.0 and valves.effective_ma[0] == 0.0
    for _ in range(1000):
        assert valves.advance(dt, (0.0, 0.0, 0.0, 0.0))[0] == 0.0
    assert valves.stroke[0] == 0.0


def _numeric_mean_stroke(start: float, goal: float, tau: float, dt: float) -> float:
    n = 4_000
    total = 0.0
    for i in range(n):
        t = (i + 0.5) * dt / n
        total += max(goal + (start - goal) * math.exp(-t / tau), 0.0)
    return total / n


@settings(max_examples=60, deadline=None)
@given(st.floats(0.0, 1.0), st.floats(0.0, I_MAX), st.sampled_from([1e-3, 1.5e-3, 1e-2]))
def test_the_step_mean_opening_is_exact_also_when_the_poppet_seats(
        start: float, command_ma: float, dt: float) -> None:
    """The equivalent current returned for a step is the current law of the exact mean stroke
    over the step, the seat included (checked against a fine quadrature)."""
    tau = 0.1 / 3.0
    valves = opening_valves(tau)
    valves.stroke = [start, 0.0, 0.0, 0.0]
    valves.played_ma = [command_ma, 0.0, 0.0, 0.0]
    mean_ma = valves.advance(dt, (command_ma, 0.0, 0.0, 0.0))[0]
    goal = (command_ma - I_OPEN) / SPAN if command_ma > 0.0 else -I_OPEN / SPAN
    expected = _numeric_mean_stroke(start, goal, tau, dt)
    mean_stroke = (mean_ma - I_OPEN) / SPAN if mean_ma > 0.0 else 0.0
    assert mean_stroke == pytest.approx(expected, abs=1e-7)
    assert 0.0 <= valves.stroke[0] <= 1.0


def test_the_old_reading_waits_for_the_current_to_pass_the_opening_current() -> None:
    """With the lag on the current (the old reading, tau = t_V) a valve commanded from 0 to
    665 mA stays shut for tau ln(665 / 165) = 139 ms; with the lag on the opening it opens in
    the first cycle. This dead time is what let the rod reverse at II -> III (docs)."""
    dt = 0.0015
    old = ValveDynamics(0.0, 0.1, I_MAX, I_OPEN, "current")
    new = opening_valves(0.1 / 3.0)
    command = (665.0, 0.0, 0.0, 0.0)
    assert new.advance(dt, command)[0] > I_OPEN
    shut_s = 0.0
    while old.advance(dt, command)[0] <= I_OPEN:
        shut_s += dt
    assert shut_s == pytest.approx(0.1 * math.log(665.0 / 165.0), abs=dt)


def test_above_the_opening_current_the_two_lags_are_the_same_signal() -> None:
    """The current law is linear above I_open, so from an open valve at the same tau the lag
    on the opening and on the current give the same equivalent current (a map's non-linearity
    in the stroke acts after either)."""
    old = ValveDynamics(80.0, 0.03, I_MAX, I_OPEN, "current")
    new = ValveDynamics(80.0, 0.03, I_MAX, I_OPEN, "opening")
    old.reset((900.0, 700.0, 1200.0, 600.0))
    new.reset((900.0, 700.0, 1200.0, 600.0))
    for k in range(200):
        command = (900.0 + 300.0 * math.sin(k / 9.0), 700.0, 1200.0 - k, 600.0 + k)
        a = old.advance(0.0015, command)
        b = new.advance(0.0015, command)
        assert a == pytest.approx(b, abs=1e-9)


def test_bad_valve_lag_parameters_are_rejected() -> None:
    """lag_on must be 'opening' or 'current'; the opening lag needs I_open < I_max < inf."""
    with pytest.raises(ValueError, match="lag_on"):
        ValveDynamics(0.0, 0.01, I_MAX, I_OPEN, "stroke")
    with pytest.raises(ValueError, match="opening_current_ma"):
        ValveDynamics(0.0, 0.01, math.inf, I_OPEN, "opening")
    with pytest.raises(ValueError, match=">= 0"):
        ValveDynamics(0.0, -0.01, I_MAX, I_OPEN, "opening")
