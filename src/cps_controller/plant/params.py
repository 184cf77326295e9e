"""The plant's parameters, built once from a parameter set: cylinder, mass, oil, valves, numerics.

:func:`plant_params` reads the configuration (the plant may, the control core may not) and
returns a frozen :class:`PlantParams`; the model (:mod:`.dynamics`), the integrator
(:mod:`.integrator`) and the stateful wrapper (:mod:`.model`) never look at the configuration.
All fields are SI (m, m^2, m^3, kg, N s/m, Pa, s) except currents in mA.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

from cps_controller.errors import ConfigError
from cps_controller.hydraulics.orifice import RegularisedOrifice
from cps_controller.units import BAR_TO_PA

if TYPE_CHECKING:  # the builder only reads attributes: no pydantic import at run time
    from cps_controller.config import CpsConfig


@dataclass(frozen=True, slots=True)
class PlantParams:
    """Everything the simulated cylinder drive needs, fixed for a run.

    Cylinder (Table A1 of the paper): areas A_P > A_R > 0, stroke l > 0, dead volumes V0_A,
    V0_B > 0. Mechanics: moving mass m > 0, viscous damping d_v >= 0. Oil: bulk modulus E > 0.
    Valves: nominal pressure drop p_N > 0, the regularised orifice law (Gamma > 0), hysteresis
    (full width, mA) of :class:`~.valves.ValveDynamics`, its lag's time constant
    tau = t_V / ``plant.valve_response_time_constants`` (s, >= 0) and what lags
    (``valve_lag``: ``"opening"`` or ``"current"``), I_max (mA).
    Supply and tank pressures are the nominal ones (absolute, Pa); a fault may lower the supply
    during a run (it is an input of the model, not a parameter).
    ``cavitation_pa`` is the clamp of the chamber pressures (absolute, >= 0), ``substeps`` the
    ROS2 substeps per step (>= 1), ``coefficient_dp_floor_pa`` the smallest pressure drop at
    which a valve map is asked for its flow coefficient. ``name`` names the parameter set in
    messages.
    """

    name: str
    piston_area_m2: float
    rod_area_m2: float
    stroke_m: float
    dead_volume_a_m3: float
    dead_volume_b_m3: float
    mass_kg: float
    damping_ns_m: float
    bulk_modulus_pa: float
    nominal_dp_pa: float
    orifice: RegularisedOrifice
    cavitation_pa: float
    substeps: int
    coefficient_dp_floor_pa: float
    supply_pa: float
    tank_pa: float
    valve_hysteresis_ma: float
    valve_time_constant_s: float
    valve_lag: str
    max_current_ma: float


def plant_params(cfg: CpsConfig) -> PlantParams:
    """The plant's parameters of ``cfg``; :class:`ConfigError` without a ``[plant]`` section."""
    plant = cfg.plant
    if plant is None:
        raise ConfigError(f"{cfg.name}: the plant needs a [plant] section")
    cyl = cfg.cylinder
    nominal_dp_pa = cfg.valves.nominal_pressure_drop_pa
    gamma_pa = plant.orifice_regularisation_bar * BAR_TO_PA
    return PlantParams(
        name=cfg.name,
        # Cylinder (Table A1), mechanics and oil.
        piston_area_m2=cyl.piston_area_m2, rod_area_m2=cyl.rod_area_m2, stroke_m=cyl.stroke_m,
        dead_volume_a_m3=cyl.dead_volume_a_m3, dead_volume_b_m3=cyl.dead_volume_b_m3,
        mass_kg=plant.mass_kg, damping_ns_m=plant.viscous_damping_ns_m,
        bulk_modulus_pa=plant.bulk_modulus_pa,
        # Orifice law and the numerics around it; the flow coefficient is asked for away from
        # the regularised band, where flow / r(dp) is well defined.
        nominal_dp_pa=nominal_dp_pa, orifice=RegularisedOrifice.of(nominal_dp_pa, gamma_pa),
        cavitation_pa=plant.cavitation_pressure_bar * BAR_TO_PA,
        substeps=plant.integration_substeps, coefficient_dp_floor_pa=4.0 * gamma_pa,
        # Nominal supply, the valves' dynamics (valves.ValveDynamics) and their current range.
        supply_pa=cfg.supply.supply_pressure_pa, tank_pa=cfg.supply.tank_pressure_pa,
        valve_hysteresis_ma=plant.valve_hysteresis_ma,
        # t_V is a response time (Table A1a): a first-order lag reaches 95 % of a step in
        # three time constants (plant.valve_response_time_constants, default 3).
        valve_time_constant_s=cfg.valves.response_time_s / plant.valve_response_time_constants,
        valve_lag=plant.valve_lag,
        max_current_ma=cfg.valves.max_current_ma,
    )
