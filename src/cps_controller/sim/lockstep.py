"""Lockstep simulation: the controller and the simulated excavator over python-can's virtual bus.

Two virtual-bus endpoints share one in-process channel: the controller's, and the machine's
(plant node + operator). Time is simulated: cycle k runs at t_k = k * period, and every frame is
stamped with t_k (``preserve_timestamps``), so a run is deterministic bit for bit and its BLF
replays onto the same cycle grid. Per cycle:

1. machine side sends its sensor frames (chamber, position every cycle, supply every 10 ms)
   and the operator's joystick frame (10 ms), all sampled at t_k;
2. the controller drains its endpoint into the input port, snapshots ``Inputs``, steps the
   core, sends ``CPS_ValveCurrents`` (and ``CPS_Status`` by :func:`schedule.status_due`);
3. the machine drains the currents into the valve drivers and integrates [t_k, t_k + period];
4. the invariant checker checks the cycle's inputs, outputs and produced frames.

Faults (``faults`` argument, ``--inject``, scenario ``faults = [...]``; grammar in
:mod:`cps_controller.sim.injection.spec`) act on the frames between the nodes (dropped, corrupted,
failed sends) or inside the machine (transducers, stuck poppets, supply collapse), never in the
controller. :class:`Lockstep` runs cycle by cycle (the soak tool uses it without recording).

The plant never sees the controller's state: only the frames. This module returns data
(:class:`SimulationResult`); writing files is :func:`write_outputs`'s job.
"""

from __future__ import annotations

import csv
import dataclasses
import itertools
import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from cps_controller.canio.contract import Contract
from cps_controller.canio.port import InputPort, OutputPort
from cps_controller.config import CpsConfig
from cps_controller.core.controller import Controller
from cps_controller.core.types import ControlState, Event, FaultFlag, Outputs
from cps_controller.cycle.invariants import InvariantChecker
from cps_controller.cycle.schedule import status_due
from cps_controller.errors import ScenarioError
from cps_controller.hydraulics.valve_map_csv import characteristic_from_config
from cps_controller.resources import data_root
from cps_controller.sim.injection import FaultSpec, build_plan, parse_fault, parse_faults
from cps_controller.sim.machine import build_machine
from cps_controller.sim.scenario import Scenario, load_scenario

PA_TO_BAR = 1.0e-5
M3_S_TO_L_MIN = 60_000.0

SERIES_KEYS: tuple[str, ...] = (
    "t_s", "x_mm", "v_mm_s", "v_desired_mm_s", "v_scenario_mm_s",
    "p_a_bar", "p_b_bar", "p_s_bar", "p_t_bar",
    "q_pa_l_min", "q_at_l_min", "q_pb_l_min", "q_bt_l_min",
    "xi_pa", "xi_at", "xi_pb", "xi_bt",
    "i_pa_ma", "i_at_ma", "i_pb_ma", "i_bt_ma",
    "f_load_kn", "f_estimated_kn", "metering", "state", "fault_flags",
    "e_cps_kj", "e_apv_kj", "e_reg_kj",
)

_channel_numbers = itertools.count()


@dataclass(slots=True)
class SimulationResult:
    """What a lockstep run produced: time series, every frame on the bus, summary, events."""

    scenario: Scenario
    cfg: CpsConfig
    series: dict[str, list[float]]
    frames: list[can.Message]
    summary: dict[str, Any]
    events: list[Event] = field(default_factory=list)


def scenario_search_dirs() -> list[Path]:
    """Where a scenario given by name is looked up: ./config/scenarios, then the shipped ones."""
    return [Path.cwd() / "config" / "scenarios", data_root() / "config" / "scenarios"]


def find_scenario(name_or_path: str) -> Path:
    """A scenario file from a path or a bare name such as ``compressive``."""
    direct = Path(name_or_path)
    if direct.suffix == ".toml" or direct.exists():
        if not direct.is_file():
            raise ScenarioError(f"{direct}: no such scenario file")
        return direct
    for folder in scenario_search_dirs():
        candidate = folder / f"{name_or_path}.toml"
        if candidate.is_file():
            return candidate
    known = sorted({p.stem for d in scenario_search_dirs() if d.is_dir() for p in d.glob("*.toml")})
    raise ScenarioError(
        f"scenario {name_or_path!r} not found in {[str(d) for d in scenario_search_dirs()]}; "
        f"known scenarios: {', '.join(known) or 'none'}"
    )


