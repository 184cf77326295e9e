"""The paper's statements quoted in docs/validation.md, asserted on lockstep runs of the plant.

The figures come from tools/physics_report.py (the same helpers); each test names the bound it
holds the run to. "New" is the default reading of t_V (the opening lags with tau = t_V / 3),
"old" the previous one (tau = t_V on the current), kept as plant.valve_lag /
plant.valve_response_time_constants.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))

import physics_report as pr
import quoted_figures as qf
from cps_controller.cli.main import main

#: Median |v - v_d| over the cycles with v_d != 0, whole run (mm/s). Measured: compressive 1.8,
#: tensile 2.2, inertia 0.2, bucket_stick 0.9; the old reading 25.5 / 15.1 / 9.1 / 2.3.
MEDIAN_BOUND_MM_S = 3.0


@pytest.mark.parametrize("name", ["compressive", "tensile", "inertia", "bucket_stick"])
def test_median_velocity_error_while_moving_is_within_the_bound(name: str) -> None:
    """Fig. 4 "in most phases ... a perfect match": the median |v - v_d| while moving is at most
    MEDIAN_BOUND_MM_S, and so is the median of every state's phase of at least 0.5 s."""
    track = pr.tracking(pr.run(name).series, min_phase_s=0.5)
    assert track["run"]["median_abs_mm_s"] <= MEDIAN_BOUND_MM_S, track["run"]
    assert track["phases"]
    for phase in track["phases"]:
        assert phase["median_abs_mm_s"] <= MEDIAN_BOUND_MM_S + 1.0, phase


@pytest.mark.parametrize("name", ["compressive", "tensile"])
def test_the_old_reading_of_t_v_misses_the_tracking_bound(name: str) -> None:
    """With tau = t_V on the current the same runs lag by far more than the bound (so the bound
    tells the two readings apart): median above 4 x MEDIAN_BOUND_MM_S."""
    track = pr.tracking(pr.run(name, pr.OLD_READING).series)
    assert track["run"]["median_abs_mm_s"] > 4.0 * MEDIAN_BOUND_MM_S, track["run"]


@pytest.mark.parametrize("name", ["compressive", "tensile", "inertia"])
def test_steady_tracking_is_a_perfect_match(name: str) -> None:
    """Where v_d, the state and the load have been constant for 150 ms, |v - v_d| is within
    5 mm/s in at least 99 % of the cycles and never above 10 mm/s (measured max 4.1, 5.1,
    7.6 mm/s)."""
    steady = pr.tracking(pr.run(name).series)["steady_constant_load"]
    assert steady["cycles"] > 1000
    assert steady["share_within_5_mm_s"] >= 0.99, steady
    assert steady["max_abs_mm_s"] <= 10.0, steady


@pytest.mark.parametrize(("name", "changes"), [
    ("compressive", [("I_R", 200.0), ("I_F", 100.0)]),
    ("tensile", [("I_R", 200.0), ("IV", 200.0)]),
])
def test_velocity_spikes_sit_at_the_state_changes(
        name: str, changes: list[tuple[str, float]]) -> None:
    """Fig. 4/5: "a few spikes ... when the operating state changes" (IV -> I_R, I_R -> I_F;
    I_R -> IV "a large peak"): each named change has a spike above its stated size within
    150 ms, and the steady cycles' largest error is under a quarter of the largest spike."""
    track = pr.tracking(pr.run(name).series, min_phase_s=0.5)
    phases = track["phases"]
    spikes = []
    for state, size in changes:
        phase = next(p for p in phases if p["state"] == state and p["start_s"] > 1.1)
        assert abs(phase["spike_mm_s"]) > size, phase
        spikes.append(abs(phase["spike_mm_s"]))
    assert track["steady"]["max_abs_mm_s"] < 0.25 * max(spikes)


def test_the_ii_to_iii_change_no_longer_reverses_the_rod() -> None:
    """Compressive run, t ~ 5.4 s: with the old reading PB opened 144 ms after entering III and
    the lifted tank pressure pushed the unloaded rod out (+72 mm/s against a retract command);
    with the opening lag PB opens within 10 ms and the rod keeps retracting faster than
    100 mm/s."""
    new = pr.run("compressive").series
    old = pr.run("compressive", pr.OLD_READING).series
    assert pr.reversal(new, 5.0, 6.0)["max_velocity_mm_s"] < -100.0
    assert pr.reversal(old, 5.0, 6.0)["max_velocity_mm_s"] > 50.0
    assert pr.valve_handover(new, "III", "pb", "bt")["pb_opens_after_s"] < 0.01
    assert pr.valve_handover(old, "III", "pb", "bt")["pb_opens_after_s"] > 0.1


