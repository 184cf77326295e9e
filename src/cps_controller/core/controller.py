"""The control core: ``Controller.step(state, inputs) -> StepResult``, pure and deterministic.

One step, in order (each part lives in its own module):

1. supervision: supply (configured or measured), joystick, chamber sensors, external faults;
   consecutive cycles with a rejected chamber frame are counted here (supervision.py says why
   one rejection is only a flag);
2. fault memory (fallback.py): enter / leave the fault modes, auto or latched;
3. mode: SAFE (external fault, or chamber fault with policy "safe") > O (joystick stale,
   invalid or not enabled, the restart lock after a SAFE, or the first chamber frame still
   awaited at start-up within ``timeouts.chamber_first_frame_ms``: all valves closed) > FALLBACK
   (chamber fault, policy "fallback") > the Table 1 state chosen by transition management
   (transitions.py, quadrant.py);
4. currents: fully open valves I_max, the metering valve by the characteristic's inverse
   (metering.py) with ramp-in, the coupled edges of Eqs. 4-5 in FALLBACK, 0 mA for closed.
   A supply-side metering valve without pressure drop (chamber at or above p_S) gets 0 mA so
   the seat holds the load; a reversal of the valve pattern (also into, out of or within
   FALLBACK) passes one cycle with all four valves closed;
5. cross-over window per chamber, then dither (dither.py) on currents strictly inside
   (0, I_max);
6. flags and events: ``state_changed``, ``fault_raised`` / ``fault_cleared`` per bit,
   ``crossover_started`` / ``crossover_ended``. ``Inputs.external_faults`` bits that
   ``FaultFlag`` does not define force SAFE like any external fault and show as RUNTIME_FAULT.

``Outputs.load_force_n`` is NaN whenever the chamber readings are not usable (FALLBACK, and
SAFE or O during a chamber fault): there is no estimate, and 0 N would look like a real one
(the output port sends the signal's default for NaN).

Invariants, whatever the inputs (NaN, inf, negative, huge): every current is finite and in
[0, I_max]; both valves of one chamber are open together only inside a cross-over window of at
most ``crossover_ms``; no exception is raised. Same inputs, same outputs, bit for bit: the core
reads no clock, no file and no global state (time enters only as ``Inputs.cycle``).
The step is real-time safe: no allocation beyond the result tuples, no I/O, no logging; fault
bits are plain ints (core/flags.py), the force bands of a configured supply are built once.
"""

from __future__ import annotations

import math

from cps_controller.config import CpsConfig, SensorFaultPolicy
from cps_controller.core.dither import Dither
from cps_controller.core.fault_memory import update_fault_memory
from cps_controller.core.flags import (
    ALL,
    CHAMBER_E2E,
    CHAMBER_STALE,
    CROSSOVER,
    FORCE_OUT_OF_BAND,
    HYDRAULIC_PLAUSIBILITY,
    JOYSTICK_INVALID,
    JOYSTICK_STALE,
    LATCHED,
    METERING_SATURATED,
    NAMES,
    NO_PRESSURE_DROP,
    RUNTIME_FAULT,
    SENSOR_A,
    SENSOR_B,
)
from cps_controller.core.force import force_bands, load_force_n
from cps_controller.core.joystick import JoystickMap
from cps_controller.core.metering import Meter
from cps_controller.core.plausibility import LineSpec, Plausibility, valve_suspects
from cps_controller.core.quadrant import (
    AT,
    BT,
    PA,
    PB,
    STATE_TABLE,
    VALVE_NAMES,
    DpKind,
    Role,
    holds_force,
)
from cps_controller.core.state import CoreState, StepResult
from cps_controller.core.supervision import Supervisor
from cps_controller.core.transitions import TransitionManager
from cps_controller.core.types import ControlState, Event, Inputs, Outputs
from cps_controller.hydraulics.valve_map import ValveCharacteristicModel

__all__ = ["Controller"]

