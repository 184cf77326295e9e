"""Parameter files: the shipped ones load; each bad value fails naming field, value, reason."""

from __future__ import annotations

from pathlib import Path

import pytest

from cps_controller.cli.main import main
from cps_controller.config import load_config
from cps_controller.errors import ConfigError

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "config" / "paper_simulation.toml"
BUCKET = ROOT / "config" / "bucket_stick.toml"


@pytest.mark.parametrize("path", [PAPER, BUCKET], ids=lambda p: p.name)
def test_shipped_config_is_valid(path: Path) -> None:
    """Both shipped parameter files validate and resolve their paths against their folder."""
    cfg = load_config(path)
    assert cfg.dbc_path == ROOT / "dbc" / "cps.dbc"
    assert cfg.cylinder.rod_area_m2 < cfg.cylinder.piston_area_m2


def test_paper_values_convert_to_si() -> None:
    """Table A1a values arrive in SI: 31 cm² -> 3.1e-3 m², 20 l/min -> 3.33e-4 m³/s, 200 bar."""
    cfg = load_config(PAPER)
    assert cfg.cylinder.piston_area_m2 == pytest.approx(3.1e-3)
    assert cfg.valves.nominal_flow_m3_s == pytest.approx(20e-3 / 60)
    assert cfg.supply.supply_pressure_pa == pytest.approx(200e5)
    assert cfg.cycle.period_s == pytest.approx(1.5e-3)
    assert cfg.plant is not None and cfg.plant.viscous_damping_ns_m == pytest.approx(1000.0)


BAD_VALUES = [
    ("cylinder.rod_area_cm2=31", "rod_area_cm2", "smaller than piston_area_cm2"),
    ("cylinder.dead_volume_a_l=0", "dead_volume_a_l", "greater than 0"),
    ("cycle.period_ms=-1", "period_ms", "greater than 0.1"),
    ("valves.opening_current_ma=1700", "opening_current_ma", "smaller than max_current_ma"),
    ("dither.frequency_hz=300", "dither.frequency_hz", "at most 166.7 Hz"),
    ("dither.amplitude_ma=900", "amplitude_ma", "half the proportional range"),
    ("supply.tank_pressure_bar=250", "tank_pressure_bar", "below supply_pressure_bar"),
    ("timeouts.joystick_ms=1", "timeouts.joystick_ms", "shorter than one cycle"),
    ("timeouts.chamber_first_frame_ms=-5", "chamber_first_frame_ms", "greater than or equal to 0"),
    ("valves.characteristic='map'", "map_file", "needs map_file"),
    ("valves.characteristic='spool'", "valves.characteristic", "'ideal' or 'map'"),
    ("cylinder.colour='red'", "cylinder.colour", "unknown key 'colour'"),
    ("joystick.max_velocity_mm_s='fast'", "max_velocity_mm_s", "valid number"),
    ("can.roles.pressure_q='X.Y'", "pressure_q", "unknown roles"),
]


@pytest.mark.parametrize(("override", "where", "expected"), BAD_VALUES)
def test_bad_value_names_field_and_expectation(override: str, where: str, expected: str) -> None:
    """A physically or syntactically wrong value fails at load naming the field and the rule,
    and blames the --set override that gave it (not the file, which is fine)."""
    with pytest.raises(ConfigError) as info:
        load_config(PAPER, [override])
    text = str(info.value)
    assert f"--set {override}" in text
    assert str(PAPER) not in text
    assert where in text
    assert expected in text


@pytest.mark.parametrize(("override", "where", "expected"), BAD_VALUES[:4])
def test_config_check_exits_2_with_message(
    override: str, where: str, expected: str, capsys: pytest.CaptureFixture[str]
) -> None:
    """`config check` on a bad value exits with status 2 and prints field and expectation."""
    status = main(["config", "check", str(PAPER), "--set", override])
    err = capsys.readouterr().err
    assert status == 2
    assert where in err and expected in err


def test_config_check_prints_resolved_values(capsys: pytest.CaptureFixture[str]) -> None:
    """`config check` on a good file exits 0 and prints derived SI figures such as F_0."""
    assert main(["config", "check", str(PAPER)]) == 0
    out = capsys.readouterr().out
    assert "valid" in out
    assert "threshold_force_f0_kn = 3.2" in out


def test_unreadable_and_malformed_files(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A missing file, a non-TOML file and a non-UTF-8 file each exit 2 naming the file."""
    missing = tmp_path / "missing.toml"
    broken = tmp_path / "broken.toml"
    broken.write_text("[cylinder\npiston_area_cm2 = 3", encoding="utf-8")
    binary = tmp_path / "binary.toml"
    binary.write_bytes(b"\xff\xfe\x00garbage")
    for path, reason in [(missing, "cannot read"), (broken, "not valid TOML"),
                         (binary, "not UTF-8")]:
        assert main(["config", "check", str(path)]) == 2
        err = capsys.readouterr().err
        assert str(path) in err and reason in err


def test_malformed_override_is_rejected() -> None:
    """A --set without '=' or with an empty key part is a ConfigError, not a crash."""
    for text in ["cycle.period_ms", "=3", "a..b=1"]:
        with pytest.raises(ConfigError, match=r"expected key\.path=value"):
            load_config(PAPER, [text])


def test_missing_section_is_named(tmp_path: Path) -> None:
    """A file without a required section names the section."""
    path = tmp_path / "partial.toml"
    path.write_text('name = "x"\n', encoding="utf-8")
    with pytest.raises(ConfigError, match="cylinder: Field required"):
        load_config(path)


def test_a_bad_value_in_the_file_names_the_file_and_its_line(tmp_path: Path) -> None:
    """The same bad value written in the file: the error names the file and the key's line."""
    lines = PAPER.read_text(encoding="utf-8").splitlines()
    number = next(i for i, line in enumerate(lines, start=1)
                  if line.startswith("max_current_ma"))
    lines[number - 1] = "max_current_ma = -3.0"
    path = tmp_path / "bad.toml"
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    with pytest.raises(ConfigError) as info:
        load_config(path, [])
    assert str(info.value).startswith(f"{path}:{number}: valves.max_current_ma = -3.0:")


@pytest.mark.parametrize(("override", "near"), [
    ("valve.max_current_ma=1500", "'valves'"),
    ("valves.max_curent_ma=1500", "'max_current_ma'"),
    ("transitions.enable=false", "'enabled'"),
])
def test_an_unknown_key_suggests_the_nearest_valid_keys(override: str, near: str) -> None:
    """A misspelt key: 'unknown key', the override named, and 'did you mean' the close keys."""
    with pytest.raises(ConfigError) as info:
        load_config(PAPER, [override])
    text = str(info.value)
    assert text.startswith(f"--set {override}:") and "unknown key" in text
    assert "did you mean" in text and near in text


def test_a_scenario_given_as_the_parameter_file_says_so_in_one_line() -> None:
    """config check of a scenario file: one line saying it is a scenario, how to use it."""
    with pytest.raises(ConfigError) as info:
        load_config(ROOT / "config" / "scenarios" / "compressive.toml")
    text = str(info.value)
    assert "a scenario file, not a parameter file" in text and "\n" not in text


@pytest.mark.parametrize("key", ["supply.tank_pressure_bar", "supply.supply_pressure_bar"])
def test_a_line_pressure_below_half_a_bar_is_refused_as_not_absolute(key: str) -> None:
    """0.3 bar for the tank (or supply) is a gauge value: refused with the hint that pressures
    are absolute."""
    with pytest.raises(ConfigError, match="pressures are absolute"):
        load_config(PAPER, [f"{key}=0.3"])
