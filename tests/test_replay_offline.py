"""Offline replay: cycle grid, reproduction, comparison, output formats (stand-in controller).

The logs are built the way the lockstep simulator writes them (tests/replay_stand_in.py).
"""

from __future__ import annotations

from pathlib import Path

import can
import pytest

from cps_controller.canio.contract import Contract
from cps_controller.config import CpsConfig
from cps_controller.cycle.schedule import status_due
from cps_controller.replay.offline import OfflineReplay
from cps_controller.replay.sources import open_log
from cps_controller.replay.writers import open_writer
from replay_stand_in import config, record_log, stand_in_parts


def replay(path: Path, cfg: CpsConfig, gain_ma: float = 8.0, compare: bool = True,
           out: Path | None = None) -> tuple[OfflineReplay, list[can.Message]]:
    written: list[can.Message] = []
    engine = OfflineReplay(stand_in_parts(cfg, gain_ma), compare=compare,
                           clock=iter(range(1000)).__next__)
    source = open_log(path)
    writer = open_writer(out) if out is not None else None

    def write(msg: can.Message) -> None:
        written.append(msg)
        if writer is not None:
            writer.write(msg)

    try:
        engine.run(source, write)
    finally:
        source.close()
        if writer is not None:
            writer.close()
    return engine, written


@pytest.mark.parametrize("suffix", [".asc", ".blf", ".log", ".trc", ".csv"])
def test_replaying_a_recorded_run_reproduces_its_outputs_and_compare_says_identical(
        tmp_path: Path, suffix: str) -> None:
    """Replaying a log with the controller that recorded it gives identical outputs."""
    cfg = config()
    log = tmp_path / f"run{suffix}"
    record_log(log, cfg)
    engine, _ = replay(log, cfg)
    result = engine.result
    assert result.compare is not None
    assert result.compare.verdict == "identical", result.compare.as_dict()
    assert result.compare.current_cycles_compared == 400
    assert result.compare.state_agreement_percent == 100.0
    assert result.cycles == 400


def test_a_changed_parameter_is_reported_as_a_difference(tmp_path: Path) -> None:
    """A re-run with another gain differs: first divergence, max current diff per valve."""
    cfg = config()
    log = tmp_path / "run.blf"
    record_log(log, cfg, gain_ma=8.0)
    engine, _ = replay(log, cfg, gain_ma=9.0)
    cmp = engine.result.compare
    assert cmp is not None and cmp.verdict == "different"
    assert cmp.first_divergence_s is not None and cmp.first_divergence_s > 0.05
    assert cmp.max_current_diff_ma["PA"] > 1.0
    assert cmp.max_current_diff_ma["PB"] == 0.0


def test_recorded_outputs_are_never_fed_back_as_inputs(tmp_path: Path) -> None:
    """Frames of the controller's own output groups in the log never reach the input port."""
    cfg = config()
    log = tmp_path / "run.asc"
    record_log(log, cfg, cycles=50)
    engine, _ = replay(log, cfg)
    assert "own_output" not in engine.result.rejections
    assert engine.result.contract_frames["CPS_ValveCurrents"] == 50


def test_output_frames_are_stamped_on_the_recorded_cycle_grid(tmp_path: Path) -> None:
    """The re-run's currents frames are stamped origin + k * period, origin = first output."""
    cfg = config()
    log = tmp_path / "run.blf"
    early = Contract.from_config(cfg).sender("position").frame(
        {"position": 1.0, "velocity": 0.0}, 4.99)
    record_log(log, cfg, cycles=30, origin_s=5.0, extra=[early])
    _, written = replay(log, cfg, compare=False)
    currents_id = Contract.from_config(cfg).message("currents").frame_id
    recorded = [m.timestamp for m in can.LogReader(log) if m.arbitration_id == currents_id]
    stamps = [m.timestamp for m in written if m.arbitration_id == currents_id]
    assert len(stamps) == 30
    assert stamps == pytest.approx(
        [recorded[0] + k * cfg.cycle.period_s for k in range(30)], abs=1e-6)


def test_foreign_and_unknown_frames_are_counted_by_kind_and_do_not_stop_the_replay(
        tmp_path: Path) -> None:
    """Error, remote, FD, extended and unknown-ID frames are counted; the replay still matches."""
    cfg = config()
    extra = [
        can.Message(timestamp=0.0, is_error_frame=True),
        can.Message(timestamp=0.0, arbitration_id=0x7FF, is_remote_frame=True, dlc=0),
        can.Message(timestamp=0.0, arbitration_id=0x123, is_fd=True, data=bytes(12)),
        can.Message(timestamp=0.0, arbitration_id=0x18FF00F1, is_extended_id=True, data=bytes(8)),
        can.Message(timestamp=0.0, arbitration_id=0x7AA, is_extended_id=False, data=bytes(8)),
    ]
    log = tmp_path / "run.blf"
    record_log(log, cfg, cycles=40, extra=extra)
    engine, _ = replay(log, cfg)
    kinds = engine.result.frames_by_kind
    assert (kinds["error"], kinds["remote"], kinds["fd"], kinds["extended"]) == (1, 1, 1, 1)
    assert engine.result.rejections["unknown_id"] == 1
    assert engine.result.compare is not None and engine.result.compare.identical


def test_a_corrupted_input_frame_is_counted_as_a_rejection_not_a_stop(tmp_path: Path) -> None:
    """A chamber frame with a bad CRC is counted (bad_crc) and the replay runs to the end."""
    cfg = config()
    contract = Contract.from_config(cfg)
    bad = contract.sender("chamber").frame({"pressure_a": 1.0, "pressure_b": 1.0,
                                             "status_a": 0, "status_b": 0}, 0.0)
    bad.data[0] ^= 0xFF
    log = tmp_path / "run.asc"
    record_log(log, cfg, cycles=40, extra=[bad])
    engine, _ = replay(log, cfg, compare=False)
    assert engine.result.rejections["bad_crc"] >= 1
    assert engine.result.cycles == 40


def test_the_replay_output_file_holds_currents_every_cycle_and_status_every_10_ms(
        tmp_path: Path) -> None:
    """The output log (BLF) reads back with one currents frame per cycle and status at 10 ms."""
    cfg = config()
    log = tmp_path / "run.asc"
    record_log(log, cfg, cycles=100)
    out = tmp_path / "out.blf"
    replay(log, cfg, compare=False, out=out)
    contract = Contract.from_config(cfg)
    frames = list(can.LogReader(out))
    ids = [m.arbitration_id for m in frames]
    assert ids.count(contract.message("currents").frame_id) == 100
    assert ids.count(contract.message("status").frame_id) == sum(
        status_due(k, cfg.cycle.period_ns, 10_000_000) for k in range(100))


def test_status_is_due_once_per_status_period() -> None:
    """Over one second at 1.5 ms, the status rule fires 100 times (once per 10 ms)."""
    assert sum(status_due(k, 1_500_000, 10_000_000) for k in range(667)) == 100
