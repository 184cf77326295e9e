"""The golden outputs (tests/golden.py): every shipped scenario, replay and fuzz-corpus case
reproduces its recorded outputs bit for bit, pure and compiled."""

from __future__ import annotations

import difflib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

import golden

EXPECTED = golden.load_expected()
CASES = list(golden.all_cases())


def test_every_recorded_case_is_still_computed() -> None:
    """No case was dropped: the record and the case list name the same cases."""
    assert sorted(EXPECTED) == sorted(name for name, _ in CASES)


@pytest.mark.parametrize(("name", "fn"), CASES, ids=[name for name, _ in CASES])
def test_the_case_reproduces_its_golden_output(
        name: str, fn: Callable[[Path], dict[str, Any]]) -> None:
    """The case's outputs equal the recorded ones as canonical text (floats by repr)."""
    actual = golden.canonical(golden.compute(name, fn))
    expected = golden.canonical(EXPECTED[name])
    if actual != expected:
        diff = "\n".join(list(difflib.unified_diff(
            expected.splitlines(), actual.splitlines(), "golden", "now", lineterm=""))[:60])
        pytest.fail(f"{name} differs from its golden output "
                    f"(regenerate only on purpose: tests/golden.py --write):\n{diff}")
