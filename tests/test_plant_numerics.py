"""The plant's integrator against a tight scipy Radau reference on a Fig. 4-like sequence.

Stated tolerances (6 ROS2 substeps per 1.5 ms cycle, the default): position 0.02 mm,
velocity 10 mm/s peak / 1.5 mm/s rms (the peak sits in the lightly damped ~120 Hz ringing
right after start-up), chamber pressures 1.5 bar peak / 0.2 bar rms.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from cps_controller.config import load_config
from cps_controller.hydraulics.orifice import orifice_root_regularised
from cps_controller.hydraulics.valve_map import IdealValve
from cps_controller.plant.loads import Breakpoint, RampProfile
from cps_controller.plant.model import Plant
from cps_controller.plant.params import plant_params
from cps_controller.plant.valves import Currents
from plant_trace import run_currents

PAPER = Path(__file__).resolve().parents[1] / "config" / "paper_simulation.toml"
DT = 0.0015

# Open-loop Fig. 4 phases: rest, I_R, I_F under load, standstill, II, III, rest.
SEQUENCE: list[tuple[float, Currents]] = [
    (0.0, (0.0, 0.0, 0.0, 0.0)),
    (0.3, (750.0, 0.0, 1600.0, 0.0)),
    (1.2, (750.0, 0.0, 0.0, 1600.0)),
    (2.0, (0.0, 0.0, 0.0, 0.0)),
    (2.3, (0.0, 700.0, 0.0, 1600.0)),
    (3.2, (0.0, 1600.0, 750.0, 0.0)),
    (3.8, (0.0, 0.0, 0.0, 0.0)),
]


def currents_at(t: float) -> Currents:
    command = SEQUENCE[0][1]
    for start, value in SEQUENCE:
        if t >= start - 1e-12:
            command = value
    return command


READINGS = {
    "opening": [],  # the default: tau = t_V / 3 on the opening
    "current": ["plant.valve_lag=current", "plant.valve_response_time_constants=1"],  # old
}


@pytest.mark.parametrize("reading", sorted(READINGS))
def test_plant_matches_radau_reference_on_fig4_sequence(reading: str) -> None:
    """Under the same currents (hysteresis output, lag of the openings or of the currents, seat)
    and load, the plant's x, v, p_A, p_B stay within the stated tolerances of
    solve_ivp(Radau, rtol=1e-8), for either reading of t_V."""
    cfg = load_config(PAPER, READINGS[reading])
    v = cfg.valves
    ch = IdealValve(
        v.nominal_flow_m3_s, v.nominal_pressure_drop_pa, v.opening_current_ma, v.max_current_ma
    )
    plant = Plant(plant_params(cfg), ch, position_m=0.1, pressure_a_pa=20e5, pressure_b_pa=20e5)
    load = RampProfile([Breakpoint(1.0, 40e3, 0.4), Breakpoint(2.9, 0.0, 0.4)])
    steps = round(4.2 / DT)
    trace = run_currents(plant, DT, steps, currents_at, load)
    assert plant.cavitation_events == 0  # the reference models neither clamps nor stops
    assert min(s.position_m for s in trace.samples) > 0.0

    # Independent formulation of Eq. 6 with the valve openings as states, in scaled units
    # (mm, mm/s, bar, opening 0..1) so one absolute tolerance fits every component.
    cyl, pl = cfg.cylinder, cfg.plant
    assert pl is not None
    ap, ar, stroke = cyl.piston_area_m2, cyl.rod_area_m2, cyl.stroke_m
    e, m, d = pl.bulk_modulus_pa, pl.mass_kg, pl.viscous_damping_ns_m
    ps, pt = cfg.supply.supply_pressure_pa, cfg.supply.tank_pressure_pa
    pn, q_n = v.nominal_pressure_drop_pa, v.nominal_flow_m3_s
    # "opening": the poppet's opening lags with tau = t_V / 3 towards the static stroke of the
    # played current (negative below I_open: pressed onto the seat), the states are openings.
    # "current": the current lags with tau = t_V, the states are currents (mA / span).
    assert pl.valve_lag == reading
    on_opening = reading == "opening"
    tau = v.response_time_s / pl.valve_response_time_constants
    i_open, span = ch.opening_current_ma, ch.max_current_ma - ch.opening_current_ma
    gamma = pl.orifice_regularisation_bar * 1e5

    def r(dp: float) -> float:
        return orifice_root_regularised(dp, pn, gamma)

    def rhs(t: float, y: np.ndarray, played: Currents) -> list[float]:
        x, vel, pa, pb = y[0] * 1e-3, y[1] * 1e-3, y[2] * 1e5, y[3] * 1e5
        if on_opening:
            xi = [min(max(float(stroke), 0.0), 1.0) for stroke in y[4:8]]
        else:
            xi = [ch.opening(float(i) * span) for i in y[4:8]]
        qa = q_n * (xi[0] * r(ps - pa) - xi[1] * r(pa - pt))
        qb = q_n * (xi[2] * r(ps - pb) - xi[3] * r(pb - pt))
        acc = (pa * ap - pb * ar - d * vel - load(t)) / m
        dpa = e / (cyl.dead_volume_a_m3 + ap * x) * (qa - ap * vel)
        dpb = e / (cyl.dead_volume_b_m3 + ar * (stroke - x)) * (qb + ar * vel)
        if on_opening:
            goals = [min((played[k] - i_open) / span, 1.0) for k in range(4)]
            lag = [0.0 if y[4 + k] <= 0.0 and goals[k] <= 0.0 else (goals[k] - y[4 + k]) / tau
                   for k in range(4)]
        else:
            lag = [(played[k] / span - y[4 + k]) / tau for k in range(4)]
        return [vel * 1e3, acc * 1e3, dpa * 1e-5, dpb * 1e-5, *lag]

    # Integrate piecewise between changes of the play output (the piecewise-constant input).
    played = trace.played_ma
    bounds = [0] + [k for k in range(1, steps) if played[k] != played[k - 1]] + [steps]
    y0 = np.array([100.0, 0.0, 20.0, 20.0, 0.0, 0.0, 0.0, 0.0])
    ends = np.arange(1, steps + 1) * DT
    ref = []
    for a, b in itertools.pairwise(bounds):
        sol = solve_ivp(
            rhs, (a * DT, b * DT), y0, method="Radau", rtol=1e-8, atol=1e-8,
            t_eval=ends[a:b], args=(played[a],),
        )
        assert sol.success, sol.message
        ref.append(sol.y.T)
        y0 = sol.y[:, -1]
    reference = np.concatenate(ref)
    ours = np.array(
        [
            (s.position_m * 1e3, s.velocity_m_s * 1e3, s.pressure_a_pa * 1e-5,
             s.pressure_b_pa * 1e-5)
            for s in trace.samples
        ]
    )
    err = np.abs(ours - reference[:, :4])
    rms = np.sqrt((err**2).mean(axis=0))
    assert err[:, 0].max() < 0.02, "position (mm)"
    assert err[:, 1].max() < 10.0 and rms[1] < 1.5, "velocity (mm/s)"
    assert err[:, 2].max() < 1.5 and rms[2] < 0.2, "p_A (bar)"
    assert err[:, 3].max() < 1.5 and rms[3] < 0.2, "p_B (bar)"
    # The run exercised the regime it claims: moving both ways, loaded, near-zero drops.
    assert reference[:, 1].max() > 50.0 and reference[:, 1].min() < -150.0
    assert reference[:, 2].max() > 150.0


@pytest.mark.parametrize("substeps", [3, 12])
def test_plant_converges_with_second_order_in_the_substep(substeps: int) -> None:
    """Halving the substep cuts the difference to a finer plant run about fourfold."""
    cfg_fine = load_config(PAPER, ["plant.integration_substeps=48"])
    cfg = load_config(PAPER, [f"plant.integration_substeps={substeps}"])
    cfg_half = load_config(PAPER, [f"plant.integration_substeps={2 * substeps}"])
    v = cfg.valves
    ch = IdealValve(
        v.nominal_flow_m3_s, v.nominal_pressure_drop_pa, v.opening_current_ma, v.max_current_ma
    )
    steps = round(1.0 / DT)
    runs = []
    for c in (cfg_fine, cfg, cfg_half):
        trace = run_currents(Plant(plant_params(c), ch, position_m=0.1), DT, steps, currents_at)
        runs.append(np.array([s.pressure_a_pa for s in trace.samples]))
    coarse_err = np.abs(runs[1] - runs[0]).max()
    half_err = np.abs(runs[2] - runs[0]).max()
    assert 2.5 < coarse_err / half_err < 6.0
