#!/usr/bin/env python3
"""Physics fidelity figures of docs/validation.md, regenerated from lockstep runs, printed as JSON.

Every number the validation document quotes about tracking, toggling, the II -> III reversal,
energy per phase and the bucket stick's power comes from here:

    .venv/bin/python tools/physics_report.py [--section NAME ...]

Sections: ``tracking`` (per phase, new and old reading of t_V; what the IV -> I_R spike depends
on; the tensile run's braking pressure), ``readings`` (the compressive run under several
readings of t_V), ``toggling`` (50 kg and 500 kg with transition management off and on, the
dwell, the mass sweep),
``reversal`` (the II -> III change of compressive), ``energy`` (per phase, the paper's
per-phase claims as ratios), ``bucket_stick`` (peak power, the velocity the paper's 4.5 kW
implies, the Table A1b limits, a run at that speed), ``sensor_fault`` (highest pressure).
Runs are deterministic (simulated clock); only the wall time of a run varies. The helpers are
pure functions of a run's series and summary, shared with tests/test_plant_fidelity.py.
"""

from __future__ import annotations

import argparse
import itertools
import json
import math
import statistics
import sys
from functools import cache
from typing import Any

from cps_controller.core.types import ControlState
from cps_controller.cycle.parts import characteristic_from_config
from cps_controller.sim.lockstep import SimulationResult, run_lockstep
from cps_controller.sim.runs import load_run

#: The old reading of t_V: first-order lag with tau = t_V on the current (before the map).
OLD_READING = ("plant.valve_lag=current", "plant.valve_response_time_constants=1")
#: No transition management (``transitions.enabled = false``): Table 1 with the loss-aware
#: limits and the saturation exit, none of the measures against toggling (docs/transitions.md).
UNMANAGED = ("transitions.enabled=false",)
#: Management on with every measure against toggling (hysteresis, dwell, cross-over window,
#: metering ramp) at zero: must be the same run as UNMANAGED, cycle for cycle.
MEASURES_ZERO = (
    "transitions.force_hysteresis_kn=0",
    "transitions.min_dwell_ms=0",
    "transitions.crossover_ms=0",
    "transitions.opening_ramp_ms=0",
    # the switching-rate limit (issue 16) at its highest: at 1000 Hz it never holds a valve
    # (at most one opening per 1.5 ms cycle is all a cycle can do)
    "transitions.max_switch_rate_hz=1000",
)
SPIKE_WINDOW_S = 0.15  # a state change's spike: the largest error within this after it
STEADY_S = 0.15  # "steady": v_d and the state unchanged for at least this long
BAND_MM_S = 5.0  # "a perfect match": |v - v_d| within this
TOGGLE_WINDOW_S = 0.2  # a return to the state left less than this before is a toggle
PAPER_LIFT_POWER_W = 4500.0  # Fig. 9b: "a peak consumption of approximately 4.5 kW"
STATE_NAMES = {int(s): s.name for s in ControlState}


@cache
def run(name: str, overrides: tuple[str, ...] = ()) -> SimulationResult:
    """The lockstep run of scenario ``name`` with ``overrides`` (cached per process)."""
    scenario, cfg = load_run(name, list(overrides))
    return run_lockstep(scenario, cfg)


def _moving_errors(series: dict[str, list[float]], i0: int, i1: int) -> list[float]:
    """v - v_d (mm/s) over cycles i0..i1-1 where the controller's v_d is not zero."""
    v, vd = series["v_mm_s"], series["v_desired_mm_s"]
    return [v[k] - vd[k] for k in range(i0, i1) if vd[k] != 0.0]


def _stats(errors: list[float]) -> dict[str, float]:
    if not errors:
        return {"cycles": 0, "median_abs_mm_s": 0.0, "rms_mm_s": 0.0, "max_abs_mm_s": 0.0}
    absolute = [abs(e) for e in errors]
    return {
        "cycles": len(errors),
        "median_abs_mm_s": statistics.median(absolute),
        "rms_mm_s": math.sqrt(sum(e * e for e in errors) / len(errors)),
        "max_abs_mm_s": max(absolute),
    }