S = ControlState
_NORMAL = frozenset((S.O, S.I_R, S.I_F, S.II, S.III, S.IV))
_JOYSTICK_UNUSABLE = JOYSTICK_STALE | JOYSTICK_INVALID
_CHAMBER_FAULT = SENSOR_A | SENSOR_B | CHAMBER_STALE  # bits that enter the fault policy
_UNTRUSTED_A = SENSOR_A | CHAMBER_STALE
_UNTRUSTED_B = SENSOR_B | CHAMBER_STALE
_SATURATING_MAX = 1 << 30
_TABLE1_MOVING = frozenset((S.I_R, S.I_F, S.II, S.III, S.IV))
_MOVING = tuple(s in _TABLE1_MOVING for s in S)  # by state value: a tuple index, no hashing
# Last cycle's flags under which the valve pattern is not the steady one, or the load is out of
# the drive's reach: the valve-line and speed-error checks do not count then.
_EXCUSED = CROSSOVER | METERING_SATURATED | NO_PRESSURE_DROP | FORCE_OUT_OF_BAND
_NO_EVENTS: tuple[Event, ...] = ()
_NAN = math.nan
_INF = math.inf
_new_tuple = tuple.__new__


class Controller:
    """The CPS control law for one cylinder.

    Args:
        cfg: the validated parameter set (read once here; the step reads only plain floats).
        characteristic: the valves' static characteristic
            (``cycle.parts.characteristic_from_config``),
            used for all four valves.

    ``step`` is pure: it never mutates ``state`` or ``self`` and never raises on any ``Inputs``.
    """

    def __init__(self, cfg: CpsConfig, characteristic: ValveCharacteristicModel) -> None:
        self.cfg = cfg
        self.characteristic = characteristic
        self._a_p = cfg.cylinder.piston_area_m2
        self._a_r = cfg.cylinder.rod_area_m2
        self._meter = Meter(characteristic)
        self._i_max = self._meter.max_current_ma
        self._supervisor = Supervisor(cfg)
        self._joystick = JoystickMap(cfg.joystick)
        self._transitions = TransitionManager(cfg, characteristic)
        self._dither = Dither(cfg.dither, cfg.cycle.period_s, self._i_max)
        self._faults_cfg = cfg.faults
        self._neutral_at_start = cfg.faults.neutral_at_start
        self._policy_safe = cfg.faults.chamber_sensor_policy is SensorFaultPolicy.SAFE
        self._e2e_fault_cycles = cfg.faults.chamber_e2e_fault_frames
        # Cycles from the start in which a chamber frame that never came is awaited, not a fault.
        self._chamber_await_cycles = math.ceil(
            cfg.timeouts.chamber_first_frame_s / cfg.cycle.period_s - 1e-9)
        self._alpha = cfg.faults.fallback_alpha
        self._beta = cfg.faults.fallback_beta
        self._v_fallback = cfg.faults.fallback_max_velocity_mm_s * 1e-3
        self._ramp_cycles = self._transitions.ramp_cycles
        self._ramp_step = 1.0 / self._ramp_cycles if self._ramp_cycles > 0 else 1.0
        self._xo_cycles = self._transitions.crossover_cycles
        self._period_s = cfg.cycle.period_s
        self._specs = STATE_TABLE
        f = cfg.faults
        self._p_lo = f.pressure_min_bar * 1e5
        self._p_hi = f.pressure_max_bar * 1e5
        self._spike_filter = f.spike_filter
        self._frozen_cycles = max(1, math.ceil(f.frozen_reading_ms * 1e-3 / self._period_s
                                               - 1e-9))
        self._frozen_excitation_m_s = f.frozen_excitation_mm_s * 1e-3
        self._frozen_band_pa = f.frozen_line_band_bar * 1e5
        self._plaus = Plausibility(cfg, characteristic)
        self._plaus_enabled = self._plaus.enabled
        # The configured supply is what the step uses unless a plausible measured one is
        # configured: its force bands are built once, not every cycle.
        self._fixed_supply_pa = cfg.supply.supply_pressure_pa
        self._fixed_tank_pa = cfg.supply.tank_pressure_pa
        self._fixed_bands = force_bands(
            self._fixed_supply_pa, self._fixed_tank_pa, self._a_p, self._a_r
        )

    # --- introspection for the shell and tests ---------------------------------------------

    @property
    def transitions(self) -> TransitionManager:
        """The transition manager (cycle counts of dwell, cross-over and ramp)."""
        return self._transitions

    @property
    def crossover_cycles(self) -> int:
        """Longest run of cycles in which both valves of a chamber may be open (0: never)."""
        return self._xo_cycles

    @property
    def dither(self) -> Dither:
        return self._dither

    def initial_state(self) -> CoreState:
        """Standstill, all valves closed, no fault memory, restart lock set.

        The lock means a controller that powers up (or is restarted by systemd) while the
        joystick is deflected does not move the drive: it waits in O, flagging LATCHED, until a
        valid joystick frame shows neutral - the usual machine-safety rule for start-up
        (``faults.neutral_at_start``, on by default).
        """
        return CoreState(restart_lock=self._neutral_at_start)

    # --- the cycle -------------------------------------------------------------------------

    def step(self, state: CoreState, inputs: Inputs) -> StepResult:
        """One control cycle. Real-time safe; never raises for any ``inputs``."""
        cycle = inputs.cycle
        sup = self._supervisor
        supply = sup.supply(inputs)
        p_s = supply.supply_pa
        p_t = supply.tank_pa
        jflags = sup.joystick_flags(inputs)
        joystick_usable = not jflags & _JOYSTICK_UNUSABLE
        cflags = sup.chamber_flags(inputs)
        # A rejected chamber frame only flags (the port keeps the last accepted values, their
        # age bounded by staleness); a run of them marks both sensors of that frame faulty.
        e2e_run = 0
        if cflags & CHAMBER_E2E:
            e2e_run = state.chamber_e2e_run + 1
            if e2e_run >= self._e2e_fault_cycles:
                e2e_run = self._e2e_fault_cycles
                cflags |= SENSOR_A | SENSOR_B
        # Start-up: transducers may boot later than the controller. Until the first chamber
        # frame arrives (within timeouts.chamber_first_frame_ms) the readings are awaited, not
        # faulty: the drive waits in O with CHAMBER_STALE shown, and the fault policy is not
        # entered (its FALLBACK would outlast the sensors' arrival by recovery_cycles). A frame
        # that arrived but was rejected is not awaited; nor is one that never comes in time.
        awaiting_chamber = (
            cycle < self._chamber_await_cycles
            and inputs.chamber_age_s == _INF
            and not cflags & CHAMBER_E2E
        )
        if awaiting_chamber:
            cflags = CHAMBER_STALE
        deflection = inputs.deflection_percent
        enable_now = joystick_usable and bool(inputs.enable)
        enable_prev = bool(inputs.enable) if joystick_usable else state.enable_prev
        neutral = joystick_usable and self._joystick.is_neutral(deflection)
        v_cmd = self._joystick.velocity_m_s(deflection) if enable_now else 0.0

        # Spike filter and frozen-reading detector on the raw readings (supervision has
        # judged each raw reading's range already; only in-range readings enter the history).
        previous = state.state
        p_a = raw_a = inputs.pressure_a_pa
        p_b = raw_b = inputs.pressure_b_pa
        h_a1 = state.hist_a1_pa
        h_a2 = state.hist_a2_pa
        h_b1 = state.hist_b1_pa
        h_b2 = state.hist_b2_pa
        fz_a_vd, fz_a_state, fz_a_run = state.frozen_a_vd, state.frozen_a_state, state.frozen_a_run
        fz_b_vd, fz_b_state, fz_b_run = state.frozen_b_vd, state.frozen_b_state, state.frozen_b_run
        lo = self._p_lo
        hi = self._p_hi
        fresh = inputs.chamber_age_s < self._period_s  # a frame new since the last cycle
        if lo <= raw_a <= hi:
            if raw_a != h_a1:
                if fresh:
                    fz_a_run = 0
                    fz_a_vd = v_cmd
                    fz_a_state = previous
            elif fresh and _MOVING[previous] and fz_a_run < self._frozen_cycles and (
                previous != fz_a_state or abs(v_cmd - fz_a_vd) >= self._frozen_excitation_m_s
            ) and abs(raw_a - p_t) > self._frozen_band_pa and abs(raw_a - p_s) > (
                self._frozen_band_pa
            ):
                fz_a_run += 1
            if h_a2 == h_a2 and self._spike_filter:  # two earlier readings (NaN: not yet)
                # median of three by comparisons (min/max calls cost more than the rest)
                low, high = (h_a1, raw_a) if raw_a > h_a1 else (raw_a, h_a1)
                p_a = low if h_a2 < low else (high if h_a2 > high else h_a2)
            h_a2 = h_a1
            h_a1 = raw_a
        if lo <= raw_b <= hi:
            if raw_b != h_b1:
                if fresh:
                    fz_b_run = 0
                    fz_b_vd = v_cmd
                    fz_b_state = previous
            elif fresh and _MOVING[previous] and fz_b_run < self._frozen_cycles and (
                previous != fz_b_state or abs(v_cmd - fz_b_vd) >= self._frozen_excitation_m_s
            ) and abs(raw_b - p_t) > self._frozen_band_pa and abs(raw_b - p_s) > (
                self._frozen_band_pa
            ):
                fz_b_run += 1
            if h_b2 == h_b2 and self._spike_filter:
                # median of three by comparisons (min/max calls cost more than the rest)
                low, high = (h_b1, raw_b) if raw_b > h_b1 else (raw_b, h_b1)
                p_b = low if h_b2 < low else (high if h_b2 > high else h_b2)
            h_b2 = h_b1
            h_b1 = raw_b
        if fz_a_run >= self._frozen_cycles:
            cflags |= SENSOR_A
        if fz_b_run >= self._frozen_cycles:
            cflags |= SENSOR_B

        chamber_fault = (cflags & _CHAMBER_FAULT) != 0 and not awaiting_chamber
        try:
            external = int(inputs.external_faults)
        except (TypeError, ValueError, OverflowError):  # a shell bug must not stop the cycle
            external = RUNTIME_FAULT
        external_active = external != 0
        flags = supply.flags | jflags | cflags
        if external_active:
            flags |= external & ALL
            if external & ~ALL:  # a bit FaultFlag does not define: show it as a runtime fault
                flags |= RUNTIME_FAULT

        # Hydraulic plausibility (plausibility.py), judged on last cycle's valve pattern.
        plaus = self._plaus
        latched = state.plausibility_latched
        if latched and neutral:
            latched = False
        valve_run = 0
        against_m = error_m = 0.0
        v_ref = state.velocity_ref_m_s
        events: list[Event] | None = None
        if self._plaus_enabled and not latched:
            trip = ""
            settled = (
                state.dwell_cycles >= plaus.settle_cycles and not state.fault_flags & _EXCUSED
            )
            line = plaus.line_of_state[previous] if settled and not chamber_fault else None
            deviation_pa = 0.0
            if line is not None:
                deviation_pa = (p_a if line.chamber_a else p_b) - (
                    p_s if line.supply_line else p_t)
                if abs(deviation_pa) - line.loss_coeff_pa_s2_m2 * v_ref * v_ref > (
                    plaus.valve_threshold_pa
                ):
                    valve_run = state.valve_run + 1
                    if valve_run >= plaus.valve_persist_cycles:
                        trip = "valve_line"
            if inputs.position_age_s <= plaus.position_timeout_s:
                v = inputs.velocity_m_s
                d = state.direction
                if d != 0:
                    against_m = state.against_m + (-v * d - plaus.against_allowance_m_s) * (
                        self._period_s)
                    if not against_m > 0.0:  # also NaN
                        against_m = 0.0
                    elif against_m > plaus.against_travel_m and not trip:
                        trip = "motion_against"
                if line is not None and (
                    plaus.position_min_m < inputs.position_m < plaus.position_max_m
                ):
                    speed_ref = abs(v_ref)
                    error_m = state.error_m + (
                        abs(v - v_ref) - plaus.error_abs_m_s - plaus.error_rel * speed_ref
                    ) * self._period_s
                    if not error_m > 0.0:
                        error_m = 0.0
                    elif error_m > plaus.error_travel_m and not trip:
                        vd = v * d
                        trip = ("motion_against" if vd < -plaus.against_allowance_m_s else
                                "motion_overspeed" if vd > speed_ref else "motion_stall")
            if trip:
                latched = True
                events = [self._plausibility_event(cycle, trip, previous, line, deviation_pa,
                                                   inputs, v_ref)]
                valve_run = 0
                against_m = error_m = 0.0

        if state.sensor_fault or chamber_fault or external_active or state.external_latched:
            memory = update_fault_memory(
                self._faults_cfg,
                state.sensor_fault,
                state.good_run,
                state.external_latched,
                chamber_fault,
                cflags == 0,
                external_active,
                enable_now and not state.enable_prev,
                neutral,
            )
            sensor_fault = memory.sensor_fault
            good_run = memory.good_run
            external_latched = memory.external_latched
            if memory.latched:
                flags |= LATCHED
        else:  # the common case: no fault memory to advance
            sensor_fault = external_latched = False
            good_run = 0
        v_d = v_cmd

        force = _NAN
        if not chamber_fault:
            force = load_force_n(p_a, p_b, self._a_p, self._a_r)

        saturated = False
        no_dp = False
        metering = 0.0
        meter_valve = -1
        direction = 0
        c_pa = c_at = c_pb = c_bt = 0.0
        restart_lock = state.restart_lock
        if external_active or external_latched or (sensor_fault and self._policy_safe) or latched:
            new = S.SAFE
            v_d = 0.0
            restart_lock = True
            if latched:
                flags |= HYDRAULIC_PLAUSIBILITY | LATCHED
        else:
            if restart_lock:
                # After a SAFE nothing moves until the operator has let go of the joystick.
                if neutral:
                    restart_lock = False
                else:
                    flags |= LATCHED
            if restart_lock or not enable_now or awaiting_chamber:
                new = S.O
            elif sensor_fault:
                new = S.FALLBACK
                v_d = max(-self._v_fallback, min(self._v_fallback, v_d))
                if v_d != 0.0:
                    direction = 1 if v_d > 0.0 else -1
                    if state.direction == -direction:
                        direction = 0  # reversal: one cycle with every valve closed
                    else:
                        c_pa, c_at, c_pb, c_bt, metering, meter_valve, saturated, no_dp = (
                            self._fallback_currents(state, p_a, p_b, cflags, v_d, p_s, p_t)
                        )
            else:
                bands = (
                    self._fixed_bands
                    if p_s == self._fixed_supply_pa and p_t == self._fixed_tank_pa
                    else force_bands(p_s, p_t, self._a_p, self._a_r)
                )
                normal_prev = previous if previous in _NORMAL else S.O
                new = self._transitions.select(
                    normal_prev,
                    state.dwell_cycles if previous is normal_prev else 0,
                    v_d,
                    force,
                    bands,
                    state.saturated,
                    state.no_pressure_drop,
                )
                if new is not S.O:
                    spec = self._specs[new]
                    direction = spec.direction
                    if state.direction == -direction:
                        # A reversal the state machine could not see (out of FALLBACK): one
                        # cycle of O with every valve closed, as between Table 1 states.
                        new = S.O
                        direction = 0
                    else:
                        roles = spec.roles
                        meter_valve = spec.metering_valve
                        kind = spec.dp_kind
                        supply_side = False
                        if kind is DpKind.SUPPLY_TO_A:
                            dp = p_s - p_a
                            supply_side = True
                        elif kind is DpKind.A_TO_TANK:
                            dp = p_a - p_t
                        elif kind is DpKind.SUPPLY_TO_B:
                            dp = p_s - p_b
                            supply_side = True
                        else:
                            dp = p_b - p_t
                        area = self._a_p if spec.piston_side else self._a_r
                        m = self._meter.meter(abs(v_d) * area, dp, supply_side)
                        saturated = m.saturated
                        no_dp = m.no_pressure_drop
                        if no_dp and supply_side:
                            # Chamber at or above supply: opening would push oil back into
                            # the supply. Closed at once (no ramp): the seat holds the load.
                            xi = 0.0
                            flags |= FORCE_OUT_OF_BAND
                        else:
                            xi = self._ramp(state, meter_valve, m.opening)
                        metering = xi
                        i_max = self._i_max
                        meter_ma = self._meter.current_ma(xi)
                        c_pa = (
                            meter_ma
                            if meter_valve == PA
                            else (i_max if roles[PA] is Role.OPEN else 0.0)
                        )
                        c_at = (
                            meter_ma
                            if meter_valve == AT
                            else (i_max if roles[AT] is Role.OPEN else 0.0)
                        )
                        c_pb = (
                            meter_ma
                            if meter_valve == PB
                            else (i_max if roles[PB] is Role.OPEN else 0.0)
                        )
                        c_bt = (
                            meter_ma
                            if meter_valve == BT
                            else (i_max if roles[BT] is Role.OPEN else 0.0)
                        )
                        if not holds_force(new, force, bands):
                            flags |= FORCE_OUT_OF_BAND
        if saturated:
            flags |= METERING_SATURATED
        if no_dp:
            flags |= NO_PRESSURE_DROP

        # Cross-over windows, per chamber. A window can only start where a chamber's open
        # valve closes while its partner opens; elsewhere the call is skipped (same result).
        prev_ma = state.currents_ma
        xo_a_valve, xo_a_left = state.crossover_valve_a, state.crossover_left_a
        xo_b_valve, xo_b_left = state.crossover_valve_b, state.crossover_left_b
        n_xo = self._xo_cycles
        ev_a = ev_b = None
        if xo_a_valve >= 0 or (
            n_xo > 0
            and (
                (c_pa == 0.0 and c_at > 0.0 and prev_ma[PA] > 0.0)
                or (c_at == 0.0 and c_pa > 0.0 and prev_ma[AT] > 0.0)
            )
        ):
            c_pa, c_at, xo_a_valve, xo_a_left, ev_a = self._crossover(
                "A", PA, AT, c_pa, c_at, prev_ma[PA], prev_ma[AT], xo_a_valve, xo_a_left, cycle
            )
        if xo_b_valve >= 0 or (
            n_xo > 0
            and (
                (c_pb == 0.0 and c_bt > 0.0 and prev_ma[PB] > 0.0)
                or (c_bt == 0.0 and c_pb > 0.0 and prev_ma[BT] > 0.0)
            )
        ):
            c_pb, c_bt, xo_b_valve, xo_b_left, ev_b = self._crossover(
                "B", PB, BT, c_pb, c_bt, prev_ma[PB], prev_ma[BT], xo_b_valve, xo_b_left, cycle
            )
        if xo_a_valve >= 0 or xo_b_valve >= 0:
            flags |= CROSSOVER
        if ev_a is not None or ev_b is not None:
            if events is None:
                events = []
            events.extend(e for e in (ev_a, ev_b) if e is not None)

        # Dither only acts strictly inside (0, I_max); most currents are 0 or I_max.
        dither = self._dither
        i_max = self._i_max
        outputs: Outputs = _new_tuple(Outputs, (
            dither.apply(c_pa, cycle) if 0.0 < c_pa < i_max else c_pa,
            dither.apply(c_at, cycle) if 0.0 < c_at < i_max else c_at,
            dither.apply(c_pb, cycle) if 0.0 < c_pb < i_max else c_pb,
            dither.apply(c_bt, cycle) if 0.0 < c_bt < i_max else c_bt,
            new,
            flags,
            force,
            metering,
            v_d,
        ))

        if new is not previous:
            if events is None:
                events = []
            events.insert(
                0,
                Event(
                    cycle,
                    "state_changed",
                    {
                        "from_state": previous.name,
                        "to_state": new.name,
                        "load_force_n": force,
                        "velocity_desired_m_s": v_d,
                        "dwell_cycles": state.dwell_cycles,
                    },
                ),
            )
        changed = flags ^ state.fault_flags
        if changed:
            if events is None:
                events = []
            for bit, name in NAMES.items():
                if changed & bit:
                    event_kind = "fault_raised" if flags & bit else "fault_cleared"
                    events.append(Event(cycle, event_kind, {"fault": name, "fault_flags": flags}))

        dwell = state.dwell_cycles + 1 if new is previous else 0
        ramp = state.ramp_cycles + 1 if meter_valve == state.meter_valve else 0
        # Positional, through tuple.__new__ (field order of CoreState): the NamedTuple's own
        # __new__ is a Python function whose call costs about as much as the fields it copies.
        next_state: CoreState = _new_tuple(CoreState, (
            new,
            dwell if dwell < _SATURATING_MAX else _SATURATING_MAX,
            meter_valve,
            ramp if ramp < _SATURATING_MAX else _SATURATING_MAX,
            saturated,
            no_dp,
            flags,
            sensor_fault,
            good_run,
            external_latched,
            enable_prev,
            (c_pa, c_at, c_pb, c_bt),
            xo_a_valve,
            xo_a_left,
            xo_b_valve,
            xo_b_left,
            e2e_run,
            restart_lock,
            direction,
            h_a1,
            h_a2,
            h_b1,
            h_b2,
            fz_a_vd,
            fz_a_state,
            fz_a_run,
            fz_b_vd,
            fz_b_state,
            fz_b_run,
            valve_run,
            against_m,
            error_m,
            v_ref + plaus.lag_gain * (v_d - v_ref),
            latched,
        ))
        result: StepResult = _new_tuple(
            StepResult, (next_state, outputs, _NO_EVENTS if events is None else tuple(events)))
        return result

    # --- helpers (real-time safe) ----------------------------------------------------------

    def _fallback_currents(
        self,
        state: CoreState,
        p_a: float,
        p_b: float,
        cflags: int,
        v_d: float,
        p_s: float,
        p_t: float,
    ) -> tuple[float, float, float, float, float, int, bool, bool]:
        """Coupled edges of Eqs. 4-5 for ``v_d`` != 0 (fallback.py has the design).

        Returns (PA, AT, PB, BT currents in mA, metering xi, metering valve, saturated,
        inlet held for lack of pressure drop).
        """
        meter = self._meter
        dp_ref = p_s - p_t
        extend = v_d > 0.0
        if extend:
            meter_valve = BT
            m = meter.meter(self._a_r * v_d, dp_ref, False)
            # The inlet PA would feed a chamber its own (trusted) sensor reads at or above p_S.
            inlet_blocked = not cflags & _UNTRUSTED_A and not p_a < p_s
        else:
            meter_valve = AT
            m = meter.meter(-self._a_p * v_d, dp_ref, False)
            inlet_blocked = not cflags & _UNTRUSTED_B and not p_b < p_s
        xi = self._ramp(state, meter_valve, m.opening)
        ref_ma = meter.current_ma(xi)
        follower_ma = 0.0
        if not inlet_blocked:
            follower_ma = meter.current_ma(min(1.0, (self._alpha if extend else self._beta) * xi))
        if extend:
            return follower_ma, 0.0, 0.0, ref_ma, xi, meter_valve, m.saturated, inlet_blocked
        return 0.0, ref_ma, follower_ma, 0.0, xi, meter_valve, m.saturated, inlet_blocked

    def _plausibility_event(
        self,
        cycle: int,
        check: str,
        previous: ControlState,
        line: LineSpec | None,
        deviation_pa: float,
        inputs: Inputs,
        v_ref: float,
    ) -> Event:
        """The ``plausibility_fault`` event: which check, in which state, what is suspect."""
        fields: dict[str, object] = {"check": check, "state": previous.name,
                                     "velocity_ref_m_s": v_ref}
        if check == "valve_line" and line is not None:
            fields["chamber"] = "A" if line.chamber_a else "B"
            fields["open_valve"] = VALVE_NAMES[line.open_valve]
            fields["deviation_pa"] = deviation_pa
            fields["suspects"] = valve_suspects(line, deviation_pa)
        else:
            fields["velocity_m_s"] = inputs.velocity_m_s
            spec = self._specs.get(previous)
            meter = VALVE_NAMES[spec.metering_valve] if spec and spec.metering_valve >= 0 else ""
            if check == "motion_against":
                fields["suspects"] = [f"a closed valve stuck open or leaking ({meter} metering)",
                                      "a chamber sensor misleading the choice of state"]
            elif check == "motion_overspeed":
                fields["suspects"] = [f"metering valve {meter} stuck open",
                                      "a leak into the metering chamber"]
            else:
                fields["suspects"] = [f"metering valve {meter} stuck closed",
                                      "a load the core does not see"]
        return Event(cycle, "plausibility_fault", fields)

    def _ramp(self, state: CoreState, valve: int, target: float) -> float:
        """Rate-limit a valve that has just taken the metering role (ramp-in)."""
        ramp_cycles = self._ramp_cycles
        if ramp_cycles <= 0:
            return target
        elapsed = state.ramp_cycles + 1 if valve == state.meter_valve else 0
        if elapsed >= ramp_cycles:
            return target
        prev_xi = self._meter.opening(state.currents_ma[valve])
        step = self._ramp_step
        if target > prev_xi + step:
            return prev_xi + step
        if target < prev_xi - step:
            return prev_xi - step
        return target

    def _crossover(
        self,
        chamber: str,
        first: int,
        second: int,
        c_first: float,
        c_second: float,
        prev_first: float,
        prev_second: float,
        held: int,
        left: int,
        cycle: int,
    ) -> tuple[float, float, int, int, Event | None]:
        """Hold the old valve of a chamber open while its partner takes over (bounded)."""
        if held >= 0:
            if left > 0:
                if held == first and c_first == 0.0 and c_second > 0.0:
                    return prev_first, c_second, held, left - 1, None
                if held == second and c_second == 0.0 and c_first > 0.0:
                    return c_first, prev_second, held, left - 1, None
            return (
                c_first,
                c_second,
                -1,
                0,
                Event(
                    cycle,
                    "crossover_ended",
                    {"chamber": chamber, "held_valve": VALVE_NAMES[held], "completed": left == 0},
                ),
            )
        n = self._xo_cycles
        if n <= 0:
            return c_first, c_second, -1, 0, None
        if prev_first > 0.0 and prev_second == 0.0 and c_first == 0.0 and c_second > 0.0:
            held, c_first = first, prev_first
        elif prev_second > 0.0 and prev_first == 0.0 and c_second == 0.0 and c_first > 0.0:
            held, c_second = second, prev_second
        else:
            return c_first, c_second, -1, 0, None
        other = second if held == first else first
        return (
            c_first,
            c_second,
            held,
            n - 1,
            Event(
                cycle,
                "crossover_started",
                {
                    "chamber": chamber,
                    "held_valve": VALVE_NAMES[held],
                    "opening_valve": VALVE_NAMES[other],
                    "window_cycles": n,
                    "window_s": n * self._period_s,
                },
            ),
        )
