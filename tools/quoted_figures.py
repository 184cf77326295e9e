#!/usr/bin/env python3
"""The figures docs/validation.md quotes, computed from the current code, and the doc checked
against them (or rewritten from them).

A quoted figure in the doc is the number followed by its key in an HTML comment, which
Markdown does not render::

    | I_R | 1.23–2.31 | 2.0<!--q:compressive/new/I_R#1/median--> | ...

``figures()`` computes every key from lockstep runs (the helpers and the cached runs of
tools/physics_report.py), formatted as the doc writes it: thousands separated by a space,
negative numbers with a minus sign (U+2212), signed spikes with "+". Numbers without a key are
context (sweeps, times, the earlier branch's plain Table 1) and are not checked.

    .venv/bin/python tools/quoted_figures.py               # the figures as JSON
    .venv/bin/python tools/quoted_figures.py --check       # exit 1 and list what differs
    .venv/bin/python tools/quoted_figures.py --write       # rewrite the doc's figures

tests/test_plant_fidelity.py runs the check on the runs the suite has made anyway.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

import physics_report as pr

DOC = Path(__file__).resolve().parents[1] / "docs" / "validation.md"
MINUS = "\u2212"
#: A quoted figure: a number (optionally signed, thousands split by single spaces) and its key.
MARK = re.compile(
    r"(?P<value>[" + MINUS + r"+-]?(?:[0-9]{1,3}(?: [0-9]{3})+|[0-9]+)(?:\.[0-9]+)?)"
    r"<!--q:(?P<key>[^>]+?)-->"
)


def fmt(value: float, digits: int = 0, signed: bool = False) -> str:
    """``value`` as the doc writes it: ``digits`` decimals, a space every three integer digits
    (from 4 digits on), U+2212 for negatives, "+" for positives when ``signed``."""
    text = f"{abs(value):.{digits}f}"
    whole, _, frac = text.partition(".")
    if len(whole) >= 4:
        whole = f"{int(whole):,}".replace(",", " ")
    text = whole + (f".{frac}" if frac else "")
    if text.strip("0.") == "":
        return text
    if value < 0.0:
        return MINUS + text
    return ("+" + text) if signed else text


def _phases(series: dict[str, list[float]]) -> dict[str, dict[str, Any]]:
    """The tracking table's phases: the moving states of at least 0.1 s, keyed state#n."""
    out: dict[str, dict[str, Any]] = {}
    seen: dict[str, int] = {}
    for phase in pr.tracking(series, min_phase_s=0.05)["phases"]:
        if phase["state"] == "O" or phase["end_s"] - phase["start_s"] < 0.1:
            continue
        seen[phase["state"]] = seen.get(phase["state"], 0) + 1
        out[f"{phase['state']}#{seen[phase['state']]}"] = phase
    return out


def _tracking(fig: dict[str, str]) -> None:
    for name in ("compressive", "tensile"):
        for label, overrides in (("new", ()), ("old", pr.OLD_READING)):
            series = pr.run(name, overrides).series
            track = pr.tracking(series)
            base = f"{name}/{label}"
            run = track["run"]
            fig[f"{base}/run/median"] = fmt(run["median_abs_mm_s"], 1)
            fig[f"{base}/run/rms"] = fmt(run["rms_mm_s"], 1)
            fig[f"{base}/run/max"] = fmt(run["max_abs_mm_s"])
            for key, phase in _phases(series).items():
                fig[f"{base}/{key}/median"] = fmt(phase["median_abs_mm_s"], 1)
                fig[f"{base}/{key}/rms"] = fmt(phase["rms_mm_s"], 1)
                fig[f"{base}/{key}/max"] = fmt(phase["max_abs_mm_s"])
                fig[f"{base}/{key}/spike"] = fmt(phase["spike_mm_s"], signed=True)
            steady = track["steady_constant_load"]
            fig[f"{base}/steady/median"] = fmt(steady["median_abs_mm_s"], 2)
            fig[f"{base}/steady/max"] = fmt(steady["max_abs_mm_s"], 1)
            fig[f"{base}/steady/within"] = fmt(100.0 * steady["share_within_5_mm_s"], 1)


def _readings(fig: dict[str, str]) -> None:
    readings = {
        "opening/3": (),
        "opening/2.3": ("plant.valve_response_time_constants=2.302585",),
        "opening/1": ("plant.valve_response_time_constants=1",),
        "current/3": ("plant.valve_lag=current",),
        "current/1": pr.OLD_READING,
    }
    for label, overrides in readings.items():
        series = pr.run("compressive", overrides).series
        run = pr.tracking(series)["run"]
        fig[f"readings/{label}/median"] = fmt(run["median_abs_mm_s"], 1)
        fig[f"readings/{label}/rms"] = fmt(run["rms_mm_s"], 1)
        fig[f"readings/{label}/max"] = fmt(run["max_abs_mm_s"])
        reversal = pr.reversal(series, 5.0, 6.0)["max_velocity_mm_s"]
        fig[f"readings/{label}/reversal"] = fmt(reversal, signed=True)


