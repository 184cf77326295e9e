"""Hydraulic plausibility: do the chambers and the rod do what the valves were commanded to?

Supervision (supervision.py) asks whether each reading is believable on its own. This module asks
whether the readings agree with the valve pattern the core commanded, which is what catches a
poppet stuck open or closed, a leaking seat and a chamber sensor that drifts inside its range.
Two checks, both judged on the *previous* cycle's pattern (the one that produced this cycle's
readings) and both raising ``HYDRAULIC_PLAUSIBILITY``:

1. Valve line. In every Table 1 moving state one valve is fully open, and its chamber must sit
   at the line it opens to, give or take the loss of a fully open valve at the expected speed:

   | state | chamber | open valve, line | closed partner, its line | chamber flow |
   |-------|---------|------------------|--------------------------|--------------|
   | I_R   | B       | PB, p_S          | BT, p_T                  | out          |
   | I_F   | B       | BT, p_T          | PB, p_S                  | out          |
   | II    | B       | BT, p_T          | PB, p_S                  | in           |
   | III   | A       | AT, p_T          | PA, p_S                  | out          |
   | IV    | A       | AT, p_T          | PA, p_S                  | in           |

   excess = |p_chamber - p_line| - p_N (A q_ref / Q_full)^2 with Q_full the characteristic's flow
   at I_max and p_N, A the chamber's area and v_ref the commanded velocity through the valves'
   first-order lag t_V (what the rod can have reached). Counted only once the state has lasted
   ``plausibility_settle_t_v`` t_V (valves opened), the chamber readings are usable and the last
   cycle flagged none of CROSSOVER, METERING_SATURATED, NO_PRESSURE_DROP, FORCE_OUT_OF_BAND
   (the cases where the pattern is not the steady one or the load is out of reach). An excess
   beyond ``valve_check_threshold_bar`` for ``valve_check_persist_ms`` is a fault. Measured: healthy
   scenarios at most 8.3 bar; BT stuck open in I_R 73 bar, PB stuck closed 27 bar.
   Which valve is suspect follows from the sign: a chamber pulled towards the partner's line
   means the partner leaks or is stuck open; a chamber with outflow that rises (inflow that falls)
   is cut off from its line, so the open valve is stuck closed. Its own transducer is always a
   suspect too (a drift of the open-line chamber's sensor shows the same way).

2. Motion (needs ``CPS_Position``; runs only while its frames are fresher than
   ``timeouts.position_ms``; a machine without the cord sensor simply does not have this check).
   Two one-sided cumulative sums (CUSUM: a leak-free integral of the excess over an allowance,
   floored at 0), so the verdict depends on the distance travelled wrongly, not on one sample:

   - against the command: ``against_m += (-v * direction - allowance) * T`` from the cycle the
     valve pattern's direction was entered (reset at O and at every reversal), in every moving
     state and in FALLBACK; beyond ``motion_against_travel_mm`` -> fault. A healthy drive sags a
     few mm at a state change (IV -> I_R with 500 kg: 8.8 mm); a chamber sensor drifting low
     makes the core pick IV and the rod retract at 200 mm/s against an extend command; a
     metering-side seat stuck open (AT in I_R) retracts it at 380 mm/s.
   - speed error: ``error_m += (|v - v_ref| - (abs + rel |v_ref|)) * T`` in a settled Table 1
     state (as for the valve line) with the metering in reach, away from the end stops
     (``motion_end_margin_mm``); beyond ``motion_error_travel_mm`` -> fault. Catches a stuck
     metering valve: PA stuck open overspeeds (270 mm/s for 150), PA stuck closed stalls.

Reaction (our design): SAFE, all four valves at 0 mA, latched until the joystick is seen in
neutral, then the usual restart rules. Closing every seat locks at least one chamber whatever
valve is stuck (a stuck-open valve connects only its own chamber), so the load is held; carrying
on in FALLBACK would keep driving through the faulty valve. One bit covers both checks; the
``plausibility_fault`` event names the check, the chamber and the suspects.
Everything here is real-time safe and allocation-free in the cycle (constants resolved once).
"""

from __future__ import annotations

import math
from typing import NamedTuple

from cps_controller.config import CpsConfig
from cps_controller.core.quadrant import AT, BT, PA, PB, VALVE_NAMES
from cps_controller.core.types import ControlState
from cps_controller.hydraulics.valve_map import ValveCharacteristicModel

