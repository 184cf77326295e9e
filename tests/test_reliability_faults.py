"""Each injected fault and the reaction the controller owes it, with its latency in cycles.

The base run extends at 150 mm/s under a 20 kN compressive load (the joystick_loss scenario
without its own loss event), 2.2 s long; faults start at T = 1.5 s, in steady motion. Latencies
are derived from the configuration (timeouts, period), never from a recorded figure.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from functools import cache

import can
import pytest

from cps_controller.canio.contract import Contract
from cps_controller.canio.endpoints import Accepted
from cps_controller.core.types import ControlState, FaultFlag
from cps_controller.sim.lockstep import SimulationResult, run_lockstep
from cps_controller.sim.runs import load_run

T_FAULT_S = 1.5
BASE = ("scenario.duration_s=2.2", "scenario.events=[]")
MEASURED = ('supply.source="measured"',)
S = ControlState


@cache
def run(spec: str, *overrides: str) -> SimulationResult:
    scenario, cfg = load_run("joystick_loss", [*BASE, *overrides])
    return run_lockstep(scenario, cfg, faults=[spec] if spec else [])


def period_s(result: SimulationResult) -> float:
    return result.cfg.cycle.period_s


def index_at(result: SimulationResult, time_s: float) -> int:
    """The first cycle at or after ``time_s``."""
    return math.ceil(time_s / period_s(result) - 1e-6)


Predicate = Callable[[int], bool]


def first_cycle(result: SimulationResult, predicate: Predicate,
                start_s: float = T_FAULT_S) -> int:
    """The first cycle at or after ``start_s`` for which ``predicate(cycle)`` holds (-1: none)."""
    for k in range(index_at(result, start_s), len(result.series["t_s"])):
        if predicate(k):
            return k
    return -1


def has_flag(result: SimulationResult, flag: FaultFlag) -> Predicate:
    flags = result.series["fault_flags"]
    return lambda k: bool(int(flags[k]) & flag)


def in_state(result: SimulationResult, *states: ControlState) -> Predicate:
    values = result.series["state"]
    return lambda k: int(values[k]) in {int(s) for s in states}


def all_closed(result: SimulationResult) -> Predicate:
    cols = [result.series[c] for c in ("i_pa_ma", "i_at_ma", "i_pb_ma", "i_bt_ma")]
    return lambda k: all(col[k] == 0.0 for col in cols)


def group_frames(result: SimulationResult, group: str) -> list[can.Message]:
    frame_id = Contract.from_config(result.cfg).message(group).frame_id
    return [m for m in result.frames if m.arbitration_id == frame_id]


def last_frame_before(result: SimulationResult, group: str, time_s: float) -> float:
    return max(m.timestamp for m in group_frames(result, group) if m.timestamp < time_s - 1e-9)


def cycles(result: SimulationResult, seconds: float) -> int:
    return math.ceil(seconds / period_s(result) - 1e-6)


def assert_safe(result: SimulationResult) -> None:
    assert result.summary["invariant_violations"] == 0, result.summary["invariant_examples"]


def test_the_base_run_moves_in_a_table_1_state_without_faults() -> None:
    """Without injection the base run is in steady motion, fault-free, at T."""
    result = run("")
    k = index_at(result, T_FAULT_S)
    assert int(result.series["state"][k]) in (S.I_R, S.I_F)
    assert result.summary["faults"] == [] or set(result.summary["faults"]) <= {"CROSSOVER"}
    assert_safe(result)


def test_joystick_frames_lost_close_all_valves_within_timeout_plus_one_cycle() -> None:
    """joystick_loss (frames stop): O and all four currents 0 mA no later than the joystick
    timeout plus one cycle after the last joystick frame, and they stay closed."""
    result = run(f"joystick_loss@{T_FAULT_S}")
    last_s = last_frame_before(result, "joystick", math.inf)
    deadline = index_at(result, last_s + result.cfg.timeouts.joystick_s) + 1
    closed = first_cycle(result, all_closed(result), last_s)
    assert 0 <= closed <= deadline
    assert all(all_closed(result)(k) for k in range(closed, len(result.series["t_s"])))
    assert int(result.series["state"][closed]) == S.O
    assert first_cycle(result, has_flag(result, FaultFlag.JOYSTICK_STALE), last_s) <= deadline
    assert_safe(result)


def test_joystick_released_closes_all_valves_within_one_joystick_period() -> None:
    """joystick_loss=release (Enable = 0): O, all valves 0 mA, within one joystick period plus
    one cycle of T."""
    result = run(f"joystick_loss=release@{T_FAULT_S}")
    closed = first_cycle(result, all_closed(result))
    assert 0 <= closed <= index_at(result, T_FAULT_S + 0.010) + 1
    assert int(result.series["state"][closed]) == S.O
    assert_safe(result)


def test_a_joystick_dropout_stops_the_drive_and_the_restart_interlock_holds_it() -> None:
    """drop:joystick for 100 ms: stale -> O within timeout + 1 cycle of the last frame; when
    fresh frames return with the lever still deflected nothing moves again (restart
    interlock, LATCHED): the drive restarts only after neutral with enable held."""
    result = run(f"drop:joystick@{T_FAULT_S}+0.1")
    last_s = last_frame_before(result, "joystick", T_FAULT_S + 0.05)
    closed = first_cycle(result, all_closed(result), last_s)
    assert 0 <= closed <= index_at(result, last_s + result.cfg.timeouts.joystick_s) + 1
    moving = first_cycle(result, in_state(result, S.I_R, S.I_F, S.IV), T_FAULT_S + 0.1)
    assert moving == -1
    latched = has_flag(result, FaultFlag.LATCHED)
    after = index_at(result, T_FAULT_S + 0.15)
    assert all(all_closed(result)(k) and latched(k)
               for k in range(after, len(result.series["t_s"])))
    assert_safe(result)


@pytest.mark.parametrize("spec", ["chamber_a:status_error", "chamber_a:out_of_range",
                                  "chamber_b:not_available", "chamber_b:out_of_range=499"])
def test_an_implausible_chamber_reading_enters_fallback_in_the_cycle_it_arrives(spec: str) -> None:
    """Chamber sensor status error / out of range / not available: SENSOR_x flag and FALLBACK
    in the very cycle the first faulty frame is received (latency 0 cycles)."""
    result = run(f"{spec}@{T_FAULT_S}")
    k0 = index_at(result, T_FAULT_S)
    bit = FaultFlag.SENSOR_B if "chamber_b" in spec else FaultFlag.SENSOR_A
    assert first_cycle(result, has_flag(result, bit)) == k0
    assert first_cycle(result, in_state(result, S.FALLBACK)) == k0
    assert_safe(result)


def test_fallback_limits_the_speed_to_its_configured_maximum() -> None:
    """In FALLBACK the piston settles at or below faults.fallback_max_velocity (+5 %)."""
    result = run(f"chamber_a:status_error@{T_FAULT_S}")
    limit_mm_s = result.cfg.faults.fallback_max_velocity_mm_s
    settled = index_at(result, T_FAULT_S + 0.3)
    assert max(result.series["v_mm_s"][settled:]) <= 1.05 * limit_mm_s
    assert result.series["v_mm_s"][-1] > 0.0  # still extending, not stopped


def decoded_chamber(result: SimulationResult) -> list[tuple[float, float]]:
    """(time, p_A in bar) of every chamber frame that arrived intact."""
    receiver = Contract.from_config(result.cfg).receiver("chamber")
    out = []
    for msg in group_frames(result, "chamber"):
        accepted = receiver.accept(msg, msg.timestamp)
        if isinstance(accepted, Accepted):
            out.append((msg.timestamp, accepted.values["pressure_a"]))
    return out


def test_spikes_outside_the_sensor_range_raise_sensor_a_in_the_same_cycle() -> None:
    """spikes=400bar on p_A: every cycle whose received reading is outside
    [faults.pressure_min_bar, faults.pressure_max_bar] carries SENSOR_A and is in FALLBACK."""
    result = run(f"chamber_a:spikes=400bar@{T_FAULT_S}")
    cfg = result.cfg
    low, high = cfg.faults.pressure_min_bar, cfg.faults.pressure_max_bar
    flags = result.series["fault_flags"]
    spikes = [(t, p) for t, p in decoded_chamber(result)
              if t >= T_FAULT_S - 1e-9 and not low <= p <= high]
    assert spikes
    for t, _p in spikes:
        k = index_at(result, t)
        assert int(flags[k]) & FaultFlag.SENSOR_A
        assert int(result.series["state"][k]) == S.FALLBACK
    assert_safe(result)


def test_a_drift_below_the_plausible_minimum_is_caught_in_the_cycle_it_crosses() -> None:
    """drift=-300bar/s with faults.pressure_min_bar = 5: FALLBACK in the first cycle whose
    received p_A is below 5 bar (the DBC clamps negative readings to 0, so a minimum of 0
    would never fire: see RELIABILITY.md)."""
    result = run(f"chamber_a:drift=-300bar/s@{T_FAULT_S}", "faults.pressure_min_bar=5")
    low = [t for t, p in decoded_chamber(result) if t >= T_FAULT_S and p < 5.0]
    assert low
    k = index_at(result, low[0])
    assert int(result.series["state"][k]) == S.FALLBACK
    assert first_cycle(result, in_state(result, S.FALLBACK)) == k
    assert_safe(result)


def test_a_drift_to_zero_is_caught_by_the_default_plausible_minimum() -> None:
    """drift=-300bar/s with the default faults.pressure_min_bar (0.5 bar a): SENSOR_A and
    FALLBACK in the first cycle whose received p_A is below it (the sender clamps at 0 bar)."""
    result = run(f"chamber_a:drift=-300bar/s@{T_FAULT_S}")
    low_bar = result.cfg.faults.pressure_min_bar
    assert low_bar > 0.0
    low = [t for t, p in decoded_chamber(result) if t >= T_FAULT_S and p < low_bar]
    assert low
    k = index_at(result, low[0])
    assert first_cycle(result, has_flag(result, FaultFlag.SENSOR_A)) == k
    assert int(result.series["state"][k]) == S.FALLBACK
    assert_safe(result)


def test_a_stuck_chamber_reading_in_steady_motion_is_not_a_fault() -> None:
    """chamber_a:stuck in steady motion (v_d and state unchanged): the true p_A is constant too
    and the simulated transducer is noise-free, so a frozen reading is no evidence (by design,
    faults.frozen_*); no flag, the invariants hold."""
    result = run(f"chamber_a:stuck@{T_FAULT_S}")
    assert first_cycle(result, has_flag(result, FaultFlag.SENSOR_A)) == -1
    assert_safe(result)


SLOWDOWN = ("scenario.duration_s=2.6",
            "scenario.trajectory.segments=[{t_s=0.5,value=150.0,ramp_s=0.2},"
            "{t_s=1.6,value=80.0,ramp_s=0.1}]")


@pytest.mark.parametrize(("sensor", "flag"), [("chamber_a", FaultFlag.SENSOR_A),
                                              ("chamber_b", FaultFlag.SENSOR_B)])
def test_a_stuck_chamber_reading_is_caught_once_the_command_changes(
        sensor: str, flag: FaultFlag) -> None:
    """sensor:stuck at T, then v_d 150 -> 80 mm/s from 1.6 s over 0.1 s: SENSOR_x and FALLBACK
    faults.frozen_reading_ms after v_d has moved by faults.frozen_excitation_mm_s, give or take
    one joystick period (the joystick frame samples the ramp every 10 ms) and a cycle."""
    result = run(f"{sensor}:stuck@{T_FAULT_S}", *SLOWDOWN)
    f = result.cfg.faults
    excited_s = 1.6 + 0.1 * f.frozen_excitation_mm_s / (150.0 - 80.0)
    k = first_cycle(result, has_flag(result, flag))
    expected = index_at(result, excited_s + f.frozen_reading_ms * 1e-3)
    assert expected - 1 <= k <= expected + cycles(result, 0.010) + 1
    assert int(result.series["state"][k]) == S.FALLBACK
    assert_safe(result)


def test_in_range_spikes_change_the_state_only_when_two_come_in_a_row() -> None:
    """spikes=80bar on p_A (one reading in 20, +-80 bar): the median-of-3 filter passes no single
    spike, so every change out of the undisturbed state I_R happens in a cycle whose reading and
    the one before are both spikes (measured: one such pair in 0.7 s)."""
    result = run(f"chamber_a:spikes=80bar@{T_FAULT_S}")
    readings = {index_at(result, t): p for t, p in decoded_chamber(result)}
    true_bar = result.series["p_a_bar"]
    states = result.series["state"]

    def spiked(k: int) -> bool:
        return abs(readings[k] - true_bar[k]) > 40.0

    changes = [k for k in range(index_at(result, T_FAULT_S), len(states))
               if int(states[k - 1]) == S.I_R and int(states[k]) != S.I_R]
    assert all(spiked(k) and spiked(k - 1) for k in changes), changes
    assert_safe(result)


def test_a_chamber_dropout_enters_fallback_within_its_timeout_plus_one_cycle() -> None:
    """drop:chamber for 50 ms: CHAMBER_STALE and FALLBACK no later than the chamber timeout
    plus one cycle after the last frame; once frames return the drive leaves FALLBACK."""
    result = run(f"drop:chamber@{T_FAULT_S}+0.05")
    last_s = last_frame_before(result, "chamber", T_FAULT_S + 0.01)
    deadline = index_at(result, last_s + result.cfg.timeouts.chamber_pressures_s) + 1
    stale = first_cycle(result, has_flag(result, FaultFlag.CHAMBER_STALE))
    assert 0 <= stale <= deadline
    assert int(result.series["state"][stale]) == S.FALLBACK
    assert first_cycle(result, lambda k: not in_state(result, S.FALLBACK)(k),
                       T_FAULT_S + 0.05) >= 0
    assert_safe(result)


def state_sequence(result: SimulationResult) -> list[int]:
    """The run's states, each run of equal states once."""
    sequence: list[int] = []
    for value in result.series["state"]:
        if not sequence or sequence[-1] != int(value):
            sequence.append(int(value))
    return sequence