def segments(series: dict[str, list[float]]) -> list[tuple[str, int, int]]:
    """Maximal runs of one controller state: (name, first cycle, one past the last)."""
    states = series["state"]
    out: list[tuple[str, int, int]] = []
    start = 0
    for k in range(1, len(states) + 1):
        if k == len(states) or states[k] != states[start]:
            out.append((STATE_NAMES[int(states[start])], start, k))
            start = k
    return out


def steady_mask(series: dict[str, list[float]], constant_load: bool = False) -> list[bool]:
    """Cycles where v_d (not 0) and the state have not changed for STEADY_S.

    What the paper's "perfect match in most phases" is about: no ramp of the command and no
    state change just before. A load ramp still counts unless ``constant_load`` (then the
    external load must also have been constant for STEADY_S: the open-loop drive sees a
    changing load through the valves' lag).
    """
    t, vd, state = series["t_s"], series["v_desired_mm_s"], series["state"]
    load = series["f_load_kn"]
    out = []
    since = 0  # first cycle of the present (v_d, state[, load]) combination
    for k in range(len(t)):
        if k and (vd[k] != vd[k - 1] or state[k] != state[k - 1]
                  or (constant_load and load[k] != load[k - 1])):
            since = k
        out.append(vd[k] != 0.0 and t[k] - t[since] >= STEADY_S)
    return out


def steady_errors(series: dict[str, list[float]], constant_load: bool = False) -> list[float]:
    """v - v_d (mm/s) in the cycles of :func:`steady_mask`."""
    v, vd = series["v_mm_s"], series["v_desired_mm_s"]
    mask = steady_mask(series, constant_load)
    return [v[k] - vd[k] for k in range(len(v)) if mask[k]]


def within_share(errors: list[float], band_mm_s: float) -> float:
    """Share of ``errors`` (0..1) with |e| <= band_mm_s."""
    return sum(1 for e in errors if abs(e) <= band_mm_s) / len(errors) if errors else math.nan


def tracking(series: dict[str, list[float]], min_phase_s: float = 0.0) -> dict[str, Any]:
    """Velocity error while moving (v_d != 0): the whole run and each state's phase.

    Per phase: median |e|, RMS e, max |e| (mm/s) over its moving cycles, the spike (largest
    |e| within SPIKE_WINDOW_S after the phase began, signed, with its time) and the RMS of the
    rest of the phase. Phases shorter than ``min_phase_s`` are left out of the list.
    """
    t = series["t_s"]
    e_all = _moving_errors(series, 0, len(t))
    phases = []
    for name, i0, i1 in segments(series):
        if t[i1 - 1] - t[i0] < min_phase_s:
            continue
        errors = _moving_errors(series, i0, i1)
        if not errors:
            continue
        cut = i0
        while cut < i1 and t[cut] < t[i0] + SPIKE_WINDOW_S:
            cut += 1
        window = [(series["v_mm_s"][k] - series["v_desired_mm_s"][k], t[k]) for k in range(i0, cut)]
        spike, spike_t = max(window, key=lambda item: abs(item[0])) if window else (0.0, t[i0])
        rest = _moving_errors(series, cut, i1)
        speeds = series["v_mm_s"][i0:i1]
        phases.append({
            "state": name,
            "start_s": round(t[i0], 4),
            "end_s": round(t[i1 - 1], 4),
            **_stats(errors),
            "spike_mm_s": spike,
            "spike_t_s": round(spike_t, 4),
            "rms_after_spike_mm_s": _stats(rest)["rms_mm_s"],
            "fastest_mm_s": max(speeds, key=abs),
        })
    share = f"share_within_{BAND_MM_S:g}_mm_s"
    out: dict[str, Any] = {"run": {**_stats(e_all), share: within_share(e_all, BAND_MM_S)}}
    for key, errors in (("steady", steady_errors(series)),
                        ("steady_constant_load", steady_errors(series, constant_load=True))):
        out[key] = {**_stats(errors), share: within_share(errors, BAND_MM_S)}
    out["phases"] = phases
    return out


