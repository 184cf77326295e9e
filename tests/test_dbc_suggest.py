"""``dbc suggest DBC``: a proposed [can.roles] mapping from names, units, widths and cycle
times, printed as a commented starting config."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from conftest import CUSTOMER_ROLES, write_customer_dbc
from cps_controller.canio.contract import load_database
from cps_controller.canio.suggest import suggest_roles, words
from cps_controller.cli import main as cli
from cps_controller.config import DEFAULT_ROLES, load_config

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "config" / "examples" / "j1939_excavator.toml"
EXAMPLE_DBC = ROOT / "dbc" / "examples" / "j1939_excavator.dbc"


def _suggested(dbc: Path, capsys: pytest.CaptureFixture[str]) -> dict[str, object]:
    assert cli.main(["dbc", "suggest", str(dbc)]) == 0
    parsed: dict[str, object] = tomllib.loads(capsys.readouterr().out)
    return parsed


def test_names_split_into_words() -> None:
    """CamelCase, underscores and digits split: CylPressA -> cyl, press, a."""
    assert words("CylPressA") == {"cyl", "press", "a"}
    assert words("I_PA") == {"i", "pa"}
    assert words("BJM1_Boom") == {"bjm", "1", "boom"}


def test_our_own_dbc_is_mapped_as_the_default_contract(
        capsys: pytest.CaptureFixture[str]) -> None:
    """On dbc/cps.dbc the proposal is exactly DEFAULT_ROLES, E2E ours on every message."""
    suggested = _suggested(ROOT / "dbc" / "cps.dbc", capsys)
    can = suggested["can"]
    assert isinstance(can, dict) and can["roles"] == DEFAULT_ROLES
    assert {m["e2e"] for m in can["messages"].values()} == {"ours"}


def test_the_j1939_example_is_mapped_as_its_config_maps_it(
        capsys: pytest.CaptureFixture[str]) -> None:
    """On the J1939 example: the example config's roles, E2E kinds and PGN matching."""
    cfg = load_config(EXAMPLE)
    suggested = _suggested(EXAMPLE_DBC, capsys)
    can = suggested["can"]
    assert isinstance(can, dict) and can["roles"] == dict(cfg.can.roles)
    for name, settings in can["messages"].items():
        assert settings["e2e"] == cfg.can.messages[name].e2e, name
        assert settings["j1939"] is True


def test_a_customer_dbc_gets_most_roles_and_never_a_signal_twice(tmp_path: Path) -> None:
    """The customer DBC (other names, scales): pressures and currents are found, no signal
    is proposed for two roles."""
    chosen = suggest_roles(load_database(write_customer_dbc(tmp_path)))
    targets = [target for target, _score, _why in chosen.values()]
    assert len(targets) == len(set(targets))
    for role in ("pressure_a", "pressure_b", "current_pa", "current_bt", "deflection"):
        assert chosen[role][0] == CUSTOMER_ROLES[role], role