STARTUP_GAP_S = 0.1  # chamber transducers that boot this much later than the controller


def test_chamber_frames_late_at_start_up_are_awaited_in_o_not_a_sensor_fault() -> None:
    """drop:chamber for the first 100 ms (< timeouts.chamber_first_frame_ms): the drive waits
    in O, all valves closed, CHAMBER_STALE shown but no sensor fault, and never enters
    FALLBACK; from the first frame on, the run has the states of the run without the gap."""
    result = run(f"drop:chamber@0+{STARTUP_GAP_S}")
    assert result.cfg.timeouts.chamber_first_frame_s > STARTUP_GAP_S
    first_frame = index_at(result, min(m.timestamp for m in group_frames(result, "chamber")))
    assert first_frame > 0
    for k in range(first_frame):
        assert int(result.series["state"][k]) == S.O
        assert all_closed(result)(k)
        assert has_flag(result, FaultFlag.CHAMBER_STALE)(k)
    assert first_cycle(result, has_flag(result, FaultFlag.SENSOR_A | FaultFlag.SENSOR_B),
                       0.0) == -1
    assert first_cycle(result, in_state(result, S.FALLBACK), 0.0) == -1
    assert state_sequence(result) == state_sequence(run(""))
    assert_safe(result)


def test_chamber_frames_that_never_come_are_a_fault_once_the_first_frame_time_is_over() -> None:
    """drop:chamber from the start, for the whole run: O until timeouts.chamber_first_frame_ms
    has passed, then the fault policy (FALLBACK) in exactly the next cycle."""
    result = run("drop:chamber@0")
    awaited = cycles(result, result.cfg.timeouts.chamber_first_frame_s)
    assert first_cycle(result, in_state(result, S.FALLBACK), 0.0) == awaited
    assert all(int(result.series["state"][k]) == S.O for k in range(awaited))
    assert_safe(result)


