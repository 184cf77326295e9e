"""The simulated cylinder drive: Eq. 6 with the four-valve flow law, stepped per control cycle.

State: piston position x (m, 0 = retracted .. stroke), velocity v (m/s), chamber pressures
p_A, p_B (Pa, absolute). Inputs per step: the four solenoid currents (mA) and the external load
force (N, compressive positive). Supply p_S and tank p_T are attributes (Pa), constant unless a
caller changes them between steps.

Physics (NOTES.md): q_PA = K_PA*r(p_S - p_A), q_AT = K_AT*r(p_A - p_T), q_PB = K_PB*r(p_S - p_B),
q_BT = K_BT*r(p_B - p_T), with r(dp) = sign(dp)*sqrt(|dp|/p_N) smoothed by an odd cubic inside
|dp| < Gamma, and K = xi*Q_N the valve's flow coefficient from its static characteristic at the
valve's effective current (after hysteresis and lag, :mod:`.valves`).
  x' = v;  m*v' = p_A*A_P - p_B*A_R - d_v*v - F_load
  p_A' = E/(V0_A + A_P*x)*(q_PA - q_AT - A_P*v)
  p_B' = E/(V0_B + A_R*(l - x))*(q_PB - q_BT + A_R*v)
The plant never looks at the controller's state: it sees four currents only.

Numerics (why, see also docs): the pressure equations are stiff - at x = 0 the chamber
capacitance V0/E is ~8e-14 m^3/Pa and a fully open valve near dp = 0 has a conductance of
~4e-9 m^3/s/Pa, a time constant near 20 us - and the oil column with the mass rings at a few
hundred Hz. Each cycle is split into ``integration_substeps`` steps of the two-stage
linearly-implicit Rosenbrock method ROS2 of Verwer et al. (second order for any Jacobian
approximation, i.e. a W-method) with gamma = 1 - 1/sqrt(2): still L-stable (R(inf) = 0), and
its error constant is small enough that the lightly damped oil-column ringing keeps its
amplitude (|R(i*0.2)| > 0.9999; gamma = 1 + 1/sqrt(2) damped it by half in 40 ms).
Its Jacobian keeps the valve conductances and the
hydraulic-mechanical coupling; its arrow structure lets the linear solve eliminate p_A and p_B
into the velocity row in closed form, so a substep costs a few dozen float operations.
Valve flow coefficients are evaluated once per cycle from the step-mean effective current (the
lag is solved exactly, so that mean is exact) and the pressure drop at the cycle's start: for the
ideal valve this is exact, for a measured map it freezes the map's departure from the
square-root law over one cycle.

End stops at 0 and the stroke are inelastic: the piston stops there and stays while the net force
pushes into the stop (the stop's contact force balances it). Pressures below
``cavitation_pressure_bar`` are clamped there (absolute, never negative) and counted.

Real-time safety: :meth:`Plant.step` does no I/O, raises nothing for finite inputs and allocates
only a few tuples; all config is read once in ``__init__``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from cps_controller.config import CpsConfig, PlantConfig
from cps_controller.errors import ConfigError
from cps_controller.plant.loads import GravityLoad
from cps_controller.plant.valves import Currents, ValveDynamics
from cps_controller.units import BAR_TO_PA

if TYPE_CHECKING:  # the plant only calls the characteristic; no import cost at run time
    from cps_controller.hydraulics.valve_map import ValveCharacteristicModel

ROS2_GAMMA = 1.0 - 1.0 / math.sqrt(2.0)


def regularised_root(dp_pa: float, nominal_dp_pa: float, gamma_pa: float) -> tuple[float, float]:
    """(r, dr/d(dp)) of the smoothed orifice root r(dp) = sign(dp)*sqrt(|dp|/p_N).

    Inside |dp| < gamma the root is replaced by the odd cubic that matches its value and slope
    at |dp| = gamma (continuous first derivative, finite slope 1.25/sqrt(gamma*p_N) at 0).
    Units: Pa in, r dimensionless, slope 1/Pa. The plant's hot loop inlines this formula.
    """
    if dp_pa >= gamma_pa or dp_pa <= -gamma_pa:
        root = math.sqrt(abs(dp_pa) / nominal_dp_pa)
        root = root if dp_pa > 0.0 else -root
        return root, root / (2.0 * dp_pa)
    s = 1.0 / math.sqrt(gamma_pa * nominal_dp_pa)
    u2 = (dp_pa / gamma_pa) ** 2
    return s * dp_pa * (1.25 - 0.25 * u2), s * (1.25 - 0.75 * u2)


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


@dataclass(frozen=True, slots=True)
class PlantSample:
    """Everything observable about the plant after a step (SI; flows are means over the step).

    Openings are the static characteristic's xi at the effective current (0..1); effective
    currents are after hysteresis and lag (mA). ``load_force_n`` is external plus gravity
    (compressive positive); ``contact_force_n`` is what an end stop exerts on the piston (N).
    """

    time_s: float
    position_m: float
    velocity_m_s: float
    pressure_a_pa: float
    pressure_b_pa: float
    pressure_s_pa: float
    pressure_t_pa: float
    flow_pa_m3_s: float
    flow_at_m3_s: float
    flow_pb_m3_s: float
    flow_bt_m3_s: float
    opening_pa: float
    opening_at: float
    opening_pb: float
    opening_bt: float
    current_pa_ma: float
    current_at_ma: float
    current_pb_ma: float
    current_bt_ma: float
    load_force_n: float
    contact_force_n: float
    cavitation_events: int
    cavitation_cycles: int


class Plant:
    """Cylinder, four valves, loads: pure state advanced by :meth:`step`.

    ``characteristic`` is the valves' static characteristic (the same model the controller
    inverts). ``position_m`` in [0, stroke]; initial pressures default to the static equilibrium
    with ``initial_load_n`` (plus gravity), the lower chamber at tank.
    ``gravity`` adds a position-dependent load to the external force of each step.
    """

    def __init__(
        self,
        cfg: CpsConfig,
        characteristic: ValveCharacteristicModel,
        position_m: float = 0.0,
        pressure_a_pa: float | None = None,
        pressure_b_pa: float | None = None,
        gravity: GravityLoad | None = None,
        initial_load_n: float = 0.0,
    ) -> None:
        if cfg.plant is None:
            raise ConfigError(f"{cfg.name}: the plant needs a [plant] section")
        plant: PlantConfig = cfg.plant
        cyl = cfg.cylinder
        if not 0.0 <= position_m <= cyl.stroke_m:
            raise ConfigError(
                f"{cfg.name}: initial position {position_m * 1e3:.1f} mm outside the stroke "
                f"0..{cyl.stroke_mm} mm"
            )
        self.characteristic = characteristic
        self.gravity = gravity
        self.piston_area_m2 = cyl.piston_area_m2
        self.rod_area_m2 = cyl.rod_area_m2
        self.stroke_m = cyl.stroke_m
        self.dead_volume_a_m3 = cyl.dead_volume_a_m3
        self.dead_volume_b_m3 = cyl.dead_volume_b_m3
        self.mass_kg = plant.mass_kg
        self.damping_ns_m = plant.viscous_damping_ns_m
        self.bulk_modulus_pa = plant.bulk_modulus_pa
        self.nominal_dp_pa = cfg.valves.nominal_pressure_drop_pa
        self.gamma_pa = plant.orifice_regularisation_bar * BAR_TO_PA
        self.cavitation_pa = plant.cavitation_pressure_bar * BAR_TO_PA
        self.substeps = plant.integration_substeps
        self.valves = ValveDynamics(
            plant.valve_hysteresis_ma, cfg.valves.response_time_s, cfg.valves.max_current_ma
        )
        self.pressure_s_pa = cfg.supply.supply_pressure_pa
        self.pressure_t_pa = cfg.supply.tank_pressure_pa
        pt = self.pressure_t_pa
        self.position_m = position_m
        self.velocity_m_s = 0.0
        load_n = initial_load_n + (0.0 if gravity is None else gravity.force_n(position_m))
        pa_eq, pb_eq = equilibrium_pressures_pa(
            load_n, pt, self.piston_area_m2, self.rod_area_m2
        )
        # At rest behind closed seat valves the trapped oil carries the load: start there, so a
        # run does not open with a pressure-settling transient the scenario did not ask for.
        cavitation_pa = self.cavitation_pa
        self.pressure_a_pa = pa_eq if pressure_a_pa is None else max(pressure_a_pa, cavitation_pa)
        self.pressure_b_pa = pb_eq if pressure_b_pa is None else max(pressure_b_pa, cavitation_pa)
        self.time_s = 0.0
        self.cavitation_events = 0
        self.cavitation_cycles = 0
        self._cavitating_a = False
        self._cavitating_b = False
        self.flow_coefficients_m3_s: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
        self.mean_flows_m3_s: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
        self.load_force_n = 0.0
        self.contact_force_n = 0.0
        # Pressure drop at which a map is asked for its flow coefficient: away from the
        # regularised zone, where flow / r(dp) is well defined.
        self._coefficient_dp_floor_pa = 4.0 * self.gamma_pa

    # -- the hot path ----------------------------------------------------------------------

    def _flow_coefficients(self, currents_ma: Currents) -> tuple[float, float, float, float]:
        """K = xi*Q_N per valve (m^3/s) at the pressure drops of the present state."""
        ch = self.characteristic
        opening_ma = ch.opening_current_ma
        ps, pt = self.pressure_s_pa, self.pressure_t_pa
        pa, pb = self.pressure_a_pa, self.pressure_b_pa
        floor = self._coefficient_dp_floor_pa
        pn = self.nominal_dp_pa
        out = [0.0, 0.0, 0.0, 0.0]
        for k, dp in enumerate((ps - pa, pa - pt, ps - pb, pb - pt)):
            current = currents_ma[k]
            if current <= opening_ma:
                continue  # a seat valve below its opening current is shut: skip the map
            dp_eval = max(abs(dp), floor)
            out[k] = ch.flow_m3_s(current, dp_eval) / math.sqrt(dp_eval / pn)
        return (out[0], out[1], out[2], out[3])

    def step(self, dt_s: float, currents_ma: Currents, load_force_n: float = 0.0) -> None:
        """Advance by ``dt_s`` (s, > 0) with constant currents (mA) and external load (N).

        ``load_force_n`` should be the load's mean over the step (e.g. its mid-step value);
        gravity, if configured, is added at the step's start position.
        """
        k_pa, k_at, k_pb, k_bt = self._flow_coefficients(self.valves.advance(dt_s, currents_ma))
        self.flow_coefficients_m3_s = (k_pa, k_at, k_pb, k_bt)
        x, v, pa, pb = self.position_m, self.velocity_m_s, self.pressure_a_pa, self.pressure_b_pa
        force = load_force_n
        if self.gravity is not None:
            force += self.gravity.force_n(x)
        ps, pt = self.pressure_s_pa, self.pressure_t_pa
        ap, ar, stroke = self.piston_area_m2, self.rod_area_m2, self.stroke_m
        v0a, v0b, e = self.dead_volume_a_m3, self.dead_volume_b_m3, self.bulk_modulus_pa
        inv_m = 1.0 / self.mass_kg
        damp = self.damping_ns_m
        dm = damp * inv_m
        pn, gam, pcav = self.nominal_dp_pa, self.gamma_pa, self.cavitation_pa
        inv_sqrt_pn = 1.0 / math.sqrt(pn)
        s_reg = 1.0 / math.sqrt(gam * pn)
        inv_gam2 = 1.0 / (gam * gam)
        n = self.substeps
        h = dt_s / n
        gh = ROS2_GAMMA * h
        vol_pa = vol_at = vol_pb = vol_bt = 0.0
        cav_a, cav_b = self._cavitating_a, self._cavitating_b
        events = 0
        clamped = False
        contact = 0.0
        for _ in range(n):
            # -- stage 1: flows, conductances, derivative at the substep's start
            if k_pa == 0.0:  # closed valve: no flow, no conductance (skip the root)
                q_pa = s1 = 0.0
            else:
                d = ps - pa
                if d >= gam or d <= -gam:
                    r = math.sqrt(abs(d)) * inv_sqrt_pn
                    if d < 0.0:
                        r = -r
                    s1 = r / (2.0 * d)
                else:
                    u2 = d * d * inv_gam2
                    r = s_reg * d * (1.25 - 0.25 * u2)
                    s1 = s_reg * (1.25 - 0.75 * u2)
                q_pa = k_pa * r
            if k_at == 0.0:  # closed valve: no flow, no conductance (skip the root)
                q_at = s2 = 0.0
            else:
                d = pa - pt
                if d >= gam or d <= -gam:
                    r = math.sqrt(abs(d)) * inv_sqrt_pn
                    if d < 0.0:
                        r = -r
                    s2 = r / (2.0 * d)
                else:
                    u2 = d * d * inv_gam2
                    r = s_reg * d * (1.25 - 0.25 * u2)
                    s2 = s_reg * (1.25 - 0.75 * u2)
                q_at = k_at * r
            if k_pb == 0.0:  # closed valve: no flow, no conductance (skip the root)
                q_pb = s3 = 0.0
            else:
                d = ps - pb
                if d >= gam or d <= -gam:
                    r = math.sqrt(abs(d)) * inv_sqrt_pn
                    if d < 0.0:
                        r = -r
                    s3 = r / (2.0 * d)
                else:
                    u2 = d * d * inv_gam2
                    r = s_reg * d * (1.25 - 0.25 * u2)
                    s3 = s_reg * (1.25 - 0.75 * u2)
                q_pb = k_pb * r
            if k_bt == 0.0:  # closed valve: no flow, no conductance (skip the root)
                q_bt = s4 = 0.0
            else:
                d = pb - pt
                if d >= gam or d <= -gam:
                    r = math.sqrt(abs(d)) * inv_sqrt_pn
                    if d < 0.0:
                        r = -r
                    s4 = r / (2.0 * d)
                else:
                    u2 = d * d * inv_gam2
                    r = s_reg * d * (1.25 - 0.25 * u2)
                    s4 = s_reg * (1.25 - 0.75 * u2)
                q_bt = k_bt * r
            vol_pa += q_pa
            vol_at += q_at
            vol_pb += q_pb
            vol_bt += q_bt
            xc = 0.0 if x < 0.0 else (stroke if x > stroke else x)
            ca = e / (v0a + ap * xc)
            cb = e / (v0b + ar * (stroke - xc))
            net = pa * ap - pb * ar - force
            locked = (x <= 0.0 and v <= 0.0 and net <= 0.0) or (
                x >= stroke and v >= 0.0 and net >= 0.0
            )
            # Denominators of the chamber rows of (I - gamma*h*J); g = dq/dp <= 0.
            den_a = 1.0 + gh * ca * (k_pa * s1 + k_at * s2)
            den_b = 1.0 + gh * cb * (k_pb * s3 + k_bt * s4)
            if locked:
                v = 0.0
                contact = -net
                fv = 0.0
            else:
                fv = (net - damp * v) * inv_m
            fa = ca * (q_pa - q_at - ap * v)
            fb = cb * (q_pb - q_bt + ar * v)
            # Eliminate the pressures into the velocity row (closed-form arrow solve).
            wa = gh * ap * inv_m / den_a
            wb = gh * ar * inv_m / den_b
            if locked:
                diag = 0.0
                k1v = 0.0
            else:
                diag = 1.0 + gh * dm + wa * gh * ca * ap + wb * gh * cb * ar
                k1v = (fv + wa * fa - wb * fb) / diag
            k1a = (fa - gh * ca * ap * k1v) / den_a
            k1b = (fb + gh * cb * ar * k1v) / den_b
            k1x = v + gh * k1v
            # -- stage 2 at y + h*k1 (flows only; same matrix)
            x2 = x + h * k1x
            v2 = v + h * k1v
            pa2 = pa + h * k1a
            pb2 = pb + h * k1b
            q2a = 0.0
            q2b = 0.0
            if k_pa != 0.0:
                d = ps - pa2
                if d >= gam or d <= -gam:
                    r = math.sqrt(abs(d)) * inv_sqrt_pn
                    r = r if d > 0.0 else -r
                else:
                    r = s_reg * d * (1.25 - 0.25 * d * d * inv_gam2)
                q2a += k_pa * r
            if k_at != 0.0:
                d = pa2 - pt
                if d >= gam or d <= -gam:
                    r = math.sqrt(abs(d)) * inv_sqrt_pn
                    r = r if d > 0.0 else -r
                else:
                    r = s_reg * d * (1.25 - 0.25 * d * d * inv_gam2)
                q2a -= k_at * r
            if k_pb != 0.0:
                d = ps - pb2
                if d >= gam or d <= -gam:
                    r = math.sqrt(abs(d)) * inv_sqrt_pn
                    r = r if d > 0.0 else -r
                else:
                    r = s_reg * d * (1.25 - 0.25 * d * d * inv_gam2)
                q2b += k_pb * r
            if k_bt != 0.0:
                d = pb2 - pt
                if d >= gam or d <= -gam:
                    r = math.sqrt(abs(d)) * inv_sqrt_pn
                    r = r if d > 0.0 else -r
                else:
                    r = s_reg * d * (1.25 - 0.25 * d * d * inv_gam2)
                q2b -= k_bt * r
            xc = 0.0 if x2 < 0.0 else (stroke if x2 > stroke else x2)
            ca2 = e / (v0a + ap * xc)
            cb2 = e / (v0b + ar * (stroke - xc))
            fa = ca2 * (q2a - ap * v2) - 2.0 * k1a
            fb = cb2 * (q2b + ar * v2) - 2.0 * k1b
            if locked:
                k2v = 0.0
            else:
                fv = (pa2 * ap - pb2 * ar - force - damp * v2) * inv_m - 2.0 * k1v
                k2v = (fv + wa * fa - wb * fb) / diag
            k2a = (fa - gh * ca * ap * k2v) / den_a
            k2b = (fb + gh * cb * ar * k2v) / den_b
            k2x = v2 - 2.0 * k1x + gh * k2v
            x += h * (1.5 * k1x + 0.5 * k2x)
            v += h * (1.5 * k1v + 0.5 * k2v)
            pa += h * (1.5 * k1a + 0.5 * k2a)
            pb += h * (1.5 * k1b + 0.5 * k2b)
            # -- constraints: inelastic end stops, physical pressures
            if x <= 0.0:
                x = 0.0
                if v < 0.0:
                    v = 0.0
            elif x >= stroke:
                x = stroke
                if v > 0.0:
                    v = 0.0
            if pa < pcav:
                pa = pcav
                clamped = True
                if not cav_a:
                    events += 1
                cav_a = True
            else:
                cav_a = False
            if pb < pcav:
                pb = pcav
                clamped = True
                if not cav_b:
                    events += 1
                cav_b = True
            else:
                cav_b = False
        self.position_m, self.velocity_m_s, self.pressure_a_pa, self.pressure_b_pa = x, v, pa, pb
        self._cavitating_a, self._cavitating_b = cav_a, cav_b
        self.cavitation_events += events
        if clamped:
            self.cavitation_cycles += 1
        inv_n = 1.0 / n
        self.mean_flows_m3_s = (vol_pa * inv_n, vol_at * inv_n, vol_pb * inv_n, vol_bt * inv_n)
        self.load_force_n = force
        self.contact_force_n = contact
        self.time_s += dt_s

    # -- observation (not needed every cycle) -----------------------------------------------

    def openings(self) -> tuple[float, float, float, float]:
        """Static-characteristic opening xi (0..1) of each valve at its effective current."""
        ch = self.characteristic
        eff = self.valves.effective_ma
        return (ch.opening(eff[0]), ch.opening(eff[1]), ch.opening(eff[2]), ch.opening(eff[3]))

    def sample(self) -> PlantSample:
        """A snapshot of the state after the last step (see :class:`PlantSample`)."""
        q = self.mean_flows_m3_s
        xi = self.openings()
        eff = self.valves.effective_ma
        return PlantSample(
            time_s=self.time_s,
            position_m=self.position_m,
            velocity_m_s=self.velocity_m_s,
            pressure_a_pa=self.pressure_a_pa,
            pressure_b_pa=self.pressure_b_pa,
            pressure_s_pa=self.pressure_s_pa,
            pressure_t_pa=self.pressure_t_pa,
            flow_pa_m3_s=q[0],
            flow_at_m3_s=q[1],
            flow_pb_m3_s=q[2],
            flow_bt_m3_s=q[3],
            opening_pa=xi[0],
            opening_at=xi[1],
            opening_pb=xi[2],
            opening_bt=xi[3],
            current_pa_ma=eff[0],
            current_at_ma=eff[1],
            current_pb_ma=eff[2],
            current_bt_ma=eff[3],
            load_force_n=self.load_force_n,
            contact_force_n=self.contact_force_n,
            cavitation_events=self.cavitation_events,
            cavitation_cycles=self.cavitation_cycles,
        )