def split_overrides(overrides: list[str]) -> tuple[list[str], list[str]]:
    """``scenario.*`` overrides go to the scenario file, all others to the parameter file."""
    scenario_part = [o.removeprefix("scenario.") for o in overrides if o.startswith("scenario.")]
    config_part = [o for o in overrides if not o.startswith("scenario.")]
    return scenario_part, config_part


def load_run(
    scenario_ref: str, overrides: list[str] | None = None, config_path: Path | None = None
) -> tuple[Scenario, CpsConfig]:
    """The scenario and its parameter set with every override applied and validated."""
    scenario_overrides, config_overrides = split_overrides(list(overrides or []))
    if config_path is not None:
        config_ref = json.dumps(str(config_path.resolve()))
        scenario_overrides = [*scenario_overrides, f"config={config_ref}"]
    scenario = load_scenario(find_scenario(scenario_ref), scenario_overrides)
    scenario_faults(scenario)  # a bad fault spec in the file fails here, naming the file
    cfg = scenario.load_parameters(config_overrides)
    return scenario, cfg


#: The summary's flag for a run with invariant violations (FaultFlag's 16 bits are all taken).
INVARIANT_FLAG = "INVARIANT_VIOLATION"
MAX_LISTED = 1000  # states / transitions / events listed in a result, then only counted
COUNTER_CHECK_CYCLES = 64  # how often the port and node counters are checked for monotony
_BUS_ERROR = int(FaultFlag.RUNTIME_FAULT)


def scenario_faults(scenario: Scenario, extra: Sequence[str | FaultSpec] = ()) -> list[FaultSpec]:
    """The scenario file's ``faults`` and ``extra`` (``--inject``), parsed. Raises ScenarioError."""
    specs = parse_faults(list(scenario.faults), source=str(scenario.source_path))
    for item in extra:
        specs.append(item if isinstance(item, FaultSpec) else parse_fault(item))
    return specs