def test_without_a_first_frame_time_a_missing_chamber_frame_is_a_fault_from_cycle_0() -> None:
    """timeouts.chamber_first_frame_ms = 0: no waiting. The 100 ms start-up gap is a chamber
    fault at once, and FALLBACK lasts faults.recovery_cycles past the first frame."""
    result = run(f"drop:chamber@0+{STARTUP_GAP_S}", "timeouts.chamber_first_frame_ms=0")
    fallback = first_cycle(result, in_state(result, S.FALLBACK), 0.0)
    assert 0 <= fallback < cycles(result, STARTUP_GAP_S)
    left = first_cycle(result, lambda k: not in_state(result, S.FALLBACK)(k), STARTUP_GAP_S)
    assert left >= index_at(result, STARTUP_GAP_S) + result.cfg.faults.recovery_cycles - 1
    assert_safe(result)


def test_a_single_chamber_frame_with_a_bad_crc_is_flagged_but_not_a_sensor_fault() -> None:
    """e2e:chamber:bad_crc (one frame): counted as bad_crc, CHAMBER_E2E in that cycle; with
    faults.chamber_e2e_fault_frames > 1 the drive carries on (no FALLBACK)."""
    result = run(f"e2e:chamber:bad_crc@{T_FAULT_S}")
    assert result.cfg.faults.chamber_e2e_fault_frames > 1
    assert result.summary["controller_rx"]["bad_crc"] == 1
    k0 = index_at(result, T_FAULT_S)
    assert first_cycle(result, has_flag(result, FaultFlag.CHAMBER_E2E)) == k0
    assert first_cycle(result, in_state(result, S.FALLBACK)) == -1
    assert_safe(result)


