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

Fallback and reversals (our design): a reversal of v_d in FALLBACK passes one cycle with all
four valves closed and never starts a cross-over, as a reversal does between the Table 1 states
(extending opens PA and BT, retracting AT and PB: holding the old valves during a cross-over
would open all four). The inlet edge (PA extending, PB retracting) is held at 0 mA while its
chamber's sensor is still trusted (its own bit clear, the frame not stale) and reads at or above
p_S: oil would flow back into the supply; the closed seat holds the load instead.

Fault modes and exit. A chamber fault enters the policy's mode (FALLBACK or SAFE): a sensor
status, range or staleness fault at once, E2E rejections after ``chamber_e2e_fault_frames``
consecutive cycles (supervision.py). An external fault (``Inputs.external_faults`` != 0, e.g.
RUNTIME_FAULT from the runtime: overruns, a bus error) forces SAFE for as long as it is set. With
``faults.exit = "auto"`` a chamber fault clears after ``recovery_cycles`` consecutive clean
readings (a cycle with a rejected frame is not one) and an external fault as soon as the runtime
clears it. With ``"latched"`` both stay (flag LATCHED) until the cause is gone (for a chamber
fault: ``recovery_cycles`` clean readings) *and* the operator presses enable again (a rising
edge on a fresh, valid joystick frame) with the joystick neutral.
After any SAFE, whatever the exit mode, the controller also keeps the drive in O (flag LATCHED)
until the joystick is seen in neutral: a cleared fault never restarts a deflected joystick's
motion by itself (controller.py).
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
    chamber_fault: bool,
    chamber_clean: bool,
    external_active: bool,
    enable_pressed: bool,
    neutral: bool,
) -> FaultMemory:
    """Advance the fault modes by one cycle (pure, real-time safe).

    ``chamber_fault``: this cycle's chamber verdict enters the fault policy; ``chamber_clean``:
    this cycle's reading counts towards recovery (no chamber flag at all).
    ``enable_pressed`` is the rising edge of enable on a fresh, valid joystick frame;
    ``neutral`` is the joystick inside its deadband.
    """
    latched_mode = cfg.exit is FaultExit.LATCHED
    recovery = cfg.recovery_cycles
    if chamber_fault:
        sensor_fault = True
        good_run = 0
    elif sensor_fault:
        # Saturating count; a cycle with a rejected frame interrupts the run of good readings.
        good_run = min(good_run + 1, recovery) if chamber_clean else 0
        if not latched_mode and good_run >= recovery:
            sensor_fault = False
            good_run = 0
    if latched_mode:
        if external_active:
            external_latched = True
        if enable_pressed and neutral:
            if sensor_fault and not chamber_fault and good_run >= recovery:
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
