"""The simulated cylinder drive as a pure model: Eq. 6 of Kogler et al. 2023 with the four-valve
flow law, a plain function of (t, state, inputs, params) with no hidden state.

State y = (x, v, p_A, p_B): piston position x (m, 0 = retracted .. stroke l), velocity v (m/s),
chamber pressures (Pa, absolute). Inputs u (:class:`PlantInputs`): the four valves' flow
coefficients K = xi * Q_N (m^3/s, >= 0, 0 = shut), the load force F (N, compressive positive,
gravity included) and the supply and tank pressures (Pa), all held over a step. Parameters:
:class:`~cps_controller.plant.params.PlantParams`.

  q_PA = K_PA r(p_S - p_A),  q_AT = K_AT r(p_A - p_T)
  q_PB = K_PB r(p_S - p_B),  q_BT = K_BT r(p_B - p_T)
  x' = v;  m v' = p_A A_P - p_B A_R - d_v v - F
  p_A' = E / (V0_A + A_P x) * (q_PA - q_AT - A_P v)
  p_B' = E / (V0_B + A_R (l - x)) * (q_PB - q_BT + A_R v)

with r the regularised orifice root (:mod:`cps_controller.hydraulics.orifice`). At an end stop
with the net force pushing into it the stop holds the piston: v = 0 and v' = 0. The plant never
looks at the controller's state: it sees four currents only, turned into K by the valves'
static characteristic (:func:`flow_coefficients`).

:func:`derivative` is the model; :mod:`.integrator` integrates it (and states its right-hand side
inline, for speed: see there). The other functions are its pieces, shared with the integrator.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

from cps_controller.hydraulics.orifice import RegularisedOrifice, orifice_root, regularised_flow
from cps_controller.plant.params import PlantParams
from cps_controller.plant.valves import Currents

if TYPE_CHECKING:  # the plant only calls the characteristic; no import cost at run time
    from cps_controller.hydraulics.valve_map import ValveCharacteristicModel

#: Four floats in valve order (PA, AT, PB, BT): flow coefficients or flows, m^3/s.
Flows = tuple[float, float, float, float]


class PlantState(NamedTuple):
    """The continuous state y: position (m, 0..stroke), velocity (m/s), pressures (Pa, abs.)."""

    position_m: float
    velocity_m_s: float
    pressure_a_pa: float
    pressure_b_pa: float


class PlantInputs(NamedTuple):
    """The inputs u, held over a step: flow coefficients (m^3/s, >= 0, valve order PA AT PB BT),
    the load force (N, compressive positive), supply and tank pressures (Pa, absolute)."""

    k_pa_m3_s: float
    k_at_m3_s: float
    k_pb_m3_s: float
    k_bt_m3_s: float
    load_force_n: float
    supply_pa: float
    tank_pa: float


def equilibrium_pressures_pa(
    load_force_n: float, tank_pressure_pa: float, piston_area_m2: float, rod_area_m2: float
) -> tuple[float, float]:
    """Chamber pressures (Pa) that hold ``load_force_n`` at rest, the lower one at tank.

    p_A*A_P - p_B*A_R = F: for F >= F_0 = p_T*(A_P - A_R) chamber B is at p_T and A carries the
    load; below F_0 chamber A is at p_T and B carries the rest (the lifted tank pressure pushes
    the rod out, so an unloaded cylinder holds with B above tank).
    """
    f0 = tank_pressure_pa * (piston_area_m2 - rod_area_m2)
    if load_force_n >= f0:
        return (load_force_n + tank_pressure_pa * rod_area_m2) / piston_area_m2, tank_pressure_pa
    return tank_pressure_pa, (tank_pressure_pa * piston_area_m2 - load_force_n) / rod_area_m2


def flow_coefficients(
    characteristic: ValveCharacteristicModel,
    currents_ma: Currents,
    drops_pa: Flows,
    nominal_dp_pa: float,
    dp_floor_pa: float,
) -> Flows:
    """K = xi * Q_N per valve (m^3/s) at effective currents (mA) and pressure drops (Pa).

    Asks the static characteristic for its flow at the drop (at least ``dp_floor_pa``, away from
    the regularised band) and divides the root out: exact for the ideal valve; for a measured
    map it freezes the map's departure from the square-root law over a step. A valve at or
    below its opening current is shut (0, the map is not asked).
    """
    opening_ma = characteristic.opening_current_ma
    flow = characteristic.flow_m3_s
    out = [0.0, 0.0, 0.0, 0.0]
    for k in range(4):
        current = currents_ma[k]
        if current <= opening_ma:
            continue
        dp_eval = max(abs(drops_pa[k]), dp_floor_pa)
        out[k] = flow(current, dp_eval) / orifice_root(dp_eval, nominal_dp_pa)
    return (out[0], out[1], out[2], out[3])


def valve_drops_pa(pa: float, pb: float, supply_pa: float, tank_pa: float) -> Flows:
    """Pressure drops (Pa) across the four valves in their flow direction: S-A, A-T, S-B, B-T."""
    return (supply_pa - pa, pa - tank_pa, supply_pa - pb, pb - tank_pa)


def valve_flows(pa: float, pb: float, inputs: PlantInputs, orifice: RegularisedOrifice) -> Flows:
    """The four valve flows (m^3/s, valve order, positive in the valve's direction) at the chamber
    pressures ``pa``, ``pb`` (Pa)."""
    gam, isp = orifice.gamma_pa, orifice.inv_sqrt_nominal
    band, ig2 = orifice.band_scale_per_pa, orifice.inv_gamma_sq_per_pa2
    drops = valve_drops_pa(pa, pb, inputs.supply_pa, inputs.tank_pa)
    out = [0.0, 0.0, 0.0, 0.0]
    for k in range(4):
        coefficient = inputs[k]
        if coefficient != 0.0:  # a shut valve passes nothing: skip the root
            out[k] = regularised_flow(coefficient, drops[k], gam, isp, band, ig2)
    return (out[0], out[1], out[2], out[3])


def chamber_capacitances(position_m: float, params: PlantParams) -> tuple[float, float]:
    """E / V of chamber A and B (Pa/m^3) at ``position_m`` (clamped to the stroke): the pressure
    rise per volume of oil pushed in."""
    stroke = params.stroke_m
    xc = 0.0 if position_m < 0.0 else (stroke if position_m > stroke else position_m)
    e = params.bulk_modulus_pa
    return (
        e / (params.dead_volume_a_m3 + params.piston_area_m2 * xc),
        e / (params.dead_volume_b_m3 + params.rod_area_m2 * (stroke - xc)),
    )


def end_stop_holds(position_m: float, velocity_m_s: float, net_force_n: float,
                   stroke_m: float) -> bool:
    """True when an end stop holds the piston: at 0 (or the stroke) moving or pushed into it.

    ``net_force_n`` is p_A A_P - p_B A_R - F (N, positive extends). The stops are inelastic.
    """
    return (position_m <= 0.0 and velocity_m_s <= 0.0 and net_force_n <= 0.0) or (
        position_m >= stroke_m and velocity_m_s >= 0.0 and net_force_n >= 0.0
    )


def derivative(
    t_s: float, state: PlantState, inputs: PlantInputs, params: PlantParams
) -> tuple[float, float, float, float]:
    """dy/dt = (x', v', p_A', p_B') in m/s, m/s^2, Pa/s (Eq. 6, module docstring).

    ``t_s`` is not used (the model is time-invariant; the inputs carry what changes) and kept for
    the (t, state, inputs, params) form. Pure: no state, no I/O, nothing raised for finite input.
    """
    x, v, pa, pb = state
    ap, ar = params.piston_area_m2, params.rod_area_m2
    q_pa, q_at, q_pb, q_bt = valve_flows(pa, pb, inputs, params.orifice)
    ca, cb = chamber_capacitances(x, params)
    net = pa * ap - pb * ar - inputs.load_force_n
    if end_stop_holds(x, v, net, params.stroke_m):
        v = 0.0
        acceleration = 0.0
    else:
        acceleration = (net - params.damping_ns_m * v) * (1.0 / params.mass_kg)
    return v, acceleration, ca * (q_pa - q_at - ap * v), cb * (q_pb - q_bt + ar * v)

