"""The control core: ``Controller.step(state, inputs) -> StepResult``, pure and deterministic.

One step, in order (each part lives in its own module):

1. supervision: supply (configured or measured), joystick, chamber sensors, external faults;
2. fault memory (fallback.py): enter / leave the fault modes, auto or latched;
3. mode: SAFE (external fault, or chamber fault with policy "safe") > O (joystick stale,
   invalid or not enabled: all valves closed) > FALLBACK (chamber fault, policy "fallback") >
   the Table 1 state chosen by transition management (transitions.py, quadrant.py);
4. currents: fully open valves I_max, the metering valve by the characteristic's inverse
   (metering.py) with ramp-in, the coupled edges of Eqs. 4-5 in FALLBACK, 0 mA for closed;
5. cross-over window per chamber, then dither (dither.py) on currents strictly inside
   (0, I_max);
6. flags and events: ``state_changed``, ``fault_raised`` / ``fault_cleared`` per bit,
   ``crossover_started`` / ``crossover_ended``.

Invariants, whatever the inputs (NaN, inf, negative, huge): every current is finite and in
[0, I_max]; both valves of one chamber are open together only inside a cross-over window of at
most ``crossover_ms``; no exception is raised. Same inputs, same outputs, bit for bit: the core
reads no clock, no file and no global state (time enters only as ``Inputs.cycle``).
The step is real-time safe: no allocation beyond the result tuples, no I/O, no logging.
"""

from __future__ import annotations

from cps_controller.config import CpsConfig, SensorFaultPolicy
from cps_controller.core.dither import Dither
from cps_controller.core.fallback import update_fault_memory
from cps_controller.core.force import force_bands
from cps_controller.core.joystick import JoystickMap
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
from cps_controller.core.types import ControlState, Event, FaultFlag, Inputs, Outputs
from cps_controller.valvemap import ValveCharacteristicModel

__all__ = ["Controller"]

S = ControlState
_NORMAL = frozenset((S.O, S.I_R, S.I_F, S.II, S.III, S.IV))
_ALL_FLAGS = 0
for _flag in FaultFlag:
    _ALL_FLAGS |= int(_flag)
_FLAG_NAMES = {int(f): str(f.name).lower() for f in FaultFlag if f.value}
_JOYSTICK_UNUSABLE = FaultFlag.JOYSTICK_STALE | FaultFlag.JOYSTICK_INVALID
_SATURATING_MAX = 1 << 30
_NO_EVENTS: tuple[Event, ...] = ()


