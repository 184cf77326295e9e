"""The fault-spec grammar and the fault models it builds (plant side and bus side)."""

from __future__ import annotations

import math

import can
import pytest

from cps_controller.canio.contract import Contract
from cps_controller.canio.endpoints import Accepted, Rejected
from cps_controller.config import load_config
from cps_controller.errors import ScenarioError
from cps_controller.plant.machine_faults import PlantFaults, SensorFault, SupplyCollapse, ValveStuck
from cps_controller.sim.injection.bus import BusFaults
from cps_controller.sim.injection.plan import build_plan
from cps_controller.sim.injection.spec import parse_fault, parse_faults
from cps_controller.sim.lockstep import run_lockstep
from cps_controller.sim.runs import load_run
from test_reliability_invariants import CONFIG

CFG = load_config(CONFIG)
CONTRACT = Contract.from_config(CFG)

EXAMPLES = ["chamber_a:stuck@2.0", "chamber_b:drift=5bar/s@1.5", "chamber_a:spikes=80bar@1.0",
            "chamber_a:out_of_range@2", "chamber_a:status_error@2", "supply:status_error@1",
            "drop:chamber@2.0+0.05", "e2e:chamber:bad_crc@2.0", "e2e:currents:repeat@1.0",
            "e2e:joystick:skip=5@1.0", "joystick_loss@2.0", "send_error:currents@2.0+0.02",
            "valve:PA:stuck_open@2.0", "valve:BT:stuck_closed@2", "supply_collapse=60bar@2.0"]


@pytest.mark.parametrize("text", EXAMPLES)
def test_every_documented_example_parses(text: str) -> None:
    """The examples of the issue parse; the spec keeps its text and a start time."""
    spec = parse_fault(text)
    assert spec.text == text
    assert spec.start_s == float(text.split("@")[1].split("+")[0])


def test_values_durations_and_one_shots_are_read_with_their_units() -> None:
    """Rates in bar/s, pressures in bar, durations in s; bad_crc without +D is one-shot."""
    assert parse_fault("chamber_b:drift=5bar/s@1.5").value == 5.0
    assert parse_fault("supply_collapse=60@2").value == 60.0
    assert parse_fault("drop:chamber@2.0+0.05").end_s == pytest.approx(2.05)
    assert parse_fault("drop:chamber@2.0").end_s == math.inf
    assert parse_fault("e2e:chamber:bad_crc@2.0").one_shot
    assert not parse_fault("e2e:chamber:bad_crc@2.0+0.1").one_shot
    assert parse_fault("joystick_loss=release@2s").mode == "release"


@pytest.mark.parametrize(("text", "problem"), [
    ("", "empty"), ("chamber_a:stuck", "no '@START'"), ("chamber_c:stuck@1", "unknown fault"),
    ("chamber_a:melted@1", "not one of"), ("chamber_a:drift@1", "drift needs"),
    ("drop:chamber@1+0", "must be > 0"), ("drop:chamber@x", "not a number"),
    ("e2e:chamber:skip=0@1", "1..15"), ("valve:PX:stuck_open@1", "valve 'PX'"),
    ("supply_collapse@1", "needs =PRESSURE"), ("supply_collapse=900bar@1", "0..500"),
    ("send_error:chamber@1", "currents or status"), ("joystick_loss=maybe@1", "drop or release"),
    ("chamber_a:stuck=3@1", "takes no"),
])
def test_invalid_specs_raise_scenario_error_with_the_grammar(text: str, problem: str) -> None:
    """A bad spec names itself, what is wrong and the expected grammar."""
    with pytest.raises(ScenarioError) as info:
        parse_fault(text)
    assert problem in str(info.value)
    assert "expected WHAT@START[+DURATION]" in str(info.value)


def test_a_bad_spec_in_a_scenario_file_names_the_file(tmp_path: object) -> None:
    """faults = ["..."] in a scenario with a bad entry fails at load, naming the file."""
    with pytest.raises(ScenarioError, match=r"joystick_loss\.toml"):
        load_run("joystick_loss", ['scenario.faults=["drop:nowhere@1"]'])
    with pytest.raises(ScenarioError, match=r"scenario\.toml"):
        parse_faults(["x@1"], source="scenario.toml")


def test_scenario_file_faults_and_injected_faults_both_act() -> None:
    """A scenario's own faults list and an injected spec are both in the run's plan."""
    scenario, cfg = load_run("joystick_loss", ["scenario.duration_s=0.3",
                                               'scenario.faults=["e2e:chamber:bad_crc@0.1"]'])
    result = run_lockstep(scenario, cfg, faults=["e2e:joystick:bad_crc@0.2"])
    assert [f["spec"] for f in result.summary["faults_injected"]] == [
        "e2e:chamber:bad_crc@0.1", "e2e:joystick:bad_crc@0.2"]
    assert result.summary["controller_rx"]["bad_crc"] == 2


