"""Valve drivers' view of the four seat valves: current -> hysteresis -> first-order lag.

The solenoid current passes a play (backlash) operator of full width ``hysteresis_ma`` - the
poppet's friction makes opening and closing need different currents - and then a first-order
lag with time constant ``time_constant_s``. The lag acts on one of two quantities
(``lag_on``, config ``plant.valve_lag``):

- ``"opening"`` (the default reading): the poppet's normalised stroke xi in [0, 1] lags its
  static value, as the paper's valve model does (Eqs. 7-10 carry the opening xi; Table A1a gives
  its "valve response time" t_V). The static stroke of the played current is
  s*(I) = (I - I_open) / (I_max - I_open), extended below I_open: there the spring preload
  exceeds the solenoid force and presses the poppet onto its seat, so a closing valve seats in
  finite time (from fully open in tau * ln((1 + s0) / s0) with s0 = I_open / (I_max - I_open),
  1.16 tau for 500 / 1600 mA) instead of leaking along an exponential tail. This is the
  damping-dominated poppet c*s' = k_s (s*(I) - s) between the seat (s = 0) and the stop (s = 1).
  Reported currents are the *equivalent* currents, I_open + s (I_max - I_open) (0 mA when
  seated): the current whose static opening equals the poppet's, which is what the plant
  hands the static characteristic (ideal or measured map) with the pressure drop.
- ``"current"`` (the old reading, kept for comparison): the current itself lags before the
  static characteristic; a valve opening from 0 mA first waits for the lagged current to pass
  I_open, and closes only when it decays below I_open again.

Valve order everywhere: (PA, AT, PB, BT). Currents are mA, 0..I_max.
Real-time safe: :meth:`ValveDynamics.advance` allocates one small tuple, never raises.
"""

from __future__ import annotations

import math

VALVE_NAMES: tuple[str, str, str, str] = ("PA", "AT", "PB", "BT")
LAG_ON_OPENING = "opening"
LAG_ON_CURRENT = "current"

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


def _played_ma(played_ma: float, command_ma: float, max_current_ma: float,
               half_width_ma: float) -> float:
    """The current the poppet follows: I_max on the end stop (fully open), 0 de-energised
    (the spring seats the poppet), else the command through the hysteresis' play."""
    if command_ma >= max_current_ma:
        return max_current_ma
    if command_ma <= 0.0:
        return 0.0
    return play(played_ma, command_ma, half_width_ma)