def moving_changes(summary: dict[str, Any]) -> list[dict[str, Any]]:
    """State changes between two moving states (no O in between)."""
    return [tr for tr in summary["transitions"] if "O" not in (tr["from"], tr["to"])]


def toggles(summary: dict[str, Any], window_s: float = TOGGLE_WINDOW_S) -> list[float]:
    """Times of the toggles of Fig. 6a: changes back to the moving state left less than
    ``window_s`` before (A -> B -> A with B shorter than the window)."""
    out = []
    changes = moving_changes(summary)
    for prev, cur in itertools.pairwise(changes):
        if (cur["to"] == prev["from"] and cur["from"] == prev["to"]
                and cur["t_s"] - prev["t_s"] < window_s):
            out.append(float(cur["t_s"]))
    return out


def switching(summary: dict[str, Any]) -> dict[str, Any]:
    """Transition count, changes between moving states, toggles and when they happened."""
    times = toggles(summary)  # the run lists up to 1000 transitions: enough for these runs
    return {
        "transitions": summary["transition_count"],
        "moving_changes": len(moving_changes(summary)),
        "toggles": len(times),
        "first_toggle_s": times[0] if times else None,
        "last_toggle_s": times[-1] if times else None,
        "toggle_times_s": times,
        "states": summary["states_sequence"][:12],
        "velocity_rms_error_mm_s": summary["velocity_rms_error_mm_s"],
    }


def reversal(series: dict[str, list[float]], t0_s: float, t1_s: float) -> dict[str, float]:
    """Largest velocity (mm/s, + = extending) between t0 and t1 while v_d < 0, with its time."""
    best_v, best_t = -math.inf, math.nan
    for t, v, vd in zip(series["t_s"], series["v_mm_s"], series["v_desired_mm_s"], strict=True):
        if t0_s <= t <= t1_s and vd < 0.0 and v > best_v:
            best_v, best_t = v, t
    return {"max_velocity_mm_s": best_v, "at_s": round(best_t, 4)}


def supply_power_w(series: dict[str, list[float]]) -> list[float]:
    """CPS power drawn from the supply per cycle, p_S (q_PA + q_PB)^+ (W), as the energy meter."""
    out = []
    for ps, qa, qb in zip(series["p_s_bar"], series["q_pa_l_min"], series["q_pb_l_min"],
                          strict=True):
        q = (qa + qb) / 60_000.0
        out.append(ps * 1e5 * q if q > 0.0 else 0.0)
    return out


def power_by_state(series: dict[str, list[float]]) -> dict[str, dict[str, float]]:
    """Peak supply power (W) per state with the time and velocity (mm/s) at the peak."""
    power = supply_power_w(series)
    out: dict[str, dict[str, float]] = {}
    for k, p in enumerate(power):
        name = STATE_NAMES[int(series["state"][k])]
        if name not in out or p > out[name]["peak_w"]:
            out[name] = {"peak_w": p, "at_s": round(series["t_s"][k], 4),
                         "velocity_mm_s": series["v_mm_s"][k]}
    return out