class Lockstep:
    """One lockstep run, cycle by cycle: :meth:`step` advances one cycle, :meth:`result` sums up.

    ``faults`` are injected between the nodes or inside the machine
    (:mod:`cps_controller.sim.injection`).
    ``record_frames`` keeps every frame on the bus; ``record_series`` keeps the per-cycle rows;
    ``meter_energy`` runs the energy meter. Without them a run's memory stays flat (soak).
    A failing controller send is handled as the runtime does: BUS_ERROR (the core goes SAFE),
    the bus is closed and re-opened after ``bus.reopen_delay_ms``; frames meanwhile are lost.
    """

    def __init__(
        self,
        scenario: Scenario,
        cfg: CpsConfig,
        *,
        faults: Sequence[str | FaultSpec] = (),
        record_frames: bool = True,
        record_series: bool = True,
        meter_energy: bool = True,
    ) -> None:
        self.scenario = scenario
        self.cfg = cfg
        self.contract = contract = Contract.from_config(cfg)
        self.characteristic = characteristic = characteristic_from_config(cfg)
        self.controller = Controller(cfg, characteristic)
        self.machine = machine = build_machine(scenario, cfg, contract, characteristic)
        specs = scenario_faults(scenario, faults)
        self.plan = plan = build_plan(specs, contract,
                                      max_current_ma=cfg.valves.max_current_ma,
                                      seed=cfg.plant.seed if cfg.plant is not None else 0)
        if plan.plant:
            machine.node.faults = plan.plant
        if plan.joystick_loss_s is not None and plan.joystick_loss_s < machine.operator.loss_time_s:
            machine.operator.loss_time_s = plan.joystick_loss_s
            machine.operator.loss_mode = plan.joystick_loss_mode
        self.bus_faults = plan.bus
        self.in_port = InputPort(contract, cfg)
        self.out_port = OutputPort(contract)
        currents_id = int(contract.message("currents").frame_id)
        status_id = int(contract.message("status").frame_id)
        self.checker = InvariantChecker(cfg, {currents_id: "currents", status_id: "status"},
                                        status_id)
        channel = f"cps-lockstep-{next(_channel_numbers)}"
        self._ctrl_bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
        self._machine_bus = can.Bus(interface="virtual", channel=channel,
                                    preserve_timestamps=True)
        self.period_s = cfg.cycle.period_s
        self._period_ns = cfg.cycle.period_ns
        self._status_ns = round(cfg.can.status_period_ms * 1e6)
        self._reopen_s = cfg.bus.reopen_delay_ms * 1e-3
        self.n_cycles = max(1, round(scenario.duration_s / self.period_s))
        self.cycle = 0
        self.state = self.controller.initial_state()
        self.outputs: Outputs | None = None
        self.rows: list[tuple[Any, ...]] | None = [] if record_series else None
        self.frames: list[can.Message] | None = [] if record_frames else None
        self.meter_energy = meter_energy
        self.events: list[Event] = []
        self.events_dropped = 0
        self.states_seq: list[str] = [ControlState.O.name]
        self.transitions: list[dict[str, Any]] = []
        self.transition_count = 0
        self.fault_union = 0
        self.bus_errors = 0
        self.bus_down_cycles = 0
        self._bus_down_until_s: float | None = None
        self._last_state = ControlState.O
        self._to_machine = 0  # frames the controller put on the wire this cycle
        self._closed = False

    # -- the cycle ---------------------------------------------------------------------------

    def _wire(self, msg: can.Message, time_s: float, bus: can.BusABC) -> bool:
        """Put ``msg`` on the wire (through the bus faults); False if a fault dropped it."""
        on_wire = self.bus_faults.on_wire(msg, time_s) if self.bus_faults.enabled else msg
        if on_wire is None:
            return False
        bus.send(on_wire)
        if self.frames is not None:
            self.frames.append(on_wire)
        return True

    def _send(self, group: str, msg: can.Message, time_s: float) -> bool:
        """The controller's send; a failing send closes the bus like the runtime's does."""
        if self._bus_down_until_s is not None:
            return False
        if self.bus_faults.enabled and self.bus_faults.send_fails(group, time_s):
            self.bus_errors += 1
            self._bus_down_until_s = time_s + self._reopen_s
            return False
        if self._wire(msg, time_s, self._ctrl_bus):
            self._to_machine += 1
        return True

    def step(self) -> Outputs:
        """Run cycle ``self.cycle`` and advance; returns the controller's outputs."""
        k = self.cycle
        t = k * self._period_ns * 1e-9
        machine = self.machine
        plant = machine.plant
        node = machine.node
        if self.bus_faults.enabled:
            self.bus_faults.advance(t)
        wire = self._wire
        machine_bus = self._machine_bus
        to_ctrl = 0
        for sent in node.sense(t):
            to_ctrl += wire(sent, t, machine_bus)
        for sent in machine.operator.frames(t, plant.position_m):
            to_ctrl += wire(sent, t, machine_bus)
        down_until = self._bus_down_until_s
        if down_until is not None and t + 1e-9 >= down_until:
            self._bus_down_until_s = down_until = None  # re-opened: a fresh, empty bus
        bus_down = down_until is not None
        in_port = self.in_port
        # Lockstep in one thread: the virtual bus delivers synchronously, so the other endpoint
        # holds exactly the frames put on the wire this cycle. Receiving that many saves the
        # empty recv(0) that would prove the queue drained (it costs as much as a frame);
        # tests/test_sim_lockstep.py checks that nothing is ever left behind.
        ctrl_bus = self._ctrl_bus
        for _ in range(to_ctrl):
            received = ctrl_bus.recv(0)
            if received is None:
                break
            if not bus_down:
                in_port.feed(received, t)
        inputs = in_port.snapshot(k, t)
        if bus_down:
            self.bus_down_cycles += 1
            inputs = inputs._replace(external_faults=_BUS_ERROR)
        self.state, outputs, step_events = self.controller.step(self.state, inputs)
        checker = self.checker
        currents = self.out_port.currents_frame(outputs, t)
        checker.check_frame(k, currents)
        sent_currents = self._send("currents", currents, t)
        if status_due(k, self._period_ns, self._status_ns):
            status = self.out_port.status_frame(outputs, 0, t)
            checker.check_frame(k, status)
            if sent_currents:
                self._send("status", status, t)
        checker.end_cycle(k)
        for _ in range(self._to_machine):
            received = machine_bus.recv(0)
            if received is None:
                break
            node.on_frame(received, t)
        self._to_machine = 0
        node.advance(t)
        checker.check(k, inputs, outputs)
        if not k % COUNTER_CHECK_CYCLES:
            self.check_counters()
        if step_events:
            room = MAX_LISTED - len(self.events)
            if room >= len(step_events):
                self.events.extend(step_events)
            else:
                self.events.extend(step_events[:max(room, 0)])
                self.events_dropped += len(step_events) - max(room, 0)
        if outputs.state is not self._last_state:
            self.transition_count += 1
            if len(self.transitions) < MAX_LISTED:
                self.transitions.append(
                    {"t_s": round(t, 6), "from": self._last_state.name, "to": outputs.state.name}
                )
                self.states_seq.append(outputs.state.name)
            self._last_state = outputs.state
        self.fault_union |= outputs.fault_flags
        flows = plant.mean_flows_m3_s
        energy = machine.energy
        if self.meter_energy:
            energy.add(self.period_s, outputs.state.name, plant.pressure_s_pa, flows[0], flows[2],
                       plant.velocity_m_s, plant.load_force_n)
        if self.rows is not None:
            self.rows.append((
                t, plant.position_m, plant.velocity_m_s, outputs.velocity_desired_m_s,
                plant.pressure_a_pa, plant.pressure_b_pa, plant.pressure_s_pa,
                plant.pressure_t_pa, flows, tuple(plant.valves.effective_ma),
                outputs.currents_ma(), plant.load_force_n, outputs.metering, outputs.state,
                outputs.fault_flags, energy.cps_j, energy.apv_j, energy.reg_j,
            ))
        self.outputs = outputs
        self.cycle = k + 1
        return outputs

    def check_counters(self) -> None:
        """Counters of the controller's port, the plant node and the bus faults never go down."""
        k = self.cycle
        checker = self.checker
        checker.check_counters(k, "controller_rx", self.in_port.counters.as_dict())
        checker.check_counters(k, "plant_rx", dataclasses.asdict(self.machine.node.counters))
        checker.check_counters(k, "bus_faults", dataclasses.asdict(self.bus_faults.counters))

    def close(self) -> None:
        """Shut both virtual-bus endpoints down (idempotent)."""
        if not self._closed:
            self._closed = True
            self._ctrl_bus.shutdown()
            self._machine_bus.shutdown()

    def summary_extras(self) -> dict[str, Any]:
        """Faults injected and what they did, invariants by rule, bus-error handling."""
        return {
            "faults_injected": self.plan.describe(),
            "bus_faults": dataclasses.asdict(self.bus_faults.counters),
            "bus_errors": self.bus_errors,
            "bus_down_cycles": self.bus_down_cycles,
            "invariant_by_rule": dict(self.checker.by_rule),
            "events_dropped": self.events_dropped,
        }


