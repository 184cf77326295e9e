"""Supply energy of the CPS and, on the same trajectory, of two conventional valves.

Fed once per cycle by the caller (pure accumulator, no clock of its own):
- CPS: integral of p_S * (q_PA + q_PB)^+ dt (flow drawn from the supply; return flow into the
  supply, as in high-side regeneration, is not credited).
- APV, a conventional asymmetric 4-way valve at constant p_S: supply flow A_P*v extending,
  A_R*|v| retracting.
- REG, the regenerative spool of Fig. 10: as APV, but extending under a pulling (tensile)
  load F < 0 the rod-side oil is fed back to the piston side, so only the rod volume
  (A_P - A_R)*v comes from the supply (the paper: regeneration "at pulling loads (F < 0)").
Joules, Pa, m^3/s, m/s, N. A *phase* is a maximal span of one label (the controller state)
in the order fed.
"""

from __future__ import annotations

from dataclasses import dataclass

from cps_controller.config import CpsConfig


@dataclass(slots=True)
class PhaseEnergy:
    """Energy drawn from the supply during one phase (J) and its time span (s)."""

    phase: str
    start_s: float
    end_s: float
    cps_j: float = 0.0
    apv_j: float = 0.0
    reg_j: float = 0.0


@dataclass(frozen=True, slots=True)
class EnergyTotals:
    """Totals over everything fed so far (J)."""

    cps_j: float
    apv_j: float
    reg_j: float


class EnergyAccumulator:
    """Integrates CPS, APV and REG supply energy, per phase and in total.

    ``piston_area_m2`` > ``rod_area_m2`` > 0 (m^2).
    """

    def __init__(
        self,
        piston_area_m2: float,
        rod_area_m2: float,
        start_s: float = 0.0,
    ) -> None:
        self.piston_area_m2 = piston_area_m2
        self.rod_area_m2 = rod_area_m2
        self.time_s = start_s
        self.phases: list[PhaseEnergy] = []
        self.cps_j = 0.0
        self.apv_j = 0.0
        self.reg_j = 0.0

    @classmethod
    def from_config(cls, cfg: CpsConfig, start_s: float = 0.0) -> EnergyAccumulator:
        """The cylinder's areas from a parameter set."""
        return cls(cfg.cylinder.piston_area_m2, cfg.cylinder.rod_area_m2, start_s)

    def add(
        self,
        dt_s: float,
        phase: str,
        supply_pressure_pa: float,
        flow_pa_m3_s: float,
        flow_pb_m3_s: float,
        velocity_m_s: float,
        load_force_n: float,
    ) -> None:
        """Account one step of ``dt_s``: flows through PA and PB (means over the step, into the
        chambers positive), piston velocity and load force (Eq. 6 sign: compressive > 0)."""
        supply_flow = flow_pa_m3_s + flow_pb_m3_s
        cps = supply_pressure_pa * supply_flow * dt_s if supply_flow > 0.0 else 0.0
        v = velocity_m_s
        if v > 0.0:
            apv_flow = self.piston_area_m2 * v
            if load_force_n < 0.0:
                reg_flow = (self.piston_area_m2 - self.rod_area_m2) * v
            else:
                reg_flow = apv_flow
        else:
            apv_flow = reg_flow = -self.rod_area_m2 * v
        apv = supply_pressure_pa * apv_flow * dt_s
        reg = supply_pressure_pa * reg_flow * dt_s
        start = self.time_s
        self.time_s = start + dt_s
        if not self.phases or self.phases[-1].phase != phase:
            self.phases.append(PhaseEnergy(phase, start, start))
        current = self.phases[-1]
        current.end_s = self.time_s
        current.cps_j += cps
        current.apv_j += apv
        current.reg_j += reg
        self.cps_j += cps
        self.apv_j += apv
        self.reg_j += reg

    @property
    def totals(self) -> EnergyTotals:
        return EnergyTotals(self.cps_j, self.apv_j, self.reg_j)