# (a repeated counter is no rejection: test_chamber_frames_that_only_repeat_go_stale_...)
@pytest.mark.parametrize("spec", ["e2e:chamber:bad_crc"])
def test_consecutive_rejected_chamber_frames_enter_fallback_after_the_configured_count(
        spec: str) -> None:
    """Chamber frames rejected for 30 ms: FALLBACK (both sensors faulty) exactly in the cycle of
    the faults.chamber_e2e_fault_frames-th consecutive rejected frame, not before."""
    result = run(f"{spec}@{T_FAULT_S}+0.03")
    n = result.cfg.faults.chamber_e2e_fault_frames
    k0 = index_at(result, T_FAULT_S)
    fallback = first_cycle(result, in_state(result, S.FALLBACK))
    assert fallback == k0 + n - 1
    flags = int(result.series["fault_flags"][fallback])
    assert flags & FaultFlag.SENSOR_A and flags & FaultFlag.SENSOR_B
    assert_safe(result)


def test_a_joystick_counter_jump_is_flagged_once_and_does_not_stop_the_drive() -> None:
    """e2e:joystick:skip=5: one counter_jump rejection, JOYSTICK_E2E for that cycle, and the
    drive keeps moving (the next frames step by one again)."""
    result = run(f"e2e:joystick:skip=5@{T_FAULT_S}")
    assert result.summary["controller_rx"]["counter_jump"] == 1
    flagged = [k for k in range(len(result.series["t_s"]))
               if has_flag(result, FaultFlag.JOYSTICK_E2E)(k)]
    assert len(flagged) == 1
    assert first_cycle(result, all_closed(result)) == -1
    assert_safe(result)