def test_sensor_faults_change_only_the_reported_reading() -> None:
    """stuck freezes, drift adds rate*(t - T), out_of_range replaces, status_error sets 1."""
    def reading(fault: SensorFault, t: float, p: float = 100.0) -> dict[str, float]:
        values = {"pressure_a": p, "status_a": 0.0, "pressure_b": p, "status_b": 0.0}
        fault.apply(values, t)
        return values

    stuck = SensorFault("chamber_a", "stuck", 1.0)
    assert reading(stuck, 1.0, 50.0)["pressure_a"] == 50.0
    assert reading(stuck, 2.0, 80.0)["pressure_a"] == 50.0
    assert reading(SensorFault("chamber_a", "drift", 1.0, value=10.0), 3.0)["pressure_a"] == 120.0
    assert reading(SensorFault("chamber_b", "out_of_range", 0.0, value=480.0), 1.0)[
        "pressure_b"] == 480.0
    assert reading(SensorFault("chamber_a", "status_error", 0.0), 1.0)["status_a"] == 1
    assert reading(SensorFault("chamber_a", "status_error", 0.0, 0.5), 1.0)["status_a"] == 0
    assert reading(SensorFault("chamber_a", "status_error", 2.0), 1.0)["status_a"] == 0


def test_spikes_hit_a_seeded_few_samples_by_their_amplitude() -> None:
    """spikes: about one sample in 20 is off by exactly +-amplitude; the seed repeats them."""
    def offsets(seed: int) -> list[float]:
        fault = SensorFault("chamber_a", "spikes", 0.0, value=80.0, seed=seed)
        out = []
        for k in range(2000):
            values = {"pressure_a": 100.0, "status_a": 0.0}
            fault.apply(values, k * 1e-3)
            out.append(values["pressure_a"] - 100.0)
        return out

    first = offsets(1)
    assert first == offsets(1)
    hits = [o for o in first if o != 0.0]
    assert set(hits) <= {80.0, -80.0}
    assert 40 <= len(hits) <= 160


def test_stuck_poppets_and_supply_collapse_act_only_inside_their_window() -> None:
    """A stuck-open valve acts as I_max, stuck closed as 0 mA; collapse lowers p_S; both only
    while active."""
    faults = PlantFaults(valves=[ValveStuck("PA", True, 1.0, 2.0), ValveStuck("BT", False, 1.0)],
                         supply=[SupplyCollapse(60e5, 1.0, 2.0)], max_current_ma=1600.0)
    assert faults.currents((0.0, 0.0, 0.0, 900.0), 0.5) == (0.0, 0.0, 0.0, 900.0)
    assert faults.currents((0.0, 0.0, 0.0, 900.0), 1.5) == (1600.0, 0.0, 0.0, 0.0)
    assert faults.currents((0.0, 0.0, 0.0, 900.0), 2.5) == (0.0, 0.0, 0.0, 0.0)
    assert faults.supply_pa(200e5, 1.5) == 60e5
    assert faults.supply_pa(200e5, 2.5) == 200e5


def valid_frames(group: str, n: int) -> list[can.Message]:
    sender = CONTRACT.sender(group)
    return [sender.frame({}, k * 0.01) for k in range(n)]


def accept_all(group: str, frames: list[can.Message | None]) -> list[str]:
    receiver = CONTRACT.receiver(group)
    out = []
    for k, msg in enumerate(frames):
        if msg is None:
            out.append("lost")
            continue
        result = receiver.accept(msg, k * 0.01)
        out.append("ok" if isinstance(result, Accepted) else str(result.reason))
    return out


def through(bus: BusFaults, frames: list[can.Message]) -> list[can.Message | None]:
    out = []
    for k, msg in enumerate(frames):
        bus.advance(k * 0.01)
        out.append(bus.on_wire(msg, k * 0.01))
    return out


@pytest.mark.parametrize(("spec", "expected"), [
    ("e2e:chamber:bad_crc@0.02", ["ok", "ok", "bad_crc", "ok", "ok"]),
    ("e2e:chamber:repeat@0.02", ["ok", "ok", "repeated_counter", "ok", "ok"]),
    ("e2e:chamber:skip=5@0.02", ["ok", "ok", "counter_jump", "ok", "ok"]),
    ("drop:chamber@0.02+0.02", ["ok", "ok", "lost", "lost", "ok"]),
    ("e2e:joystick:bad_crc@0.02", ["ok"] * 5),
])
def test_each_bus_fault_trips_exactly_its_own_check(spec: str, expected: list[str]) -> None:
    """A corrupted frame fails only the check its fault targets; other groups pass untouched."""
    plan = build_plan([parse_fault(spec)], CONTRACT, max_current_ma=1600.0)
    assert accept_all("chamber", through(plan.bus, valid_frames("chamber", 5))) == expected


def test_send_errors_fail_only_inside_their_window_and_are_counted() -> None:
    """send_fails is true for the named group inside [T, T+D) and counts each failure."""
    bus = BusFaults(CONTRACT, [parse_fault("send_error:currents@1.0+0.01")])
    bus.advance(1.0)
    assert bus.send_fails("currents", 1.0) and not bus.send_fails("status", 1.0)
    bus.advance(1.02)
    assert not bus.send_fails("currents", 1.02)
    assert bus.counters.send_failed == {"currents": 1}


def test_rejections_are_reasoned() -> None:
    """A bad CRC frame is rejected with a detail naming the message (not silently)."""
    frame = valid_frames("chamber", 1)[0]
    plan = build_plan([parse_fault("e2e:chamber:bad_crc@0")], CONTRACT, max_current_ma=1600.0)
    bad = plan.bus.on_wire(frame, 0.0)
    assert bad is not None
    result = CONTRACT.receiver("chamber").accept(bad, 0.0)
    assert isinstance(result, Rejected) and "CPS_ChamberPressures" in result.detail