def energy_claims(result: SimulationResult) -> list[dict[str, Any]]:
    """Each phase's CPS / APV energy ratio, over the whole phase and over its steady cycles
    (:func:`steady_mask` with constant load: no entry transient, no load ramp).

    The paper: braking (II, IV) ~0, force mode (I_F) and III 1 (as conventional), rapid mode
    (I_R) (A_P - A_R) / A_P, the share of the piston flow the supply delivers when the rod
    side feeds the piston side (:func:`expected_ratio`).
    """
    series = result.series
    t, e_cps, e_apv = series["t_s"], series["e_cps_kj"], series["e_apv_kj"]
    mask = steady_mask(series, constant_load=True)
    out = []
    for p in result.summary["energy_phases"]:
        apv = float(p["energy_apv_J"])
        cps = float(p["energy_cps_J"])
        # Split the phase: its first SPIKE_WINDOW_S (the change), the steady cycles, the rest
        # (ramps of v_d or of the load).
        parts = {"entry": [0.0, 0.0], "steady": [0.0, 0.0], "other": [0.0, 0.0]}
        for k in range(1, len(t)):
            # Row k is cycle k, stamped at its start; its energy is e[k] - e[k - 1]. The
            # summary rounds phase times to 1 us: compare with half a microsecond of slack.
            if not p["start_s"] - 5e-7 <= t[k] < p["end_s"] - 5e-7:
                continue
            key = ("entry" if t[k] < p["start_s"] + SPIKE_WINDOW_S
                   else "steady" if mask[k] else "other")
            parts[key][0] += (e_cps[k] - e_cps[k - 1]) * 1e3
            parts[key][1] += (e_apv[k] - e_apv[k - 1]) * 1e3
        row: dict[str, Any] = {
            "state": p["state"], "start_s": p["start_s"], "end_s": p["end_s"],
            "cps_J": cps, "apv_J": apv, "reg_J": float(p["energy_reg_J"]),
            "cps_over_apv": cps / apv if apv > 0.0 else math.nan,
        }
        for key, (part_cps, part_apv) in parts.items():
            row[f"{key}_cps_J"] = part_cps
            row[f"{key}_apv_J"] = part_apv
            row[f"{key}_cps_over_apv"] = part_cps / part_apv if part_apv > 0.0 else math.nan
        out.append(row)
    return out


def expected_ratio(state: str, piston_area_m2: float, rod_area_m2: float) -> float | None:
    """The paper's CPS / APV ratio for a phase in ``state`` (None: no claim)."""
    if state in ("II", "IV"):
        return 0.0
    if state in ("I_F", "III"):
        return 1.0
    if state == "I_R":
        return (piston_area_m2 - rod_area_m2) / piston_area_m2
    return None


def bucket_stick_limits(name: str = "bucket_stick") -> dict[str, float]:
    """Speeds the Table A1b valves allow, and the one the paper's 4.5 kW implies (mm/s).

    Lowering (IV): chamber A sucks A_P v through the fully open V_AT from the lifted tank, so
    p_A = p_T - p_N (A_P v / Q_full)^2 reaches the vapour limit at
    v = Q_full sqrt((p_T - p_cav) / p_N) / A_P. Lifting (III): the supply delivers A_R v into
    B, so the power is p_S A_R v and 4.5 kW means v = 4.5 kW / (p_S A_R). The highest lifting
    speed with both valves fully open against the gravity pull F solves
    (p_S - k_B v^2) A_R - (p_T + k_A v^2) A_P = |F| + d_v v (k = p_N (A / Q_full)^2).
    """
    scenario, cfg = load_run(name)
    ch = characteristic_from_config(cfg)
    p_n = cfg.valves.nominal_pressure_drop_pa
    q_full = ch.flow_m3_s(ch.max_current_ma, p_n)
    a_p, a_r = cfg.cylinder.piston_area_m2, cfg.cylinder.rod_area_m2
    p_s, p_t = cfg.supply.supply_pressure_pa, cfg.supply.tank_pressure_pa
    assert cfg.plant is not None
    p_cav = cfg.plant.cavitation_pressure_bar * 1e5
    d_v = cfg.plant.viscous_damping_ns_m
    lower = q_full * math.sqrt((p_t - p_cav) / p_n) / a_p
    implied = PAPER_LIFT_POWER_W / (p_s * a_r)
    k_a = p_n * (a_p / q_full) ** 2
    k_b = p_n * (a_r / q_full) ** 2
    quad = k_b * a_r + k_a * a_p

    def lift_max(pull_n: float) -> float:
        c = p_s * a_r - p_t * a_p - pull_n
        return (-d_v + math.sqrt(d_v * d_v + 4.0 * quad * c)) / (2.0 * quad) if c > 0 else 0.0

    gravity = scenario.load.gravity
    peak_pull_n = 0.0 if gravity is None else gravity.peak_force_kn * 1e3
    return {
        "full_flow_l_min_at_p_n": q_full * 60_000.0,
        "lowering_cavitation_limit_mm_s": lower * 1e3,
        "lifting_velocity_for_4_5_kw_mm_s": implied * 1e3,
        "lifting_limit_at_peak_pull_mm_s": lift_max(peak_pull_n) * 1e3,
        "lifting_limit_without_pull_mm_s": lift_max(0.0) * 1e3,
        "supply_power_per_mm_s_w": p_s * a_r * 1e-3,
        "peak_pull_kn": peak_pull_n * 1e-3,
    }