class Controller:
    """The CPS control law for one cylinder.

    Args:
        cfg: the validated parameter set (read once here; the step reads only plain floats).
        characteristic: the valves' static characteristic
            (``valvemap_io.characteristic_from_config``),
            used for all four valves.

    ``step`` is pure: it never mutates ``state`` or ``self`` and never raises on any ``Inputs``.
    """

    def __init__(self, cfg: CpsConfig, characteristic: ValveCharacteristicModel) -> None:
        self.cfg = cfg
        self.characteristic = characteristic
        self._a_p = cfg.cylinder.piston_area_m2
        self._a_r = cfg.cylinder.rod_area_m2
        self._i_open = float(characteristic.opening_current_ma)
        self._i_max = float(characteristic.max_current_ma)
        self._span = self._i_max - self._i_open
        self._supervisor = Supervisor(cfg)
        self._joystick = JoystickMap(cfg.joystick)
        self._transitions = TransitionManager(cfg, characteristic)
        self._dither = Dither(cfg.dither, cfg.cycle.period_s, self._i_max)
        self._faults_cfg = cfg.faults
        self._policy_safe = cfg.faults.chamber_sensor_policy is SensorFaultPolicy.SAFE
        self._alpha = cfg.faults.fallback_alpha
        self._beta = cfg.faults.fallback_beta
        self._v_fallback = cfg.faults.fallback_max_velocity_mm_s * 1e-3
        self._ramp_cycles = self._transitions.ramp_cycles
        self._ramp_step = 1.0 / self._ramp_cycles if self._ramp_cycles > 0 else 1.0
        self._xo_cycles = self._transitions.crossover_cycles
        self._period_s = cfg.cycle.period_s
        self._specs = STATE_TABLE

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
        """Standstill, all valves closed, no fault memory."""
        return CoreState()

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
        cflags = sup.chamber_flags(inputs, p_s)
        chamber_ok = cflags == 0
        try:
            external = int(inputs.external_faults)
        except (TypeError, ValueError, OverflowError):  # a shell bug must not stop the cycle
            external = FaultFlag.BUS_ERROR
        external_active = external != 0
        flags = supply.flags | jflags | cflags | (external & _ALL_FLAGS)

        deflection = inputs.deflection_percent
        enable_now = joystick_usable and bool(inputs.enable)
        enable_prev = bool(inputs.enable) if joystick_usable else state.enable_prev
        pressed = joystick_usable and enable_now and not state.enable_prev
        neutral = joystick_usable and self._joystick.is_neutral(deflection)
        memory = update_fault_memory(
            self._faults_cfg,
            state.sensor_fault,
            state.good_run,
            state.external_latched,
            chamber_ok,
            external_active,
            pressed,
            neutral,
        )
        if memory.latched:
            flags |= FaultFlag.LATCHED
        v_d = self._joystick.velocity_m_s(deflection) if enable_now else 0.0

        previous = state.state
        force = 0.0
        if chamber_ok:
            force = inputs.pressure_a_pa * self._a_p - inputs.pressure_b_pa * self._a_r

        saturated = False
        no_dp = False
        metering = 0.0
        meter_valve = -1
        c_pa = c_at = c_pb = c_bt = 0.0
        if (
            external_active
            or memory.external_latched
            or (memory.sensor_fault and self._policy_safe)
        ):
            new = S.SAFE
            v_d = 0.0
        elif not enable_now:
            new = S.O
        elif memory.sensor_fault:
            new = S.FALLBACK
            v_d = max(-self._v_fallback, min(self._v_fallback, v_d))
            if v_d != 0.0:
                dp_ref = p_s - p_t
                if v_d > 0.0:
                    meter_valve = BT
                    m = self._meter(self._a_r * v_d, dp_ref)
                else:
                    meter_valve = AT
                    m = self._meter(-self._a_p * v_d, dp_ref)
                saturated = m[2]
                no_dp = m[3]
                xi = self._ramp(state, meter_valve, m[1])
                metering = xi
                ref_ma = self._current(xi)
                follower_ma = self._current(
                    min(1.0, (self._alpha if v_d > 0.0 else self._beta) * xi)
                )
                if v_d > 0.0:
                    c_bt, c_pa = ref_ma, follower_ma
                else:
                    c_at, c_pb = ref_ma, follower_ma
        else:
            bands = force_bands(p_s, p_t, self._a_p, self._a_r)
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
                roles = spec.roles
                meter_valve = spec.metering_valve
                kind = spec.dp_kind
                p_a = inputs.pressure_a_pa
                p_b = inputs.pressure_b_pa
                if kind is DpKind.SUPPLY_TO_A:
                    dp = p_s - p_a
                elif kind is DpKind.A_TO_TANK:
                    dp = p_a - p_t
                elif kind is DpKind.SUPPLY_TO_B:
                    dp = p_s - p_b
                else:
                    dp = p_b - p_t
                area = self._a_p if spec.piston_side else self._a_r
                m = self._meter(abs(v_d) * area, dp)
                saturated = m[2]
                no_dp = m[3]
                xi = self._ramp(state, meter_valve, m[1])
                metering = xi
                i_max = self._i_max
                meter_ma = self._current(xi)
                c_pa = meter_ma if meter_valve == PA else (i_max if roles[PA] is Role.OPEN else 0.0)
                c_at = meter_ma if meter_valve == AT else (i_max if roles[AT] is Role.OPEN else 0.0)
                c_pb = meter_ma if meter_valve == PB else (i_max if roles[PB] is Role.OPEN else 0.0)
                c_bt = meter_ma if meter_valve == BT else (i_max if roles[BT] is Role.OPEN else 0.0)
                if not holds_force(new, force, bands):
                    flags |= FaultFlag.FORCE_OUT_OF_BAND
        if saturated:
            flags |= FaultFlag.METERING_SATURATED
        if no_dp:
            flags |= FaultFlag.NO_PRESSURE_DROP

        # Cross-over windows, per chamber.
        events: list[Event] | None = None
        prev_ma = state.currents_ma
        xo_a_valve, xo_a_left = state.crossover_valve_a, state.crossover_left_a
        xo_b_valve, xo_b_left = state.crossover_valve_b, state.crossover_left_b
        if self._xo_cycles > 0 or xo_a_valve >= 0 or xo_b_valve >= 0:
            c_pa, c_at, xo_a_valve, xo_a_left, ev_a = self._crossover(
                "A", PA, AT, c_pa, c_at, prev_ma[PA], prev_ma[AT], xo_a_valve, xo_a_left, cycle
            )
            c_pb, c_bt, xo_b_valve, xo_b_left, ev_b = self._crossover(
                "B", PB, BT, c_pb, c_bt, prev_ma[PB], prev_ma[BT], xo_b_valve, xo_b_left, cycle
            )
            if xo_a_valve >= 0 or xo_b_valve >= 0:
                flags |= FaultFlag.CROSSOVER
            if ev_a is not None or ev_b is not None:
                events = [e for e in (ev_a, ev_b) if e is not None]

        dither = self._dither
        outputs = Outputs(
            current_pa_ma=dither.apply(c_pa, cycle),
            current_at_ma=dither.apply(c_at, cycle),
            current_pb_ma=dither.apply(c_pb, cycle),
            current_bt_ma=dither.apply(c_bt, cycle),
            state=new,
            fault_flags=flags,
            load_force_n=force,
            metering=metering,
            velocity_desired_m_s=v_d,
        )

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
            for bit, name in _FLAG_NAMES.items():
                if changed & bit:
                    event_kind = "fault_raised" if flags & bit else "fault_cleared"
                    events.append(Event(cycle, event_kind, {"fault": name, "fault_flags": flags}))

        dwell = state.dwell_cycles + 1 if new is previous else 0
        ramp = state.ramp_cycles + 1 if meter_valve == state.meter_valve else 0
        next_state = CoreState(
            new,
            dwell if dwell < _SATURATING_MAX else _SATURATING_MAX,
            meter_valve,
            ramp if ramp < _SATURATING_MAX else _SATURATING_MAX,
            saturated,
            no_dp,
            flags,
            memory.sensor_fault,
            memory.good_run,
            memory.external_latched,
            enable_prev,
            (c_pa, c_at, c_pb, c_bt),
            xo_a_valve,
            xo_a_left,
            xo_b_valve,
            xo_b_left,
        )
        return StepResult(next_state, outputs, _NO_EVENTS if events is None else tuple(events))

    # --- helpers (real-time safe) ----------------------------------------------------------

    def _meter(self, flow_m3_s: float, dp_pa: float) -> tuple[float, float, bool, bool]:
        """(current, xi, saturated, no pressure drop) for the metering valve."""
        if not flow_m3_s > 0.0:
            return 0.0, 0.0, False, False
        if not dp_pa > 0.0:
            return self._i_max, 1.0, False, True
        current = self.characteristic.current_ma(flow_m3_s, dp_pa)
        if not current < self._i_max:
            return self._i_max, 1.0, True, False
        return current, self.characteristic.opening(current), False, False

    def _current(self, xi: float) -> float:
        """The current law: 0 closed, I_open + xi span inside, I_max fully open."""
        if not xi > 0.0:
            return 0.0
        if xi >= 1.0:
            return self._i_max
        return self._i_open + xi * self._span

    def _ramp(self, state: CoreState, valve: int, target: float) -> float:
        """Rate-limit a valve that has just taken the metering role (ramp-in)."""
        ramp_cycles = self._ramp_cycles
        if ramp_cycles <= 0:
            return target
        elapsed = state.ramp_cycles + 1 if valve == state.meter_valve else 0
        if elapsed >= ramp_cycles:
            return target
        prev_ma = state.currents_ma[valve]
        prev_xi = (
            0.0 if not prev_ma > self._i_open else min(1.0, (prev_ma - self._i_open) / self._span)
        )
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
