"""Fault policy: the coupled fallback of Eqs. 4-5, and when a fault mode is entered and left.

Coupled fallback (``faults.chamber_sensor_policy = "fallback"``). Without trustworthy chamber
pressures neither F nor the metering pressure drop is known, so the drive runs like a
conventional valve with coupled edges: extending meters V_PA and V_BT with xi_PA = alpha xi_BT
(Eq. 4), retracting V_PB and V_AT with xi_PB = beta xi_AT (Eq. 5). How xi is chosen without
chamber pressures (our design): the *outlet* edge (BT extending, AT retracting) is sized by the
characteristic's inverse for the outlet flow (A_R |v| or A_P |v|) at the largest pressure drop
it can see without an overrunning load, dp_ref = p_S - p_T; |v| is the joystick's v_d limited to
``faults.fallback_max_velocity_mm_s``. Any real load only lowers the outlet's pressure drop
(the inlet edge takes its share of p_S - p_T), so the drive moves at or below the limit unless
the load itself pulls harder than the supply can push. The inlet edge follows by alpha / beta
(capped at fully open). V_PB and V_AT (extending) or V_PA and V_BT (retracting) stay closed.

Fault modes and exit. A chamber fault enters the policy's mode (FALLBACK or SAFE); an external
fault (``Inputs.external_faults`` != 0, e.g. OVERRUN, BUS_ERROR from the runtime) forces SAFE for
as long as it is set. With ``faults.exit = "auto"`` a chamber fault clears after
``recovery_cycles`` consecutive good readings and an external fault as soon as the runtime
clears it. With ``"latched"`` both stay (flag LATCHED) until the cause is gone *and* the operator
presses enable again (a rising edge on a fresh, valid joystick frame) with the joystick neutral.
"""

from __future__ import annotations

from typing import NamedTuple

from cps_controller.config import FaultExit, FaultsConfig

__all__ = ["FaultMemory", "update_fault_memory"]


class FaultMemory(NamedTuple):
    """The fault-mode part of the core's state after this cycle's inputs."""

    sensor_fault: bool
    good_run: int
    external_latched: bool
    latched: bool  # waiting for the operator (LATCHED flag)


def update_fault_memory(
    cfg: FaultsConfig,
    sensor_fault: bool,
    good_run: int,
    external_latched: bool,
    chamber_ok: bool,
    external_active: bool,
    enable_pressed: bool,
    neutral: bool,
) -> FaultMemory:
    """Advance the fault modes by one cycle (pure, real-time safe).

    ``enable_pressed`` is the rising edge of enable on a fresh, valid joystick frame;
    ``neutral`` is the joystick inside its deadband.
    """
    latched_mode = cfg.exit is FaultExit.LATCHED
    if not chamber_ok:
        sensor_fault = True
        good_run = 0
    elif sensor_fault:
        good_run = good_run + 1 if good_run < cfg.recovery_cycles else good_run
        if not latched_mode and good_run >= cfg.recovery_cycles:
            sensor_fault = False
            good_run = 0
    if latched_mode:
        if external_active:
            external_latched = True
        if enable_pressed and neutral:
            if chamber_ok and sensor_fault:
                sensor_fault = False
                good_run = 0
            if not external_active:
                external_latched = False
    return FaultMemory(
        sensor_fault,
        good_run,
        external_latched,
        latched_mode and (sensor_fault or external_latched),
    )