def braking_pressure(series: dict[str, list[float]], load_kn: float) -> dict[str, float]:
    """Lowest p_A (bar a) in IV with the load at or beyond ``load_kn`` (tensile, < 0): over all
    such cycles (with its time and velocity) and over the steady ones."""
    pa, t, v, load = series["p_a_bar"], series["t_s"], series["v_mm_s"], series["f_load_kn"]
    mask = steady_mask(series, constant_load=True)
    iv = int(ControlState.IV)
    cycles = [k for k in range(len(t)) if series["state"][k] == iv and load[k] <= load_kn]
    if not cycles:
        return {}
    low = min(cycles, key=lambda k: pa[k])
    steady = [pa[k] for k in cycles if mask[k]]
    return {"min_p_a_bar": pa[low], "at_s": round(t[low], 4), "velocity_mm_s": v[low],
            "steady_min_p_a_bar": min(steady) if steady else math.nan}


def section_tracking() -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name in ("compressive", "tensile", "inertia", "bucket_stick"):
        for label, overrides in (("new", ()), ("old", OLD_READING)):
            result = run(name, overrides)
            out[f"{name}/{label}"] = tracking(result.series, min_phase_s=0.05)
            if name == "tensile":
                out[f"{name}/{label}"]["loaded_braking"] = braking_pressure(result.series, -9.0)
    # Does the IV -> I_R spike depend on the cross-over window or the metering ramp-in?
    for label, overrides in (
        ("spike/default (crossover 9 ms, ramp 30 ms)", ()),
        ("spike/ramp 0 ms", ("transitions.opening_ramp_ms=0",)),
        ("spike/crossover 20 ms", ("transitions.crossover_ms=20",)),
        ("spike/crossover 30 ms, ramp 0 ms",
         ("transitions.crossover_ms=30", "transitions.opening_ramp_ms=0")),
    ):
        phases = tracking(run("compressive", overrides).series, min_phase_s=0.5)["phases"]
        i_r = next(p for p in phases if p["state"] == "I_R")
        out[label] = {"spike_mm_s": i_r["spike_mm_s"], "at_s": i_r["spike_t_s"]}
    return out


def section_readings() -> dict[str, Any]:
    readings = {
        "opening, tau = t_V/3 (default)": (),
        "opening, tau = t_V/2.3 (90 %)": ("plant.valve_response_time_constants=2.302585",),
        "opening, tau = t_V": ("plant.valve_response_time_constants=1",),
        "current, tau = t_V/3": ("plant.valve_lag=current",),
        "current, tau = t_V (old)": OLD_READING,
    }
    out = {}
    for label, overrides in readings.items():
        s = run("compressive", overrides).summary
        series = run("compressive", overrides).series
        out[label] = {**tracking(series)["run"], "transitions": s["transition_count"],
                      "reversal_II_III": reversal(series, 5.0, 6.0)}
    return out


