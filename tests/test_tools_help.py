"""Every tool in tools/ runs as the documents show it (``tools/NAME.py ARGS`` with the venv's
python first on PATH): a shebang, the run bit, and ``--help`` that works without the test-only
packages (pytest, hypothesis, scipy are blocked in the tool's interpreter)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TOOLS = sorted([*ROOT.glob("tools/*.py"), *ROOT.glob("tools/*.sh")])
#: The test extra's packages that no tool may need for --help (ruff and mypy are never imported).
TEST_ONLY = ("pytest", "_pytest", "hypothesis", "scipy")
#: Imports, numpy and the package itself take seconds on a loaded 2-vCPU host.
HELP_TIMEOUT_S = 120.0


@pytest.fixture(scope="module")
def tool_env(tmp_path_factory: pytest.TempPathFactory) -> dict[str, str]:
    """PATH with this venv's interpreter first; a sitecustomize that makes every test-only
    package unimportable (``sys.modules[name] = None`` makes ``import name`` raise)."""
    blocker = tmp_path_factory.mktemp("no-test-packages")
    (blocker / "sitecustomize.py").write_text(
        "import sys\n" + "".join(f"sys.modules[{name!r}] = None\n" for name in TEST_ONLY))
    return {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}"
            f"{os.environ.get('PATH', '')}", "PYTHONPATH": str(blocker)}


def test_the_blocker_really_hides_the_test_packages(tool_env: dict[str, str]) -> None:
    """Without this, the --help checks below would prove nothing about pytest."""
    result = subprocess.run(["python3", "-c", "import pytest"], env=tool_env, cwd=ROOT,
                            capture_output=True, text=True, timeout=HELP_TIMEOUT_S)
    assert result.returncode != 0 and "pytest" in result.stderr


def test_there_are_tools_to_check() -> None:
    assert len(TOOLS) >= 10, TOOLS


@pytest.mark.parametrize("tool", TOOLS, ids=lambda p: p.name)
def test_a_tool_has_a_shebang_and_the_run_bit(tool: Path) -> None:
    first = tool.read_text(encoding="utf-8").splitlines()[0]
    expected = "#!/usr/bin/env python3" if tool.suffix == ".py" else "#!/usr/bin/env bash"
    assert first == expected
    assert os.access(tool, os.X_OK), f"chmod +x {tool.relative_to(ROOT)}"


@pytest.mark.parametrize("tool", TOOLS, ids=lambda p: p.name)
def test_a_tool_s_help_runs_without_the_test_packages(tool: Path,
                                                       tool_env: dict[str, str]) -> None:
    """`tools/NAME --help` exits 0 and says how to use it, and does nothing else."""
    result = subprocess.run([str(tool), "--help"], env=tool_env, cwd=ROOT, capture_output=True,
                            text=True, timeout=HELP_TIMEOUT_S)
    assert result.returncode == 0, result.stderr[-2000:]
    assert len(result.stdout.strip().splitlines()) >= 2, result.stdout
    if tool.suffix == ".py":
        assert result.stdout.startswith("usage:"), result.stdout[:200]
