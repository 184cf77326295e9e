"""Joystick deflection (%) to desired piston velocity v_d (m/s).

v_d = sign(d) v_max ((|d| - deadband) / (100 - deadband)) ** exponent for |d| > deadband, else 0;
positive deflection extends unless ``invert``. A deflection outside +-(100 + tolerance) % or not
finite is invalid (the supervisor flags it and the core stops); inside the tolerance it is
clamped to +-100 %, because a signal scaled to exactly 100 % may round a little beyond.
"""

from __future__ import annotations

from cps_controller.config import JoystickConfig

__all__ = ["DEFLECTION_LIMIT_PERCENT", "JoystickMap"]

DEFLECTION_LIMIT_PERCENT = 100.5  # beyond this a deflection is invalid, not clamped


class JoystickMap:
    """Deflection to desired velocity, with the constants resolved once. Real-time safe."""

    __slots__ = ("_deadband", "_exponent", "_linear", "_scale", "_sign", "_v_max")

    def __init__(self, cfg: JoystickConfig) -> None:
        self._deadband = cfg.deadband_percent
        self._scale = 1.0 / (100.0 - cfg.deadband_percent)
        self._exponent = cfg.curve_exponent
        self._linear = cfg.curve_exponent == 1.0
        self._v_max = cfg.max_velocity_m_s
        self._sign = -1.0 if cfg.invert else 1.0

    @staticmethod
    def is_valid(deflection_percent: float) -> bool:
        """True for a finite deflection within +-100.5 %."""
        return -DEFLECTION_LIMIT_PERCENT <= deflection_percent <= DEFLECTION_LIMIT_PERCENT

    def is_neutral(self, deflection_percent: float) -> bool:
        """True inside the deadband (the joystick commands standstill)."""
        return -self._deadband <= deflection_percent <= self._deadband

    def velocity_m_s(self, deflection_percent: float) -> float:
        """Desired velocity in m/s, in [-v_max, v_max]; 0 inside the deadband or if invalid."""
        d = deflection_percent
        if not -DEFLECTION_LIMIT_PERCENT <= d <= DEFLECTION_LIMIT_PERCENT:
            return 0.0
        magnitude = abs(d)
        if magnitude <= self._deadband:
            return 0.0
        fraction = min(1.0, (magnitude - self._deadband) * self._scale)
        if not self._linear:
            fraction = fraction**self._exponent
        v = self._v_max * fraction
        return self._sign * (v if d > 0.0 else -v)