@pytest.mark.parametrize(("name", "states"), [
    ("compressive", ["O", "IV", "I_R", "I_F", "O", "II", "III", "O"]),
    ("tensile", ["O", "IV", "I_R", "IV", "O", "III", "O"]),
])
def test_no_toggling_at_50_kg_without_management(name: str, states: list[str]) -> None:
    """Figs. 4 and 5 (m = 50 kg, no management in the paper): with transitions.enabled =
    false (loss-aware Table 1, no hysteresis, dwell, cross-over or ramp) the runs change state
    only where the paper does."""
    summary = pr.run(name, pr.UNMANAGED).summary
    assert pr.toggles(summary) == []
    assert summary["states_sequence"] == states


def test_toggling_at_500_kg_without_management_and_none_with_it() -> None:
    """Fig. 6a/b: the 500 kg run without management (inertia_unmanaged, transitions.enabled =
    false) toggles I_R <-> IV right after the accelerating drive leaves braking (first toggle
    within 0.3 s of the first IV -> I_R); with management (Fig. 6b) it does not toggle."""
    unmanaged = pr.run("inertia_unmanaged")
    assert unmanaged.cfg.transitions.enabled is False
    times = pr.toggles(unmanaged.summary)
    assert len(times) >= 5
    first_change = next(tr["t_s"] for tr in unmanaged.summary["transitions"]
                        if (tr["from"], tr["to"]) == ("IV", "I_R"))
    assert times[0] - first_change < 0.3
    managed = pr.run("inertia")
    assert managed.cfg.transitions.enabled is True
    assert pr.toggles(managed.summary) == []


def test_management_off_is_management_on_with_every_measure_at_zero() -> None:
    """transitions.enabled = false switches exactly as management on with hysteresis, dwell,
    cross-over window and metering ramp at 0: the same states and currents in every cycle."""
    off = pr.run("inertia_unmanaged").series
    zero = pr.run("inertia_unmanaged", ("transitions.enabled=true", *pr.MEASURES_ZERO)).series
    for key in ("state", "i_pa_ma", "i_at_ma", "i_pb_ma", "i_bt_ma"):
        assert off[key] == zero[key], key


def test_why_500_kg_toggles_and_50_kg_does_not() -> None:
    """After IV -> I_R the inertia force m*a pulls the measured F below the loss-aware limit
    F_0 - loss(v_d) (-2.8 kN) with 500 kg (-4.7 kN), not with 50 kg (-1.25 kN)."""
    light = pr.rapid_mode_force(pr.run("inertia_unmanaged", ("plant.mass_kg=50",)))
    heavy = pr.rapid_mode_force(pr.run("inertia_unmanaged"))
    assert light["min_force_in_i_r_kn"] > light["loss_aware_limit_kn"]
    assert heavy["min_force_in_i_r_kn"] < heavy["loss_aware_limit_kn"]


@pytest.mark.parametrize("name", ["compressive", "tensile", "bucket_stick"])
def test_energy_per_phase_as_the_paper_says(name: str) -> None:
    """Over each phase's steady cycles (no entry transient, no load ramp) CPS / APV is the
    paper's: braking (II, IV) 0, force mode and III 1, rapid mode (A_P - A_R) / A_P, within
    0.02; over whole phases braking stays under 3 % and I_F / III within 2 % of the APV."""
    result = pr.run(name)
    cyl = result.cfg.cylinder
    checked = 0
    for phase in pr.energy_claims(result):
        expected = pr.expected_ratio(str(phase["state"]), cyl.piston_area_m2, cyl.rod_area_m2)
        if expected is None or phase["apv_J"] < 500.0:
            continue
        if phase["steady_apv_J"] > 500.0:
            assert phase["steady_cps_over_apv"] == pytest.approx(expected, abs=0.02), phase
            checked += 1
        if expected == 0.0:
            assert phase["cps_over_apv"] < 0.03, phase
        elif expected == 1.0:
            assert phase["cps_over_apv"] == pytest.approx(1.0, abs=0.02), phase
    assert checked >= (0 if name == "bucket_stick" else 3)


