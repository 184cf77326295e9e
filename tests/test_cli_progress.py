"""Progress on the long steps: the bar itself, the figure rendering and the soak report it."""

from __future__ import annotations

import importlib.util
import io
import sys
from pathlib import Path

import pytest

from cps_controller.cli.progress import ProgressBar

ROOT = Path(__file__).resolve().parents[1]


def test_the_bar_draws_only_on_a_terminal_and_ends_at_100_percent() -> None:
    """Enabled: redraws end with 100.0 % and a newline; disabled (a pipe): writes nothing."""
    stream = io.StringIO()
    bar = ProgressBar(10.0, "work", stream=stream, interval_s=0.0, enabled=True)
    bar.update(2.5)
    bar.close()
    text = stream.getvalue()
    assert "work [" in text and " 25.0 %" in text and text.endswith("100.0 %\n")
    quiet = io.StringIO()
    off = ProgressBar(10.0, "work", stream=quiet, enabled=False)
    off.update(5.0)
    off.close()
    assert quiet.getvalue() == ""


def test_simulate_s_figure_rendering_reports_progress(tmp_path: Path) -> None:
    """The figure's panels and the file write each advance the figure's progress to 1.0."""
    pytest.importorskip("matplotlib")
    from cps_controller.sim.plots import write_figure
    from cps_controller.sim.report import SERIES_KEYS

    done: list[float] = []
    write_figure({key: [0.0, 1.0, 2.0] for key in SERIES_KEYS}, tmp_path / "f.png", "t",
                 progress=done.append)
    assert len(done) == 8 and done == sorted(done) and done[-1] == 1.0


def test_the_soak_reports_the_fraction_of_cycles_done() -> None:
    """tools/soak.py's soak() calls progress every PROGRESS_EVERY cycles, rising, below 1."""
    spec = importlib.util.spec_from_file_location("soak_tool", ROOT / "tools" / "soak.py")
    assert spec is not None and spec.loader is not None
    soak = importlib.util.module_from_spec(spec)
    sys.modules["soak_tool"] = soak
    try:
        spec.loader.exec_module(soak)
        done: list[float] = []
        soak.soak(3 * soak.PROGRESS_EVERY, seed=3, fault_every_s=1.0, trace_cycles=0,
                  progress=done.append)
    finally:
        del sys.modules["soak_tool"]
    assert done == [0.0, 1 / 3, 2 / 3]