def test_a_joystick_frame_with_a_bad_crc_does_not_stop_the_drive() -> None:
    """e2e:joystick:bad_crc: counted, flagged, the last accepted command is kept (no O)."""
    result = run(f"e2e:joystick:bad_crc@{T_FAULT_S}")
    assert result.summary["controller_rx"]["bad_crc"] == 1
    assert first_cycle(result, has_flag(result, FaultFlag.JOYSTICK_E2E)) >= 0
    assert first_cycle(result, in_state(result, S.O)) == -1


def test_a_repeated_currents_counter_is_rejected_by_the_valve_drivers() -> None:
    """e2e:currents:repeat: the drivers reject that frame (repeated_counter) and hold the
    previous command; the drive does not time out."""
    result = run(f"e2e:currents:repeat@{T_FAULT_S}")
    plant_rx = result.summary["plant_rx"]
    assert plant_rx["rejected_by_reason"] == {"repeated_counter": 1}
    assert plant_rx["driver_timeout_cycles"] == 0
    assert plant_rx["driver_timeouts"] == 0


def test_corrupted_currents_frames_let_the_drivers_close_after_their_timeout() -> None:
    """e2e:currents:bad_crc for 60 ms: every frame rejected; the drivers de-energise after
    plant.driver_timeout_ms and stay off for the rest of the window."""
    window_s = 0.06
    result = run(f"e2e:currents:bad_crc@{T_FAULT_S}+{window_s}")
    assert result.cfg.plant is not None
    timeout_s = result.cfg.plant.driver_timeout_ms * 1e-3
    plant_rx = result.summary["plant_rx"]
    assert plant_rx["rejected_by_reason"]["bad_crc"] == cycles(result, window_s)
    assert plant_rx["driver_timeout_cycles"] >= cycles(result, window_s - timeout_s) - 1
    assert plant_rx["driver_timeouts"] == 1  # one episode: the drivers closed once, stayed off


