"""Fault memory: when a fault mode (FALLBACK or SAFE) is entered and when it is left.

What the drive does in FALLBACK (the coupled edges of Eqs. 4-5) is metering.py's business.

Fault modes and exit. A chamber fault enters the policy's mode (FALLBACK or SAFE): a sensor
status, range or staleness fault at once, E2E rejections after ``chamber_e2e_fault_frames``
consecutive cycles (supervision.py). An external fault (``Inputs.external_faults`` != 0, e.g.
RUNTIME_FAULT from the runtime: overruns, a bus error) forces SAFE for as long as it is set. With
``faults.exit = "auto"`` a chamber fault clears after ``recovery_cycles`` consecutive clean
readings (a cycle with a rejected frame is not one) and an external fault as soon as the runtime
clears it. With ``"latched"`` both stay (flag LATCHED) until the cause is gone (for a chamber
fault: ``recovery_cycles`` clean readings) *and* the operator presses enable again (a rising
edge on a fresh, valid joystick frame) with the joystick neutral.
After any SAFE, whatever the exit mode, the restart interlock keeps the drive in O (flag
LATCHED) until the joystick has been seen in neutral with enable held for
``restart_neutral_ms``: a cleared fault never restarts a deflected joystick's motion by itself
(the transitions stage of controller.py).
"""

from __future__ import annotations

from typing import NamedTuple

__all__ = ["FaultMemory", "update_fault_memory"]


class FaultMemory(NamedTuple):
    """The fault-mode part of the core's state after this cycle's inputs."""

    sensor_fault: bool
    good_run: int
    external_latched: bool
    latched: bool  # waiting for the operator (LATCHED flag)


def update_fault_memory(
    exit_latched: bool,
    recovery_cycles: int,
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

    ``exit_latched``: the exit is ``FaultExit.LATCHED``; ``recovery_cycles`` (>= 1): clean
    readings that end a chamber fault. ``chamber_fault``: this cycle's chamber verdict enters
    the fault policy; ``chamber_clean``: this cycle's reading counts towards recovery (no
    chamber flag at all).
    ``enable_pressed`` is the rising edge of enable on a fresh, valid joystick frame;
    ``neutral`` is the joystick inside its deadband.
    """
    if chamber_fault:
        sensor_fault = True
        good_run = 0
    elif sensor_fault:
        # Saturating count; a cycle with a rejected frame interrupts the run of good readings.
        good_run = min(good_run + 1, recovery_cycles) if chamber_clean else 0
        if not exit_latched and good_run >= recovery_cycles:
            sensor_fault = False
            good_run = 0
    if exit_latched:
        if external_active:
            external_latched = True
        if enable_pressed and neutral:
            if sensor_fault and not chamber_fault and good_run >= recovery_cycles:
                sensor_fault = False
                good_run = 0
            if not external_active:
                external_latched = False
    return FaultMemory(
        sensor_fault,
        good_run,
        external_latched,
        exit_latched and (sensor_fault or external_latched),
    )
