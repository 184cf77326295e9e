"""``config check`` loads the DBC and checks the role mapping: exit 2 naming role, message,
signal, what it is and what is needed (the example machine's names)."""

from __future__ import annotations

from pathlib import Path

import pytest

from cps_controller.cli import main as cli

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "config" / "examples" / "j1939_excavator.toml"
EXAMPLE_DBC = ROOT / "dbc" / "examples" / "j1939_excavator.dbc"


def _machine(tmp_path: Path, dbc_edit: tuple[str, str] | None = None,
             config_edit: tuple[str, str] | None = None) -> Path:
    dbc = EXAMPLE_DBC.read_bytes().decode("cp1252")
    if dbc_edit is not None:
        assert dbc_edit[0] in dbc
        dbc = dbc.replace(*dbc_edit)
    (tmp_path / "machine.dbc").write_bytes(dbc.encode("cp1252"))
    text = EXAMPLE.read_text(encoding="utf-8").replace(
        "../../dbc/examples/j1939_excavator.dbc", "machine.dbc")
    if config_edit is not None:
        assert config_edit[0] in text
        text = text.replace(*config_edit)
    path = tmp_path / "machine.toml"
    path.write_text(text, encoding="utf-8")
    return path


def _check(path: Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, str]:
    status = cli.main(["config", "check", str(path)])
    return status, capsys.readouterr().err


def test_the_example_mapping_passes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The shipped example maps every role to a signal that carries what it needs."""
    status, err = _check(_machine(tmp_path), capsys)
    assert status == 0, err


def test_two_roles_on_one_signal_exit_2(tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    """AT mapped onto PA's signal (AT's current would land on the PA solenoid): refused."""
    path = _machine(tmp_path, config_edit=('current_at = "VLV_BoomCmd.BoomAT"',
                                           'current_at = "VLV_BoomCmd.BoomPA"'))
    status, err = _check(path, capsys)
    assert status == 2
    assert "'current_pa' and 'current_at' both map to VLV_BoomCmd.BoomPA" in err


def test_a_current_signal_too_narrow_for_max_current_exits_2(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """A PA signal ending at 819.1 mA under valves.max_current_ma = 1600: refused."""
    path = _machine(tmp_path, dbc_edit=('BoomPA : 0|12@1+ (1,0) [0|3000]',
                                        'BoomPA : 0|12@1+ (0.2,0) [0|819.1]'))
    status, err = _check(path, capsys)
    assert status == 2
    assert "'current_pa' -> VLV_BoomCmd.BoomPA" in err and "0..819 mA" in err
    assert "1600 mA (valves.max_current_ma)" in err


def test_a_pressure_range_below_the_sensor_range_exits_2(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Pump pressure up to 250 bar when the sensor range is 450 bar: refused."""
    path = _machine(tmp_path, dbc_edit=('PumpPress : 0|16@1+ (0.05,0) [0|500]',
                                        'PumpPress : 0|16@1+ (0.05,0) [0|250]'))
    status, err = _check(path, capsys)
    assert status == 2 and "'pressure_s' -> HYD_Supply.PumpPress" in err
    assert "faults.pressure_max_bar" in err


def test_overlapping_signals_exit_2_naming_them(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Two signals sharing bits: the DBC is refused, naming both signals and the message."""
    path = _machine(tmp_path, dbc_edit=("BoomAT : 12|12@1+", "BoomAT : 8|12@1+"))
    status, err = _check(path, capsys)
    assert status == 2 and "BoomAT" in err and "BoomPA" in err and "VLV_BoomCmd" in err


def test_a_signal_beyond_the_dlc_exits_2(tmp_path: Path,
                                         capsys: pytest.CaptureFixture[str]) -> None:
    """A message declared 6 bytes long whose signals need 8: refused."""
    path = _machine(tmp_path, dbc_edit=("VLV_BoomCmd: 8 BoomECU", "VLV_BoomCmd: 6 BoomECU"))
    status, err = _check(path, capsys)
    assert status == 2 and "VLV_BoomCmd" in err


def test_a_required_role_missing_exits_2_naming_it(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """pressure_b left out of [can.roles]: the error names the role, not a CPS_ message."""
    path = _machine(tmp_path, config_edit=('pressure_b = "HYD_CylPressB.CylPressB"\n', ""))
    status, err = _check(path, capsys)
    assert status == 2 and "required role 'pressure_b' is not mapped" in err


def test_a_non_finite_scale_exits_2(tmp_path: Path,
                                    capsys: pytest.CaptureFixture[str]) -> None:
    """A scale of 1e999: exit 2 naming the signal, no traceback."""
    path = _machine(tmp_path, dbc_edit=("BoomStroke : 0|16@1+ (5E-05,0)",
                                        "BoomStroke : 0|16@1+ (1e999,0)"))
    status, err = _check(path, capsys)
    assert status == 2 and "BoomStroke" in err
