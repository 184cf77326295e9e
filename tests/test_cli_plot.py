"""``cps-controller plot LOG`` and ``replay --plot``: the paper's panels from a recorded log,
re-run outputs overlaid, bad input refused with exit 2; the panels shared with ``simulate``."""

from __future__ import annotations

from pathlib import Path

import can
import pytest

from cps_controller.canio.contract import Contract
from cps_controller.cli.commands.plot import MAX_POINTS, LogSeries, log_panels, read_series
from cps_controller.cli.main import main
from cps_controller.config import CpsConfig
from cps_controller.sim.plots import Panel, Trace, draw_figure, simulation_panels
from cps_controller.sim.report import SERIES_KEYS

pytest.importorskip("matplotlib")

ROOT = Path(__file__).resolve().parents[1]
GOLDEN = ROOT / "tests" / "data" / "golden" / "compressive" / "traffic.blf"
CONFIG = ROOT / "config" / "paper_simulation.toml"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def labels(panels: list[Panel]) -> dict[str, list[str]]:
    return {panel.ylabel: [trace.label for trace in panel.traces] for panel in panels}


def test_a_recorded_log_gives_pressures_currents_state_motion_force_and_joystick(
        contract: Contract, cfg: CpsConfig) -> None:
    """Every panel of the paper that the log has signals for, with the estimated force."""
    series = read_series(GOLDEN, contract)
    assert series.decoded == series.frames > 4000
    panels = labels(log_panels(series, None, cfg))
    assert list(panels) == ["pressure [bar a]", "valve current [mA]", "state", "position [mm]",
                            "velocity [mm/s]", "force [kN]", "joystick [%]"]
    assert panels["pressure [bar a]"] == ["p_A", "p_B", "p_S", "p_T"]
    assert panels["force [kN]"] == ["F = p_A·A_P − p_B·A_R", "F (CPS_Status)"]
    assert not any("re-run" in label for names in panels.values() for label in names)


def test_a_re_run_is_drawn_over_the_recorded_outputs_dashed(
        contract: Contract, cfg: CpsConfig) -> None:
    """Currents, state and status force get a dashed re-run line beside the recorded one;
    the inputs (pressures, motion) come from the recorded log only."""
    recorded = read_series(GOLDEN, contract)
    rerun = read_series(GOLDEN, contract, groups=("currents", "status"))
    assert not rerun.has("pressure_a") and rerun.has("current_pa")
    panels = {p.ylabel: p for p in log_panels(recorded, rerun, cfg)}
    currents = panels["valve current [mA]"].traces
    assert [t.label for t in currents[:2]] == ["I_PA", "I_PA re-run"]
    assert currents[1].fmt == "C0--"
    assert [t.label for t in panels["state"].traces] == ["state", "state re-run"]
    assert [t.label for t in panels["pressure [bar a]"].traces] == ["p_A", "p_B", "p_S", "p_T"]


def test_without_a_config_the_force_panel_shows_the_status_frame_s_force_only(
        contract: Contract) -> None:
    """No cylinder areas without --config: no estimated F, the status frame's F stays."""
    panels = labels(log_panels(read_series(GOLDEN, contract), None, None))
    assert panels["force [kN]"] == ["F (CPS_Status)"]


def test_long_series_are_thinned_to_what_a_panel_can_show() -> None:
    """A one-hour log's millions of samples: at most MAX_POINTS per line, evenly spaced."""
    n = 5 * MAX_POINTS + 3
    series = LogSeries(times_s={"position": [i * 1e-3 for i in range(n)]},
                       values={"position": [float(i) for i in range(n)]})
    t, values = series.trace_data("position", 0.0)
    assert len(t) == len(values) <= MAX_POINTS
    assert values[1] - values[0] == values[-1] - values[-2]


def test_plot_writes_a_png_beside_the_log_and_reports_progress(tmp_path: Path) -> None:
    """`plot LOG` writes LOG.png (a PNG); draw_figure's progress ends at 1.0."""
    log = tmp_path / "run.blf"
    log.write_bytes(GOLDEN.read_bytes())
    assert main(["plot", str(log), "--config", str(CONFIG)]) == 0
    assert (tmp_path / "run.png").read_bytes()[:8] == PNG_MAGIC

    done: list[float] = []
    draw_figure([Panel("x [-]", [Trace([0.0, 1.0], [0.0, 1.0], "x")])], tmp_path / "x.png",
                "t", progress=done.append)
    assert done == sorted(done) and done[-1] == 1.0


def test_replay_plot_overlays_the_re_run_without_needing_output(tmp_path: Path) -> None:
    """`replay LOG --config FILE --plot PNG`: the re-run goes to a temporary log and the PNG
    is written; nothing else is left behind."""
    out = tmp_path / "replay.png"
    assert main(["replay", str(GOLDEN), "--config", str(CONFIG), "--plot", str(out)]) == 0
    assert out.read_bytes()[:8] == PNG_MAGIC
    assert sorted(p.name for p in tmp_path.iterdir()) == ["replay.png"]


def test_a_log_without_the_contract_s_frames_is_exit_2(tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    """Frames of other messages only: nothing to plot, said with the count, exit 2."""
    log = tmp_path / "foreign.blf"
    with can.BLFWriter(str(log)) as writer:
        for i in range(10):
            writer.on_message_received(can.Message(timestamp=i * 0.01, arbitration_id=0x7FF,
                                                   data=bytes(8), is_extended_id=False))
    assert main(["plot", str(log), "--out", str(tmp_path / "f.png")]) == 2
    err = capsys.readouterr().err
    assert "10 frames, none of the contract's messages" in err
    assert not (tmp_path / "f.png").exists()


@pytest.mark.parametrize(("argv", "words"), [
    (["plot", "missing.blf"], "missing.blf"),
    (["plot", str(GOLDEN), "--out", "figure.svg"], "PNG"),
    (["plot", str(GOLDEN), "--out", str(GOLDEN)], "the figure is a PNG"),
    (["plot", str(GOLDEN), "--config", "nowhere.toml"], "nowhere.toml"),
])
def test_bad_input_is_exit_2_with_a_message(argv: list[str], words: str,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 2
    assert words in capsys.readouterr().err


def test_simulate_s_figure_keeps_its_seven_panels() -> None:
    """The shared drawing path still gives simulate's velocity ... energy panels."""
    series = {key: [0.0, 1.0] for key in SERIES_KEYS}
    assert [p.ylabel for p in simulation_panels(series)] == [
        "velocity [mm/s]", "valve flow [l/min]", "opening ξ [-]", "force [kN]",
        "pressure [bar a]", "state", "supply energy [kJ]"]