def test_a_failed_send_goes_safe_from_the_next_cycle_until_the_bus_is_reopened() -> None:
    """send_error:currents: BUS_ERROR and SAFE (all valves 0 mA) from the cycle after the
    failed send for bus.reopen_delay_ms; the valve drivers close after their own timeout."""
    result = run(f"send_error:currents@{T_FAULT_S}+0.005")
    k0 = index_at(result, T_FAULT_S)
    down = cycles(result, result.cfg.bus.reopen_delay_ms * 1e-3) - 1  # cycles before reopen
    assert result.summary["bus_errors"] == 1
    assert result.summary["bus_down_cycles"] == down
    for k in range(k0 + 1, k0 + 1 + down):
        assert int(result.series["fault_flags"][k]) & FaultFlag.RUNTIME_FAULT
        assert int(result.series["state"][k]) == S.SAFE
        assert all_closed(result)(k)
    assert not int(result.series["fault_flags"][k0 + 1 + down]) & FaultFlag.RUNTIME_FAULT
    assert result.summary["plant_rx"]["driver_timeout_cycles"] > 0
    assert_safe(result)


def test_a_supply_status_error_falls_back_to_the_configured_supply_in_its_cycle() -> None:
    """supply:status_error with a measured supply: SUPPLY_FAULT in the cycle of the first
    faulty supply frame; the drive carries on with the configured p_S / p_T."""
    result = run(f"supply:status_error@{T_FAULT_S}", *MEASURED)
    first_frame = min(m.timestamp for m in group_frames(result, "supply")
                      if m.timestamp >= T_FAULT_S - 1e-9)
    assert first_cycle(result, has_flag(result, FaultFlag.SUPPLY_FAULT)) == index_at(
        result, first_frame)
    assert first_cycle(result, in_state(result, S.O, S.SAFE, S.FALLBACK)) == -1
    assert_safe(result)


def test_a_supply_status_error_is_ignored_with_a_fixed_supply() -> None:
    """With supply.source = fixed the supply frame is not read: no SUPPLY_FAULT."""
    result = run(f"supply:status_error@{T_FAULT_S}")
    assert first_cycle(result, has_flag(result, FaultFlag.SUPPLY_FAULT)) == -1


def test_a_supply_dropout_is_flagged_within_its_timeout_plus_one_cycle() -> None:
    """drop:supply (measured supply): SUPPLY_FAULT no later than the supply timeout plus one
    cycle after the last supply frame."""
    result = run(f"drop:supply@{T_FAULT_S}", *MEASURED)
    last_s = last_frame_before(result, "supply", T_FAULT_S + 1e-6)
    deadline = index_at(result, last_s + result.cfg.timeouts.supply_pressures_s) + 1
    assert 0 <= first_cycle(result, has_flag(result, FaultFlag.SUPPLY_FAULT), last_s) <= deadline


def test_a_supply_collapse_under_load_is_reported_and_the_inlet_closes() -> None:
    """supply_collapse=60bar under 20 kN (measured supply): in the cycle the first collapsed
    supply frame arrives the core reports it (FORCE_OUT_OF_BAND or NO_PRESSURE_DROP) and closes
    the inlet PA (a seat valve is no check valve); the load is then held, not driven back."""
    result = run(f"supply_collapse=60bar@{T_FAULT_S}", *MEASURED)
    receiver = Contract.from_config(result.cfg).receiver("supply")
    collapsed = []
    for msg in group_frames(result, "supply"):
        accepted = receiver.accept(msg, msg.timestamp)
        if isinstance(accepted, Accepted) and accepted.values["pressure_s"] < 100.0:
            collapsed.append(msg.timestamp)
    k = index_at(result, collapsed[0])
    overload = FaultFlag.FORCE_OUT_OF_BAND | FaultFlag.NO_PRESSURE_DROP
    assert first_cycle(result, has_flag(result, overload)) == k
    assert result.series["i_pa_ma"][k] == 0.0
    v_d = result.series["v_desired_mm_s"][-1]
    assert abs(result.series["v_mm_s"][-1]) < 0.1 * v_d
    assert_safe(result)


LATENCY_S = 0.4  # required: a stuck poppet reported within this of T (3 t_V + persistence)