def run_lockstep(
    scenario: Scenario,
    cfg: CpsConfig,
    *,
    faults: Sequence[str | FaultSpec] = (),
    record_frames: bool = True,
    progress: Callable[[float], None] | None = None,
    clock: Callable[[], float] = time.perf_counter,
) -> SimulationResult:
    """Run ``scenario`` under ``cfg`` to its end with ``faults`` injected (plus the scenario
    file's own); deterministic apart from ``wall_time_s``. Raises ScenarioError for a bad spec."""
    wall_start = clock()
    run = Lockstep(scenario, cfg, faults=faults, record_frames=record_frames)
    try:
        for k in range(run.n_cycles):
            run.step()
            if progress is not None and k % 256 == 0:
                progress(k * run.period_s)
        run.check_counters()
    finally:
        run.close()
    wall_time_s = clock() - wall_start
    machine = run.machine
    assert run.rows is not None
    series = _series(run.rows, cfg, run.characteristic, machine.velocity_desired_at)
    checker = run.checker
    fault_union = run.fault_union
    summary = _summary(scenario, cfg, series, run.n_cycles * run.period_s, wall_time_s,
                       run.states_seq, run.transitions, fault_union, machine, run.in_port,
                       checker)
    summary["transition_count"] = run.transition_count
    if checker.violation_count:
        summary["faults"].append(INVARIANT_FLAG)
    summary.update(run.summary_extras())
    events = [*run.events, *checker.events]
    return SimulationResult(scenario, cfg, series, run.frames or [], summary, events)


def _series(
    rows: list[tuple[Any, ...]], cfg: CpsConfig, characteristic: Any,
    velocity_at: Callable[[float], float] | None,
) -> dict[str, list[float]]:
    """Columns in engineering units from the raw per-cycle rows (work kept out of the loop)."""
    a_p = cfg.cylinder.piston_area_m2
    a_r = cfg.cylinder.rod_area_m2
    opening = characteristic.opening
    series: dict[str, list[float]] = {key: [] for key in SERIES_KEYS}
    for (t, x, v, vd, pa, pb, ps, pt, flows, effective, currents, load, metering, state,
         flags, e_cps, e_apv, e_reg) in rows:
        v_scenario = velocity_at(t) if velocity_at is not None else math.nan
        values = (
            t, x * 1e3, v * 1e3, vd * 1e3, v_scenario * 1e3,
            pa * PA_TO_BAR, pb * PA_TO_BAR, ps * PA_TO_BAR, pt * PA_TO_BAR,
            *(q * M3_S_TO_L_MIN for q in flows),
            *(opening(i) for i in effective),
            *currents,
            load * 1e-3, (pa * a_p - pb * a_r) * 1e-3, metering, float(int(state)),
            float(flags), e_cps * 1e-3, e_apv * 1e-3, e_reg * 1e-3,
        )
        for key, value in zip(SERIES_KEYS, values, strict=True):
            series[key].append(value)
    return series