class ValveDynamics:
    """Hysteresis and lag of four valves, stepped with piecewise-constant commanded currents.

    ``hysteresis_ma`` is the full width of the play (>= 0), ``time_constant_s`` the lag's time
    constant tau (>= 0; 0 means the lagged quantity follows the play output at once; the plant
    passes t_V / ``plant.valve_response_time_constants``). ``max_current_ma`` is I_max: the
    poppet's travel ends there. The play acts only between the end stops: a command at or above
    I_max drives the poppet onto its stop (fully open) and 0 mA lets the spring seat it (closed),
    whatever the friction, so the hysteresis never leaves a "fully open" valve short of open or
    a de-energised valve ajar. ``lag_on`` is ``"opening"`` (needs a finite I_max above
    ``opening_current_ma`` >= 0, the static characteristic's current law) or ``"current"``.
    """

    def __init__(
        self,
        hysteresis_ma: float,
        time_constant_s: float,
        max_current_ma: float = math.inf,
        opening_current_ma: float = 0.0,
        lag_on: str = LAG_ON_CURRENT,
    ) -> None:
        if hysteresis_ma < 0.0 or time_constant_s < 0.0:
            raise ValueError("hysteresis_ma and time_constant_s must be >= 0")
        if lag_on not in (LAG_ON_OPENING, LAG_ON_CURRENT):
            raise ValueError(f"lag_on = {lag_on!r}: expected 'opening' or 'current'")
        self.lag_on_opening = lag_on == LAG_ON_OPENING
        if self.lag_on_opening and not (
            0.0 <= opening_current_ma < max_current_ma and math.isfinite(max_current_ma)
        ):
            raise ValueError(
                f"a lag on the opening needs 0 <= opening_current_ma ({opening_current_ma!r}) "
                f"< max_current_ma ({max_current_ma!r}) < inf"
            )
        self.max_current_ma = max_current_ma
        self.opening_current_ma = opening_current_ma
        self._span_ma = max_current_ma - opening_current_ma
        self.half_width_ma = 0.5 * hysteresis_ma
        self.time_constant_s = time_constant_s
        self.played_ma: list[float] = [0.0, 0.0, 0.0, 0.0]  # play output, the lag's target
        self.effective_ma: list[float] = [0.0, 0.0, 0.0, 0.0]  # (equivalent) current at step end
        self.stroke: list[float] = [0.0, 0.0, 0.0, 0.0]  # poppet opening 0..1 ("opening" only)
        self._dt_s = -1.0
        self._decay = 0.0  # exp(-dt / tau)
        self._mean_weight = 0.0  # share of the start value in the step's mean

    def reset(self, currents_ma: Currents = (0.0, 0.0, 0.0, 0.0)) -> None:
        """Set the valves at rest at ``currents_ma``: play output, lag state and stroke."""
        self.played_ma = list(currents_ma)
        self.effective_ma = list(currents_ma)
        if self.lag_on_opening:
            i_open, span = self.opening_current_ma, self._span_ma
            self.stroke = [min(max((c - i_open) / span, 0.0), 1.0) for c in currents_ma]
            self.effective_ma = [self._equivalent_ma(s) for s in self.stroke]

    def _equivalent_ma(self, stroke: float) -> float:
        # The current whose static opening is this stroke; a seated poppet reads 0 mA.
        return self.opening_current_ma + stroke * self._span_ma if stroke > 0.0 else 0.0

    def _coefficients(self, dt_s: float) -> None:
        # Cached because the cycle is constant: exp() only when dt changes.
        self._dt_s = dt_s
        tau = self.time_constant_s
        if tau <= 0.0 or dt_s <= 0.0:
            self._decay = 0.0
            self._mean_weight = 0.0
            return
        self._decay = math.exp(-dt_s / tau)
        self._mean_weight = tau / dt_s * (1.0 - self._decay)

    def advance(self, dt_s: float, commanded_ma: Currents) -> Currents:
        """Advance by ``dt_s`` under constant commands; return each valve's mean effective current.

        The lag is solved exactly for the held play output, so the mean over the step is exact
        (what a linear opening law integrates to), including the moment a closing poppet seats;
        the end values stay in ``effective_ma`` (and ``stroke``). With the lag on the opening
        the returned currents are the equivalent currents of the mean stroke.
        """
        if dt_s != self._dt_s:
            self._coefficients(dt_s)
        if self.lag_on_opening:
            return self._advance_stroke(dt_s, commanded_ma)
        decay = self._decay
        weight = self._mean_weight
        half = self.half_width_ma
        i_max = self.max_current_ma
        played = self.played_ma
        effective = self.effective_ma
        means = [0.0, 0.0, 0.0, 0.0]
        for k in range(4):
            target = played[k] = _played_ma(played[k], commanded_ma[k], i_max, half)
            start = effective[k]
            effective[k] = target + (start - target) * decay
            means[k] = target + (start - target) * weight
        return (means[0], means[1], means[2], means[3])

    def _advance_stroke(self, dt_s: float, commanded_ma: Currents) -> Currents:
        """:meth:`advance` with the lag on the poppet's stroke (``lag_on = "opening"``)."""
        decay = self._decay
        weight = self._mean_weight
        tau = self.time_constant_s
        half = self.half_width_ma
        i_max = self.max_current_ma
        i_open = self.opening_current_ma
        span = self._span_ma
        inv_span = 1.0 / span
        played = self.played_ma
        stroke = self.stroke
        effective = self.effective_ma
        means = [0.0, 0.0, 0.0, 0.0]
        for k in range(4):
            target = played[k] = _played_ma(played[k], commanded_ma[k], i_max, half)
            # Static stroke of the played current; below I_open it is negative: the spring
            # preload presses the poppet onto the seat, which it reaches in finite time.
            goal = (target - i_open) * inv_span
            if goal > 1.0:
                goal = 1.0
            start = stroke[k]
            if start <= 0.0 and goal <= 0.0:
                end = 0.0  # seated and held there
                mean = 0.0
            else:
                end = goal + (start - goal) * decay
                if end >= 0.0:
                    mean = goal + (start - goal) * weight
                else:
                    # Seated within the step, at t_seat; the mean counts the open part only.
                    t_seat = tau * math.log((start - goal) / -goal) if tau > 0.0 else 0.0
                    end = 0.0
                    mean = (goal * t_seat + tau * start) / dt_s if dt_s > 0.0 else 0.0
            stroke[k] = end
            effective[k] = i_open + end * span if end > 0.0 else 0.0
            means[k] = i_open + mean * span if mean > 0.0 else 0.0
        return (means[0], means[1], means[2], means[3])