def iv_speed_limit_mm_s(result: SimulationResult) -> float:
    """Highest unloaded speed of IV (mm/s): the lifted tank pressure's F_0 = p_T (A_P - A_R)
    against the losses of the fully open V_AT and V_BT and the damping,
    F_0 = p_N (A_P^3 + A_R^3) v^2 / Q_full^2 + d_v v."""
    cfg = result.cfg
    ch = characteristic_from_config(cfg)
    p_n = cfg.valves.nominal_pressure_drop_pa
    q_full = ch.flow_m3_s(ch.max_current_ma, p_n)
    a_p, a_r = cfg.cylinder.piston_area_m2, cfg.cylinder.rod_area_m2
    assert cfg.plant is not None
    d_v = cfg.plant.viscous_damping_ns_m
    f0 = cfg.supply.tank_pressure_pa * (a_p - a_r)
    quad = p_n * (a_p**3 + a_r**3) / q_full**2
    return (-d_v + math.sqrt(d_v * d_v + 4.0 * quad * f0)) / (2.0 * quad) * 1e3


def rapid_mode_force(result: SimulationResult, after_s: float = 0.3) -> dict[str, float]:
    """What Table 1 sees right after the first IV -> I_R of a run: the lowest and the median
    estimated force F = p_A A_P - p_B A_R (kN) in I_R within ``after_s``, against F_0 and the
    loss-aware limit F_0 - loss(v_d) at the run's top speed (kN)."""
    cfg = result.cfg
    series = result.series
    ch = characteristic_from_config(cfg)
    p_n = cfg.valves.nominal_pressure_drop_pa
    q_full = ch.flow_m3_s(ch.max_current_ma, p_n)
    a_p, a_r = cfg.cylinder.piston_area_m2, cfg.cylinder.rod_area_m2
    f0 = cfg.supply.tank_pressure_pa * (a_p - a_r)
    v_top = max(series["v_desired_mm_s"]) * 1e-3
    loss = p_n * (a_p**3 + a_r**3) * v_top**2 / q_full**2
    t, state, force = series["t_s"], series["state"], series["f_estimated_kn"]
    i_r, iv = int(ControlState.I_R), int(ControlState.IV)
    start = next((k for k in range(1, len(t)) if state[k] == i_r and state[k - 1] == iv), -1)
    window = [force[k] for k in range(start, len(t))
              if start >= 0 and t[k] < t[start] + after_s and state[k] == i_r]
    return {
        "f0_kn": f0 * 1e-3,
        "loss_at_top_speed_kn": loss * 1e-3,
        "loss_aware_limit_kn": (f0 - loss) * 1e-3,
        "min_force_in_i_r_kn": min(window) if window else math.nan,
        "median_force_in_i_r_kn": statistics.median(window) if window else math.nan,
        "iv_speed_limit_mm_s": iv_speed_limit_mm_s(result),
    }


def section_toggling() -> dict[str, Any]:
    rules = {"unmanaged": UNMANAGED, "managed": ()}
    out: dict[str, Any] = {}
    for name in ("compressive", "tensile", "inertia"):
        for rule, overrides in rules.items():
            for label, reading in (("new", ()), ("old", OLD_READING)):
                out[f"{name}/{rule}/{label}"] = switching(run(name, overrides + reading).summary)
    for dwell in (60, 80, 100):
        res = run("inertia", (f"transitions.min_dwell_ms={dwell}",))
        out[f"inertia/managed/new/dwell {dwell} ms"] = switching(res.summary)
    for mass in (50, 100, 200, 500):
        res = run("inertia", (*UNMANAGED, f"plant.mass_kg={mass}"))
        out[f"inertia/unmanaged/new/{mass}kg"] = {**switching(res.summary),
                                                  **rapid_mode_force(res)}
    return out


