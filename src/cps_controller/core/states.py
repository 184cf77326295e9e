"""The control states as module constants for the hot path.

An enum member looked up on its class (``ControlState.I_R``) goes through the enum's
metaclass and costs several times a global's lookup; the cycle compares states many times, so it
uses these names. They are the ``ControlState`` members themselves (``STATE_I_R is
ControlState.I_R``), as ``core/flags.py`` holds the fault bits as plain ints.
"""

from __future__ import annotations

from typing import Final

from cps_controller.core.types import ControlState

STATE_O: Final = ControlState.O
STATE_I_R: Final = ControlState.I_R
STATE_I_F: Final = ControlState.I_F
STATE_II: Final = ControlState.II
STATE_III: Final = ControlState.III
STATE_IV: Final = ControlState.IV
STATE_FALLBACK: Final = ControlState.FALLBACK
STATE_SAFE: Final = ControlState.SAFE