@pytest.mark.parametrize(("spec", "check", "suspect"), [
    ("valve:BT:stuck_open", "valve_line", "BT"),
    ("valve:PB:stuck_closed", "valve_line", "PB"),
    ("valve:PA:stuck_open", "motion_overspeed", "PA"),
    ("valve:PA:stuck_closed", "motion_stall", "PA"),
])
def test_a_stuck_poppet_is_reported_and_the_drive_goes_safe_until_neutral(
        spec: str, check: str, suspect: str) -> None:
    """A poppet stuck open or closed in I_R: HYDRAULIC_PLAUSIBILITY within LATENCY_S of T, a
    plausibility_fault event naming the check (and the suspect valve), and SAFE with all four
    valves at 0 mA from that cycle on while the operator keeps the joystick deflected."""
    result = run(f"{spec}@{T_FAULT_S}")
    k = first_cycle(result, has_flag(result, FaultFlag.HYDRAULIC_PLAUSIBILITY))
    assert 0 <= k <= index_at(result, T_FAULT_S + LATENCY_S)
    n = len(result.series["t_s"])
    assert all(in_state(result, S.SAFE)(j) and all_closed(result)(j) for j in range(k, n))
    events = [e for e in result.events if e.kind == "plausibility_fault"]
    assert len(events) == 1 and events[0].cycle == k
    assert events[0].fields["check"] == check
    assert any(suspect in text for text in events[0].fields["suspects"])  # type: ignore[attr-defined]
    assert_safe(result)


def test_a_poppet_stuck_open_at_the_outlet_is_found_and_the_load_held_by_limp_home() -> None:
    """valve:AT:stuck_open under 20 kN compressive: reported (motion_against, SAFE, all closed)
    within LATENCY_S; then, with every valve closed, B falling below p_T while A carries the
    load marks AT stuck open (stuck_outlet event, LIMP_HOME) and PA alone is held at I_max:
    A is fed against the leak, B stays locked, and the rod stops (sinking < 70 mm in all,
    at the end < 10 mm/s), instead of sinking 181 mm at 320 mm/s with every valve closed."""
    result = run(f"valve:AT:stuck_open@{T_FAULT_S}")
    k = first_cycle(result, has_flag(result, FaultFlag.HYDRAULIC_PLAUSIBILITY))
    assert 0 <= k <= index_at(result, T_FAULT_S + LATENCY_S)
    plaus = next(e for e in result.events if e.kind == "plausibility_fault")
    assert plaus.fields["check"] == "motion_against"
    limp = first_cycle(result, has_flag(result, FaultFlag.LIMP_HOME))
    assert limp > k
    assert all(all_closed(result)(j) for j in range(k, limp))
    event = next(e for e in result.events if e.kind == "stuck_outlet")
    assert event.cycle == limp and event.fields["valve"] == "AT"
    n = len(result.series["t_s"])
    i_max = result.cfg.valves.max_current_ma
    for j in range(limp, n):
        assert int(result.series["state"][j]) == S.SAFE
        assert result.series["i_pa_ma"][j] == i_max
        assert result.series["i_at_ma"][j] == result.series["i_pb_ma"][j] == 0.0
        assert result.series["i_bt_ma"][j] == 0.0
    x = result.series["x_mm"]
    peak = max(x[k:])
    assert peak - min(x[k:]) < 70.0
    assert abs(result.series["v_mm_s"][-1]) < 10.0
    assert_safe(result)


def test_with_the_safe_reaction_the_stuck_outlet_is_reported_and_every_valve_stays_closed() -> None:
    """faults.stuck_outlet_reaction = "safe": LIMP_HOME is reported, nothing opens, and the
    rod sinks as before (> 150 mm): the machine's own load-holding valve must hold it."""
    result = run(f"valve:AT:stuck_open@{T_FAULT_S}", 'faults.stuck_outlet_reaction="safe"')
    limp = first_cycle(result, has_flag(result, FaultFlag.LIMP_HOME))
    assert limp >= 0
    n = len(result.series["t_s"])
    assert all(all_closed(result)(j) for j in range(limp, n))
    x = result.series["x_mm"]
    assert max(x[limp:]) - x[-1] > 100.0
    assert_safe(result)


def test_a_chamber_sensor_drifting_on_the_open_line_is_caught_by_the_valve_line_check() -> None:
    """chamber_b:drift=50bar/s in I_R (B open to p_S through PB): HYDRAULIC_PLAUSIBILITY once the
    reading is faults.valve_check_threshold_bar plus the open valve's loss off p_S and has stayed
    so for valve_check_persist_ms (+2 cycles); the event lists sensor B as a suspect."""
    result = run(f"chamber_b:drift=50bar/s@{T_FAULT_S}")
    f = result.cfg.faults
    k = first_cycle(result, has_flag(result, FaultFlag.HYDRAULIC_PLAUSIBILITY))
    loss_bar = 3.0  # fully open PB at 150 mm/s: 2.3 bar
    bound_s = T_FAULT_S + (f.valve_check_threshold_bar + loss_bar) / 50.0 + (
        f.valve_check_persist_ms * 1e-3)
    assert 0 <= k <= index_at(result, bound_s) + 2
    event = next(e for e in result.events if e.kind == "plausibility_fault")
    assert "sensor B" in event.fields["suspects"]  # type: ignore[operator]
    assert_safe(result)