def valve_handover(series: dict[str, list[float]], into: str, opening: str, closing: str,
                   threshold: float = 0.01) -> dict[str, float]:
    """At the first change into state ``into``: the command of valve ``opening`` (mA) and how
    long (s) until its opening passes ``threshold`` and until ``closing``'s drops below it."""
    t, state = series["t_s"], series["state"]
    code = int(ControlState[into])
    k0 = next((k for k in range(1, len(t)) if state[k] == code and state[k - 1] != code), -1)
    if k0 < 0:
        return {}
    xi_open, xi_close = series[f"xi_{opening}"], series[f"xi_{closing}"]
    opened = next((k for k in range(k0, len(t)) if xi_open[k] > threshold), len(t) - 1)
    closed = next((k for k in range(k0, len(t)) if xi_close[k] < threshold), len(t) - 1)
    return {
        "t_change_s": round(t[k0], 4),
        f"command_{opening}_ma": series[f"i_{opening}_ma"][k0],
        f"{opening}_opens_after_s": round(t[opened] - t[k0], 4),
        f"{closing}_closed_after_s": round(t[closed] - t[k0], 4),
    }


def section_reversal() -> dict[str, Any]:
    out = {}
    for label, overrides in (("new", ()), ("old", OLD_READING)):
        series = run("compressive", overrides).series
        out[label] = {**reversal(series, 5.0, 6.0),
                      **valve_handover(series, "III", "pb", "bt")}
    return out


def section_energy() -> dict[str, Any]:
    out: dict[str, Any] = {}
    for name in ("compressive", "tensile", "bucket_stick"):
        for label, overrides in (("new", ()), ("old", OLD_READING)):
            result = run(name, overrides)
            cyl = result.cfg.cylinder
            phases = energy_claims(result)
            for p in phases:
                p["paper_ratio"] = expected_ratio(str(p["state"]), cyl.piston_area_m2,
                                                  cyl.rod_area_m2)
            s = result.summary
            out[f"{name}/{label}"] = {
                "total_cps_J": s["energy_cps_J"], "total_apv_J": s["energy_apv_J"],
                "total_reg_J": s["energy_reg_J"], "phases": phases,
            }
    return out


def section_bucket_stick() -> dict[str, Any]:
    limits = bucket_stick_limits()
    out: dict[str, Any] = {"limits": limits}
    implied = limits["lifting_velocity_for_4_5_kw_mm_s"]
    for label, overrides in (
        ("new", ()),
        ("old", OLD_READING),
        (f"amplitude {implied:.0f} mm/s", (f"scenario.trajectory.amplitude_mm_s={implied:.1f}",)),
    ):
        result = run("bucket_stick", overrides)
        s = result.summary
        fallback = [tr["t_s"] for tr in s["transitions"] if tr["to"] == "FALLBACK"]
        out[label] = {
            "faults": s["faults"],
            "first_fallback_s": fallback[0] if fallback else None,
            "power_by_state": power_by_state(result.series),
            "cavitation_events": s["cavitation_events"],
            "cavitation_cycles": s["cavitation_cycles"],
            "min_pressure_bar": s["min_pressure_bar"],
            "velocity": tracking(result.series)["run"],
            "states": s["states_sequence"][:12],
        }
    return out


def section_sensor_fault() -> dict[str, Any]:
    """Highest chamber pressure of the sensor-fault run and where (the I_R -> FALLBACK peak)."""
    out = {}
    for label, overrides in (("new", ()), ("old", OLD_READING)):
        series = run("sensor_fault", overrides).series
        k = max(range(len(series["t_s"])), key=lambda j: series["p_b_bar"][j])
        out[label] = {"max_p_b_bar": series["p_b_bar"][k], "at_s": round(series["t_s"][k], 4),
                      "state": STATE_NAMES[int(series["state"][k])]}
    return out


SECTIONS = {
    "tracking": section_tracking,
    "readings": section_readings,
    "toggling": section_toggling,
    "reversal": section_reversal,
    "energy": section_energy,
    "bucket_stick": section_bucket_stick,
    "sensor_fault": section_sensor_fault,
}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--section", action="append", choices=sorted(SECTIONS),
                        help="only these sections (repeatable; default all)")
    args = parser.parse_args(argv)
    names = args.section or list(SECTIONS)
    report = {name: SECTIONS[name]() for name in names}
    json.dump(report, sys.stdout, indent=1, default=float)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
