"""`cps-controller run`: everything is validated before the first cycle; a clean stop exits 0."""

from __future__ import annotations

import argparse
from pathlib import Path

import can
import pytest

from cps_controller.cli.main import build_parser
from cps_controller.errors import BusError, ConfigError, CpsError

CONFIG = Path(__file__).resolve().parents[1] / "config" / "paper_simulation.toml"


def parse(*argv: str) -> argparse.Namespace:
    # Through the parser, not cli.main: main configures structlog onto pytest's captured stderr.
    return build_parser().parse_args(["run", *argv])


def test_a_refused_interface_fails_before_the_first_cycle() -> None:
    """udp_multicast is refused at bus open, as a BusError, before any cycle runs."""
    args = parse("--config", str(CONFIG), "--interface", "udp_multicast", "--no-rt")
    with pytest.raises(BusError):
        args.func(args)


def test_a_bad_override_fails_naming_the_field() -> None:
    """A physically wrong value fails at load with the field path in the message."""
    args = parse("--config", str(CONFIG), "--set", "cycle.period_ms=-1", "--no-rt")
    with pytest.raises(ConfigError, match="period_ms"):
        args.func(args)


def test_a_missing_dbc_fails_before_the_first_cycle(tmp_path: Path) -> None:
    """A DBC path that does not exist is a CpsError at start-up."""
    args = parse("--config", str(CONFIG), "--set", f"can.dbc_file={tmp_path / 'none.dbc'}",
                 "--no-rt")
    with pytest.raises(CpsError):
        args.func(args)


def test_a_short_run_on_a_virtual_bus_ends_with_zero_currents_and_exit_0() -> None:
    """run --max-cycles on a virtual bus returns 0; the last currents frame is all zero."""
    channel = "test-runtime-run-zero"
    listener = can.Bus(interface="virtual", channel=channel)
    try:
        args = parse("--config", str(CONFIG), "--interface", "virtual", "--channel", channel,
                     "--max-cycles", "20", "--no-rt")
        assert args.func(args) == 0
        frames = []
        while (msg := listener.recv(0)) is not None:
            frames.append(msg)
    finally:
        listener.shutdown()
    from cps_controller.canio.contract import Contract
    from cps_controller.config import load_config

    contract = Contract.from_config(load_config(CONFIG))
    currents_id = contract.message("currents").frame_id
    currents = [m for m in frames if m.arbitration_id == currents_id]
    assert len(currents) == 21  # 20 cycles and the final zero command
    receiver = contract.receiver("currents")
    values = [receiver.accept(m, 0.0) for m in currents]
    last = values[-1]
    assert getattr(last, "values", None) is not None
    assert all(last.values[k] == 0.0  # type: ignore[union-attr]
               for k in ("current_pa", "current_at", "current_pb", "current_bt"))


def test_the_end_of_run_summary_names_cycles_faults_and_the_final_state() -> None:
    """After a short run, run_summary says why it stopped, the cycles, the faults the core
    reported (the joystick is silent: JOYSTICK_STALE) and the final state."""
    from cps_controller.cli.commands.run import run_summary
    from cps_controller.config import load_config
    from cps_controller.runtime.build import build_service
    from cps_controller.runtime.clock import SimulatedClock

    cfg = load_config(CONFIG)
    bus = can.Bus(interface="virtual", channel="test-runtime-run-summary")
    service = build_service(cfg, clock=SimulatedClock(), bus=bus)
    try:
        service.run(max_cycles=30)
    finally:
        service.shutdown()
    text = run_summary(service)
    assert "max cycles reached" in text
    assert "30 / " in text.splitlines()[1]
    assert "JOYSTICK_STALE" in text and "final state" in text
