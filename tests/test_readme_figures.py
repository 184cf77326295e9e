"""The deterministic figures README.md quotes are the current code's (issue 21 item 9).

docs/validation.md's figures are held by tools/quoted_figures.py (tests/test_plant_fidelity.py);
the README quotes no physics figure and gives timings only by reference to BENCHMARKS.md
(they depend on the machine). What it does quote is the contract's worst-case bus load, which
the code computes exactly: this test fails when the DBC or the bus-load rule changes it.
"""

from __future__ import annotations

import re
from pathlib import Path

from cps_controller.canio.busload import contract_bus_load
from cps_controller.canio.contract import default_dbc_path, load_database

README = Path(__file__).resolve().parents[1] / "README.md"


def test_the_quoted_bus_load_is_the_contracts() -> None:
    text = README.read_text(encoding="utf-8")
    quoted = re.search(r"(\d+) % at 1 Mbit/s, (\d+) % at 500 kbit/s", text)
    assert quoted is not None, "README no longer quotes the bus load: drop or update this test"
    database = load_database(default_dbc_path())
    at_1m = contract_bus_load(database, 1_000_000).total * 100
    at_500k = contract_bus_load(database, 500_000).total * 100
    assert (int(quoted.group(1)), int(quoted.group(2))) == (round(at_1m), round(at_500k))


def test_the_readme_quotes_no_machine_timing_as_a_figure() -> None:
    """Speed factors ("27× faster") depend on the machine: README points at BENCHMARKS.md."""
    text = README.read_text(encoding="utf-8")
    assert re.findall(r"\d+(?:\.\d+)?× (?:faster|real time)", text) == []