def _toggling(fig: dict[str, str]) -> None:
    for name, managed in (("compressive", "compressive"), ("tensile", "tensile"),
                          ("inertia", "inertia")):
        unmanaged = "inertia_unmanaged" if name == "inertia" else name
        extra = () if name == "inertia" else pr.UNMANAGED
        for rule, scenario, overrides in (("unmanaged", unmanaged, extra),
                                          ("managed", managed, ())):
            for label, reading in (("new", ()), ("old", pr.OLD_READING)):
                summary = pr.run(scenario, (*overrides, *reading)).summary
                key = f"toggling/{name}/{rule}/{label}"
                fig[f"{key}/changes"] = fmt(summary["transition_count"])
                fig[f"{key}/toggles"] = fmt(len(pr.toggles(summary)))
    heavy = pr.rapid_mode_force(pr.run("inertia_unmanaged"))
    light = pr.rapid_mode_force(pr.run("inertia_unmanaged", ("plant.mass_kg=50",)))
    fig["toggling/limit_kn"] = fmt(heavy["loss_aware_limit_kn"], 1)
    fig["toggling/loss_kn"] = fmt(heavy["loss_at_top_speed_kn"], 1)
    fig["toggling/500kg/min_force_kn"] = fmt(heavy["min_force_in_i_r_kn"], 1)
    fig["toggling/50kg/min_force_kn"] = fmt(light["min_force_in_i_r_kn"], 1)
    fig["toggling/inertia_unmanaged/rms"] = fmt(
        pr.run("inertia_unmanaged").summary["velocity_rms_error_mm_s"], 1)
    fig["toggling/inertia/rms"] = fmt(pr.run("inertia").summary["velocity_rms_error_mm_s"], 1)


def _energy(fig: dict[str, str]) -> None:
    for name in ("compressive", "tensile"):
        result = pr.run(name)
        seen: dict[str, int] = {}
        for phase in pr.energy_claims(result):
            state = str(phase["state"])
            if state == "O":
                continue
            seen[state] = seen.get(state, 0) + 1
            key = f"energy/{name}/{state}#{seen[state]}"
            fig[f"{key}/cps"] = fmt(phase["cps_J"])
            fig[f"{key}/apv"] = fmt(phase["apv_J"])
            fig[f"{key}/reg"] = fmt(phase["reg_J"])
            fig[f"{key}/ratio"] = fmt(phase["cps_over_apv"], 3)
            steady = phase["steady_cps_over_apv"]
            if steady == steady:  # not NaN: the phase has steady cycles
                fig[f"{key}/steady"] = fmt(steady, 3)
        s = result.summary
        fig[f"energy/{name}/total/cps"] = fmt(s["energy_cps_J"])
        fig[f"energy/{name}/total/apv"] = fmt(s["energy_apv_J"])
        fig[f"energy/{name}/total/reg"] = fmt(s["energy_reg_J"])
        fig[f"energy/{name}/total/ratio"] = fmt(s["energy_cps_J"] / s["energy_apv_J"], 3)


def _bucket_stick(fig: dict[str, str]) -> None:
    limits = pr.bucket_stick_limits()
    result = pr.run("bucket_stick")
    lift = pr.power_by_state(result.series)["III"]
    run = pr.tracking(result.series)["run"]
    fig["bucket/lift_peak_kw"] = fmt(lift["peak_w"] * 1e-3, 2)
    fig["bucket/lift_peak_velocity"] = fmt(abs(lift["velocity_mm_s"]), 1)
    fig["bucket/median"] = fmt(run["median_abs_mm_s"], 1)
    fig["bucket/max"] = fmt(run["max_abs_mm_s"], 1)
    fig["bucket/min_pressure_bar"] = fmt(result.summary["min_pressure_bar"], 2)
    fig["bucket/lowering_limit"] = fmt(limits["lowering_cavitation_limit_mm_s"])
    fig["bucket/implied_lift"] = fmt(limits["lifting_velocity_for_4_5_kw_mm_s"])
    fig["bucket/power_per_mm_s"] = fmt(limits["supply_power_per_mm_s_w"])


PARTS: tuple[Callable[[dict[str, str]], None], ...] = (
    _tracking, _readings, _toggling, _energy, _bucket_stick,
)


def figures() -> dict[str, str]:
    """Every quotable figure, key -> the text the doc must show."""
    fig: dict[str, str] = {}
    for part in PARTS:
        part(fig)
    return fig


def quoted(text: str) -> list[tuple[str, str]]:
    """(key, value as written) of every quoted figure in ``text``."""
    return [(m["key"], m["value"]) for m in MARK.finditer(text)]


def differences(text: str, fig: dict[str, str]) -> list[str]:
    """One line per quoted figure that is unknown or differs from ``fig``."""
    out = []
    for key, value in quoted(text):
        if key not in fig:
            out.append(f"{key}: quoted as {value}, no such figure")
        elif fig[key] != value:
            out.append(f"{key}: quoted as {value}, the code gives {fig[key]}")
    return out


def rewrite(text: str, fig: dict[str, str]) -> str:
    """``text`` with every known quoted figure replaced by its current value."""
    def one(m: re.Match[str]) -> str:
        return f"{fig.get(m['key'], m['value'])}<!--q:{m['key']}-->"
    return MARK.sub(one, text)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--check", action="store_true", help="exit 1 if a quoted figure differs")
    group.add_argument("--write", action="store_true", help="rewrite the doc's quoted figures")
    parser.add_argument("--doc", type=Path, default=DOC)
    args = parser.parse_args(argv)
    fig = figures()
    if not (args.check or args.write):
        json.dump(fig, sys.stdout, indent=1, ensure_ascii=False)
        sys.stdout.write("\n")
        return 0
    try:
        text = args.doc.read_text(encoding="utf-8")
    except OSError as err:
        print(f"{args.doc}: cannot read: {err}", file=sys.stderr)
        return 2
    if args.write:
        args.doc.write_text(rewrite(text, fig), encoding="utf-8")
        text = args.doc.read_text(encoding="utf-8")
    problems = differences(text, fig)
    for line in problems:
        print(line, file=sys.stderr)
    print(json.dumps({"doc": str(args.doc), "quoted": len(quoted(text)),
                      "differences": len(problems)}))
    return 1 if problems else 0


if __name__ == "__main__":
    raise SystemExit(main())
