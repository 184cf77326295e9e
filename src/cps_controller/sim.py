"""Lockstep simulation: the controller and the simulated excavator over python-can's virtual bus.

Two virtual-bus endpoints share one in-process channel: the controller's, and the machine's
(plant node + operator). Time is simulated: cycle k runs at t_k = k * period, and every frame is
stamped with t_k (``preserve_timestamps``), so a run is deterministic bit for bit and its BLF
replays onto the same cycle grid. Per cycle:

1. machine side sends its sensor frames (chamber, position every cycle, supply every 10 ms)
   and the operator's joystick frame (10 ms), all sampled at t_k;
2. the controller drains its endpoint into the input port, snapshots ``Inputs``, steps the
   core, sends ``CPS_ValveCurrents`` (and ``CPS_Status`` by :func:`schedule.status_due`);
3. the machine drains the currents into the valve drivers and integrates [t_k, t_k + period].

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
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can

from cps_controller.canio.contract import Contract
from cps_controller.canio.port import InputPort, OutputPort
from cps_controller.config import CpsConfig
from cps_controller.core.controller import Controller
from cps_controller.core.types import ControlState, Event, FaultFlag
from cps_controller.errors import ScenarioError
from cps_controller.invariants import InvariantChecker
from cps_controller.plant.build import build_machine
from cps_controller.plant.scenario import Scenario, load_scenario
from cps_controller.schedule import status_due
from cps_controller.valvemap_io import characteristic_from_config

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
    """Where a scenario given by name is looked up: ./config/scenarios, then the source tree's."""
    here = Path(__file__).resolve()
    return [Path.cwd() / "config" / "scenarios", here.parents[2] / "config" / "scenarios"]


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
    cfg = scenario.load_parameters(config_overrides)
    return scenario, cfg


def run_lockstep(
    scenario: Scenario,
    cfg: CpsConfig,
    *,
    record_frames: bool = True,
    progress: Callable[[float], None] | None = None,
    clock: Callable[[], float] = time.perf_counter,
) -> SimulationResult:
    """Run ``scenario`` under ``cfg`` to its end; deterministic apart from ``wall_time_s``."""
    wall_start = clock()
    contract = Contract.from_config(cfg)
    characteristic = characteristic_from_config(cfg)
    controller = Controller(cfg, characteristic)
    machine = build_machine(scenario, cfg, contract, characteristic)
    in_port = InputPort(contract, cfg)
    out_port = OutputPort(contract)
    checker = InvariantChecker(cfg)
    channel = f"cps-lockstep-{next(_channel_numbers)}"
    ctrl_bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
    machine_bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)

    period_s = cfg.cycle.period_s
    period_ns = cfg.cycle.period_ns
    status_ns = round(cfg.can.status_period_ms * 1e6)
    n_cycles = max(1, round(scenario.duration_s / period_s))
    rows: list[tuple[Any, ...]] = []
    frames: list[can.Message] = []
    events: list[Event] = []
    state = controller.initial_state()
    plant = machine.plant
    node = machine.node
    operator = machine.operator
    energy = machine.energy
    velocity_at = machine.velocity_desired_at
    states_seq: list[str] = [ControlState.O.name]
    transitions: list[dict[str, Any]] = []
    fault_union = 0
    last_state = ControlState.O
    rec = frames.append if record_frames else None
    try:
        for k in range(n_cycles):
            t = k * period_ns * 1e-9
            for sent in node.sense(t) + operator.frames(t, plant.position_m):
                machine_bus.send(sent)
                if rec is not None:
                    rec(sent)
            while (received := ctrl_bus.recv(0)) is not None:
                in_port.feed(received, t)
            inputs = in_port.snapshot(k, t)
            state, outputs, step_events = controller.step(state, inputs)
            currents = out_port.currents_frame(outputs, t)
            ctrl_bus.send(currents)
            if rec is not None:
                rec(currents)
            if status_due(k, period_ns, status_ns):
                status = out_port.status_frame(outputs, 0, t)
                ctrl_bus.send(status)
                if rec is not None:
                    rec(status)
            while (received := machine_bus.recv(0)) is not None:
                node.on_frame(received, t)
            node.advance(t)
            flows = plant.mean_flows_m3_s
            effective = tuple(plant.valves.effective_ma)
            checker.check(k, inputs, outputs)
            if step_events:
                events.extend(step_events)
            if outputs.state is not last_state:
                transitions.append(
                    {"t_s": round(t, 6), "from": last_state.name, "to": outputs.state.name}
                )
                states_seq.append(outputs.state.name)
                last_state = outputs.state
            fault_union |= outputs.fault_flags
            energy.add(period_s, outputs.state.name, plant.pressure_s_pa, flows[0], flows[2],
                       plant.velocity_m_s, plant.load_force_n)
            rows.append((
                t, plant.position_m, plant.velocity_m_s, outputs.velocity_desired_m_s,
                plant.pressure_a_pa, plant.pressure_b_pa, plant.pressure_s_pa, plant.pressure_t_pa,
                flows, effective, outputs.currents_ma(), plant.load_force_n, outputs.metering,
                outputs.state, outputs.fault_flags, energy.cps_j, energy.apv_j, energy.reg_j,
            ))
            if progress is not None and k % 256 == 0:
                progress(t)
    finally:
        ctrl_bus.shutdown()
        machine_bus.shutdown()
    wall_time_s = clock() - wall_start
    series = _series(rows, cfg, characteristic, velocity_at)
    summary = _summary(scenario, cfg, series, n_cycles * period_s, wall_time_s, states_seq,
                       transitions, fault_union, machine, in_port, checker)
    return SimulationResult(scenario, cfg, series, frames, summary, events)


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
            from cps_controller.plots import write_figure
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