__all__ = ["LineSpec", "Plausibility", "valve_suspects"]

S = ControlState


class LineSpec(NamedTuple):
    """The fully open valve of a Table 1 state and what its chamber must show."""

    chamber_a: bool  # the chamber is A (else B)
    supply_line: bool  # the open valve connects it to p_S (else p_T)
    open_valve: int
    partner_valve: int
    outflow: bool  # the chamber shrinks in this state's direction
    loss_coeff_pa_s2_m2: float  # loss of the fully open valve = coeff * v^2


def valve_suspects(spec: LineSpec, deviation_pa: float) -> list[str]:
    """Human-readable suspects for a chamber ``deviation_pa`` off its line (for the event)."""
    suspects = []
    towards_partner = (deviation_pa > 0.0) is not spec.supply_line
    if towards_partner:
        suspects.append(f"{VALVE_NAMES[spec.partner_valve]} stuck open or leaking")
    if (deviation_pa > 0.0) is spec.outflow:
        suspects.append(f"{VALVE_NAMES[spec.open_valve]} stuck closed")
    if spec.supply_line and deviation_pa < 0.0:
        suspects.append("supply pressure below the configured p_S")
    suspects.append(f"sensor {'A' if spec.chamber_a else 'B'}")
    return suspects


class Plausibility:
    """Constants of both checks, resolved once from the configuration."""

    __slots__ = (
        "against_allowance_m_s",
        "against_travel_m",
        "enabled",
        "error_abs_m_s",
        "error_rel",
        "error_travel_m",
        "lag_gain",
        "line_of_state",
        "lines",
        "position_max_m",
        "position_min_m",
        "position_timeout_s",
        "settle_cycles",
        "valve_persist_cycles",
        "valve_threshold_pa",
    )

    def __init__(self, cfg: CpsConfig, characteristic: ValveCharacteristicModel) -> None:
        f = cfg.faults
        period_s = cfg.cycle.period_s
        t_v = cfg.valves.response_time_s
        self.enabled = f.plausibility_checks
        self.settle_cycles = math.ceil(f.plausibility_settle_t_v * t_v / period_s - 1e-9)
        self.valve_threshold_pa = f.valve_check_threshold_bar * 1e5
        self.valve_persist_cycles = max(1, math.ceil(f.valve_check_persist_ms * 1e-3 / period_s
                                                     - 1e-9))
        self.against_allowance_m_s = f.motion_against_allowance_mm_s * 1e-3
        self.against_travel_m = f.motion_against_travel_mm * 1e-3
        self.error_abs_m_s = f.motion_error_abs_mm_s * 1e-3
        self.error_rel = f.motion_error_rel_percent * 1e-2
        self.error_travel_m = f.motion_error_travel_mm * 1e-3
        margin_m = f.motion_end_margin_mm * 1e-3
        self.position_min_m = margin_m
        self.position_max_m = cfg.cylinder.stroke_m - margin_m
        self.position_timeout_s = cfg.timeouts.position_s
        # v_ref follows v_d through the valves' first-order lag (exact discretisation).
        self.lag_gain = 1.0 - math.exp(-period_s / t_v) if t_v > 0.0 else 1.0
        p_n = cfg.valves.nominal_pressure_drop_pa
        q_full = characteristic.flow_m3_s(characteristic.max_current_ma, p_n)
        a_p = cfg.cylinder.piston_area_m2
        a_r = cfg.cylinder.rod_area_m2
        ok = q_full > 0.0 and math.isfinite(q_full)
        k_a = p_n * (a_p / q_full) ** 2 if ok else 0.0
        k_b = p_n * (a_r / q_full) ** 2 if ok else 0.0
        self.lines: dict[ControlState, LineSpec] = {
            S.I_R: LineSpec(False, True, PB, BT, True, k_b),
            S.I_F: LineSpec(False, False, BT, PB, True, k_b),
            S.II: LineSpec(False, False, BT, PB, False, k_b),
            S.III: LineSpec(True, False, AT, PA, True, k_a),
            S.IV: LineSpec(True, False, AT, PA, False, k_a),
        }
        # By state value (a tuple index in the cycle): the line spec, None for O, FALLBACK, SAFE.
        self.line_of_state: tuple[LineSpec | None, ...] = tuple(self.lines.get(s) for s in S)