def test_without_position_frames_the_motion_checks_are_off_but_the_valve_line_check_runs() -> None:
    """A machine without the cord sensor (drop:position from t = 0): a stuck-open metering valve
    (PA) goes unreported (motion only), a stuck-open BT is still reported by the valve line."""
    scenario, cfg = load_run("joystick_loss", list(BASE))
    pa = run_lockstep(scenario, cfg, faults=["drop:position@0", f"valve:PA:stuck_open@{T_FAULT_S}"])
    assert first_cycle(pa, has_flag(pa, FaultFlag.HYDRAULIC_PLAUSIBILITY)) == -1
    bt = run_lockstep(scenario, cfg, faults=["drop:position@0", f"valve:BT:stuck_open@{T_FAULT_S}"])
    k = first_cycle(bt, has_flag(bt, FaultFlag.HYDRAULIC_PLAUSIBILITY))
    assert 0 <= k <= index_at(bt, T_FAULT_S + LATENCY_S)
    assert_safe(pa)
    assert_safe(bt)


def test_a_supply_collapse_with_a_fixed_supply_is_caught_by_the_valve_line() -> None:
    """supply_collapse=60bar with supply.source = fixed, in I_R: the core cannot see p_S, but
    chamber B on the supply line through the open PB falls far below the configured p_S: the
    valve-line check reports it within LATENCY_S, SAFE, and the load is then held (the rod
    moves back less than 10 mm in all)."""
    result = run(f"supply_collapse=60bar@{T_FAULT_S}")
    k = first_cycle(result, has_flag(result, FaultFlag.HYDRAULIC_PLAUSIBILITY))
    assert 0 <= k <= index_at(result, T_FAULT_S + LATENCY_S)
    event = next(e for e in result.events if e.kind == "plausibility_fault")
    assert "supply pressure below the configured p_S" in event.fields["suspects"]  # type: ignore[operator]
    x = result.series["x_mm"][index_at(result, T_FAULT_S):]
    assert max(x) - x[-1] < 10.0
    assert abs(result.series["v_mm_s"][-1]) < 1.0
    assert_safe(result)


def test_one_repeated_chamber_counter_is_no_new_data_and_no_fault() -> None:
    """e2e:chamber:repeat: counted as repeated_counter, but no CHAMBER_E2E flag and no FALLBACK:
    a repeated alive counter is no new data (AUTOSAR E2E "repeated"), not a corrupted frame."""
    result = run(f"e2e:chamber:repeat@{T_FAULT_S}")
    assert result.summary["controller_rx"]["repeated_counter"] == 1
    assert first_cycle(result, has_flag(result, FaultFlag.CHAMBER_E2E)) == -1
    assert first_cycle(result, in_state(result, S.FALLBACK, S.SAFE, S.O)) == -1
    assert_safe(result)


def test_chamber_frames_that_only_repeat_go_stale_and_enter_the_fault_policy() -> None:
    """e2e:chamber:repeat for 50 ms: every frame repeats the last counter, the value's age runs
    on, and CHAMBER_STALE (then FALLBACK) follows within the chamber timeout + 1 cycle."""
    window_s = 0.05
    result = run(f"e2e:chamber:repeat@{T_FAULT_S}+{window_s}")
    assert result.summary["controller_rx"]["repeated_counter"] >= cycles(result, window_s) - 1
    assert first_cycle(result, has_flag(result, FaultFlag.CHAMBER_E2E)) == -1
    stale = first_cycle(result, has_flag(result, FaultFlag.CHAMBER_STALE))
    last_s = last_frame_before(result, "chamber", T_FAULT_S + 1e-6)
    assert 0 <= stale <= index_at(result, last_s + result.cfg.timeouts.chamber_pressures_s) + 1
    assert int(result.series["state"][stale]) == S.FALLBACK
    assert_safe(result)