def test_bucket_stick_power_and_the_table_a1b_limits() -> None:
    """Fig. 9: lifting (III) draws p_S A_R |v|, 2.8 kW at the scenario's 100 mm/s; the paper's
    4.5 kW means 161 mm/s, but Table A1b's valves (Q_N = 20 l/min at 5 bar) let A cavitate
    when lowering faster than 107 mm/s: the shipped sinusoid stays below, the paper's speed
    as a sinusoid cavitates."""
    limits = pr.bucket_stick_limits()
    assert limits["lowering_cavitation_limit_mm_s"] == pytest.approx(106.9, abs=0.1)
    assert limits["lifting_velocity_for_4_5_kw_mm_s"] == pytest.approx(160.7, abs=0.1)
    shipped = pr.run("bucket_stick")
    amplitude = shipped.scenario.trajectory.amplitude_mm_s  # type: ignore[union-attr]
    assert amplitude < limits["lowering_cavitation_limit_mm_s"]
    lift = pr.power_by_state(shipped.series)["III"]
    assert lift["peak_w"] == pytest.approx(limits["supply_power_per_mm_s_w"] * amplitude, rel=0.03)
    assert pr.power_by_state(shipped.series)["IV"]["peak_w"] < 50.0  # "almost none" lowering
    assert shipped.summary["cavitation_cycles"] == 0
    fast = pr.run("bucket_stick", (
        f"scenario.trajectory.amplitude_mm_s={limits['lifting_velocity_for_4_5_kw_mm_s']:.1f}",))
    assert fast.summary["cavitation_cycles"] > 0


@pytest.mark.parametrize("setting", [
    "plant.valve_lag=stroke",
    "plant.valve_response_time_constants=0.5",
    "plant.valve_response_time_constants=11",
])
def test_bad_valve_reading_exits_2_naming_the_field(
        setting: str, capsys: pytest.CaptureFixture[str]) -> None:
    """A bad plant.valve_lag or plant.valve_response_time_constants is bad input: exit 2 and a
    message naming the field."""
    assert main(["simulate", "compressive", "--no-figure", "--set", setting]) == 2
    assert setting.split("=")[0].split(".")[1] in capsys.readouterr().err


def test_quoted_figures_are_formatted_as_the_doc_writes_them() -> None:
    """tools/quoted_figures.py writes U+2212 for negatives, "+" for signed positives, a space
    every three digits from four digits on, and the decimals asked for."""
    assert qf.fmt(-253.4) == "\u2212253"
    assert qf.fmt(160.2, signed=True) == "+160"
    assert qf.fmt(26743.2) == "26 743" and qf.fmt(926.0) == "926"
    assert qf.fmt(0.5156, 3) == "0.516" and qf.fmt(-0.04, 1) == "0.0"


def test_a_quoted_figure_that_differs_or_is_unknown_is_reported() -> None:
    """The check names each quoted figure whose text is not the code's value, and each key the
    code does not know; rewriting puts the code's value in and leaves unknown keys alone."""
    text = "a 1.5<!--q:x--> b \u22122 300<!--q:y--> c 7<!--q:z-->"
    assert qf.quoted(text) == [("x", "1.5"), ("y", "\u22122 300"), ("z", "7")]
    problems = qf.differences(text, {"x": "1.5", "y": "\u22122 301"})
    assert len(problems) == 2 and problems[0].startswith("y:") and problems[1].startswith("z:")
    fixed = qf.rewrite(text, {"x": "1.5", "y": "\u22122 301"})
    assert qf.differences(fixed, {"x": "1.5", "y": "\u22122 301", "z": "7"}) == []


def test_quoted_figures_check_of_a_missing_doc_exits_2(tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    """tools/quoted_figures.py --check on a doc that does not exist is bad input: exit 2 naming
    the file (checked on a stubbed figure set, so no simulation runs)."""
    missing = tmp_path / "nothing.md"
    original = qf.PARTS
    qf.PARTS = ()
    try:
        assert qf.main(["--check", "--doc", str(missing)]) == 2
    finally:
        qf.PARTS = original
    assert "nothing.md" in capsys.readouterr().err


def test_the_figures_docs_validation_md_quotes_match_the_code() -> None:
    """Every figure docs/validation.md quotes with a key equals what tools/quoted_figures.py
    computes from the current code at the doc's rounding (the runs are those of the tests
    above, cached per process, plus the readings of t_V and the old reading's switching)."""
    text = qf.DOC.read_text(encoding="utf-8")
    assert len(qf.quoted(text)) >= 150
    assert qf.differences(text, qf.figures()) == []