def _rms(values: list[float]) -> float:
    return math.sqrt(sum(v * v for v in values) / len(values)) if values else 0.0


def _summary(
    scenario: Scenario, cfg: CpsConfig, series: dict[str, list[float]], simulated_s: float,
    wall_s: float, states_seq: list[str], transitions: list[dict[str, Any]], fault_union: int,
    machine: Any, in_port: InputPort, checker: InvariantChecker,
) -> dict[str, Any]:
    errors = [v - vd for v, vd in zip(series["v_mm_s"], series["v_desired_mm_s"], strict=True)]
    totals = machine.energy.totals
    sample = machine.plant.sample()
    phases = [
        {"state": p.phase, "start_s": round(p.start_s, 6), "end_s": round(p.end_s, 6),
         "energy_cps_J": p.cps_j, "energy_apv_J": p.apv_j, "energy_reg_J": p.reg_j}
        for p in machine.energy.phases
    ]
    pressures = series["p_a_bar"] + series["p_b_bar"]
    return {
        "scenario": scenario.name,
        "config": cfg.name,
        "simulated_time_s": simulated_s,
        "wall_time_s": wall_s,
        "speed_factor": simulated_s / wall_s if wall_s > 0 else math.inf,
        "cycles": len(series["t_s"]),
        "states_sequence": states_seq,
        "transitions": transitions,
        "transition_count": len(transitions),
        "velocity_rms_error_mm_s": _rms(errors),
        "max_velocity_error_mm_s": max((abs(e) for e in errors), default=0.0),
        "min_pressure_bar": min(pressures) if pressures else math.nan,
        "max_pressure_bar": max(pressures) if pressures else math.nan,
        "cavitation_events": sample.cavitation_events,
        "cavitation_cycles": sample.cavitation_cycles,
        "energy_cps_J": totals.cps_j,
        "energy_apv_J": totals.apv_j,
        "energy_reg_J": totals.reg_j,
        "energy_phases": phases,
        "faults": [f.name for f in FaultFlag if f.value and fault_union & f.value],
        "final_position_mm": sample.position_m * 1e3,
        "final_currents_ma": [series[k][-1] for k in ("i_pa_ma", "i_at_ma", "i_pb_ma", "i_bt_ma")],
        "controller_rx": in_port.counters.as_dict(),
        "plant_rx": dataclasses.asdict(machine.node.counters),
        "invariant_violations": checker.violation_count,
        "invariant_examples": checker.examples,
    }


def write_outputs(result: SimulationResult, out_dir: Path, *, figure: bool = True) -> list[Path]:
    """traffic.blf, series.csv, summary.json and (with matplotlib) figure.png in ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    blf_path = out_dir / "traffic.blf"
    with can.BLFWriter(blf_path) as writer:
        for msg in result.frames:
            writer.on_message_received(msg)
    written.append(blf_path)
    csv_path = out_dir / "series.csv"
    with csv_path.open("w", newline="", encoding="utf-8") as handle:
        out = csv.writer(handle)
        out.writerow(SERIES_KEYS)
        columns = [result.series[key] for key in SERIES_KEYS]
        for row in zip(*columns, strict=True):
            out.writerow([f"{v:.6g}" for v in row])
    written.append(csv_path)
    summary_path = out_dir / "summary.json"
    summary_path.write_text(json.dumps(result.summary, indent=2, default=str) + "\n",
                            encoding="utf-8")
    written.append(summary_path)
    if figure:
        try:
            from cps_controller.sim.plots import write_figure
        except ImportError:  # pragma: no cover - matplotlib is the plots extra
            return written
        fig_path = out_dir / "figure.png"
        try:
            write_figure(result.series, fig_path, f"{result.scenario.name}: "
                         f"{result.scenario.description}")
        except ImportError:
            return written
        written.append(fig_path)
    return written
