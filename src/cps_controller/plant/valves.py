"""Valve drivers' view of the four seat valves: current -> hysteresis -> first-order lag.

The solenoid current passes a play (backlash) operator of full width ``hysteresis_ma`` - the
poppet's friction makes opening and closing need different currents - and then a first-order
lag with time constant ``response_time_s`` (t_V). The static characteristic (current and
pressure drop to flow) is applied by :mod:`cps_controller.plant.model`.

Valve order everywhere: (PA, AT, PB, BT). Currents are mA, 0..I_max.
Real-time safe: :meth:`ValveDynamics.advance` allocates one small tuple, never raises.
"""

from __future__ import annotations

import math

VALVE_NAMES: tuple[str, str, str, str] = ("PA", "AT", "PB", "BT")

Currents = tuple[float, float, float, float]


def play(output_ma: float, input_ma: float, half_width_ma: float) -> float:
    """Play (backlash) operator: the output follows the input only outside a band of +-half_width.

    A zero-mean dither of amplitude above ``half_width_ma`` keeps the output oscillating about
    the input's mean, which is why dither removes the hysteresis on average.
    """
    if input_ma > output_ma + half_width_ma:
        return input_ma - half_width_ma
    if input_ma < output_ma - half_width_ma:
        return input_ma + half_width_ma
    return output_ma


class ValveDynamics:
    """Hysteresis and lag of four valves, stepped with piecewise-constant commanded currents.

    ``hysteresis_ma`` is the full width of the play (>= 0), ``response_time_s`` the lag's time
    constant (>= 0; 0 means the effective current follows the play output at once).
    ``max_current_ma`` is I_max: the poppet's travel ends there. The play acts only between the
    end stops: a command at or above I_max drives the poppet onto its stop (fully open) and
    0 mA lets the spring seat it (closed), whatever the friction, so the hysteresis never leaves
    a "fully open" valve short of open or a de-energised valve ajar.
    """

    def __init__(
        self, hysteresis_ma: float, response_time_s: float, max_current_ma: float = math.inf
    ) -> None:
        if hysteresis_ma < 0.0 or response_time_s < 0.0:
            raise ValueError("hysteresis_ma and response_time_s must be >= 0")
        self.max_current_ma = max_current_ma
        self.half_width_ma = 0.5 * hysteresis_ma
        self.response_time_s = response_time_s
        self.played_ma: list[float] = [0.0, 0.0, 0.0, 0.0]  # play output, the lag's target
        self.effective_ma: list[float] = [0.0, 0.0, 0.0, 0.0]  # lag state at the step's end
        self._dt_s = -1.0
        self._decay = 0.0  # exp(-dt / t_V)
        self._mean_weight = 0.0  # share of the start value in the step's mean

    def reset(self, currents_ma: Currents = (0.0, 0.0, 0.0, 0.0)) -> None:
        """Set both play output and lag state to ``currents_ma`` (a valve at rest)."""
        self.played_ma = list(currents_ma)
        self.effective_ma = list(currents_ma)

    def _coefficients(self, dt_s: float) -> None:
        # Cached because the cycle is constant: exp() only when dt changes.
        self._dt_s = dt_s
        tau = self.response_time_s
        if tau <= 0.0 or dt_s <= 0.0:
            self._decay = 0.0
            self._mean_weight = 0.0
            return
        self._decay = math.exp(-dt_s / tau)
        self._mean_weight = tau / dt_s * (1.0 - self._decay)

    def advance(self, dt_s: float, commanded_ma: Currents) -> Currents:
        """Advance by ``dt_s`` under constant commands; return each valve's mean effective current.

        The lag is solved exactly for the held play output, so the mean over the step is exact
        (what a linear opening law integrates to); the end values stay in ``effective_ma``.
        """
        if dt_s != self._dt_s:
            self._coefficients(dt_s)
        decay = self._decay
        weight = self._mean_weight
        half = self.half_width_ma
        i_max = self.max_current_ma
        played = self.played_ma
        effective = self.effective_ma
        means = [0.0, 0.0, 0.0, 0.0]
        for k in range(4):
            command = commanded_ma[k]
            if command >= i_max:
                target = i_max  # on the end stop: fully open
            elif command <= 0.0:
                target = 0.0  # de-energised: the spring seats the poppet
            else:
                target = play(played[k], command, half)
            played[k] = target
            start = effective[k]
            effective[k] = target + (start - target) * decay
            means[k] = target + (start - target) * weight
        return (means[0], means[1], means[2], means[3])
