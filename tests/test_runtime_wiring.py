"""Wiring the live service from the config: loop settings, watchdog, a build on a virtual bus."""

from __future__ import annotations

import os
from pathlib import Path

import can

from cps_controller.config import load_config
from cps_controller.runtime.build import LoopSettings, build_service, watchdog_interval_ns
from cps_controller.runtime.clock import SimulatedClock

CONFIG = Path(__file__).resolve().parents[1] / "config" / "paper_simulation.toml"


def test_loop_settings_are_integer_ns_from_the_config() -> None:
    """Period, spin margin and tolerance come out in integer ns; the ring holds one interval."""
    cfg = load_config(CONFIG, ["runtime.stats_interval_s=3", "runtime.spin_margin_us=150"])
    settings = LoopSettings.from_config(cfg)
    assert settings.period_ns == 1_500_000
    assert settings.spin_margin_ns == 150_000
    assert settings.late_tolerance_ns == round(cfg.runtime.late_tolerance_us * 1000)
    assert settings.stats_capacity == 2001


def test_the_watchdog_pings_at_half_of_watchdog_usec_for_this_process_only() -> None:
    """WATCHDOG_USEC=2 s gives a 1 s ping interval; a WATCHDOG_PID of another process, none."""
    assert watchdog_interval_ns({"WATCHDOG_USEC": "2000000"}) == 1_000_000_000
    mine = {"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": str(os.getpid())}
    assert watchdog_interval_ns(mine) == 1_000_000_000
    other = {"WATCHDOG_USEC": "2000000", "WATCHDOG_PID": str(os.getpid() + 1)}
    assert watchdog_interval_ns(other) == 0
    assert watchdog_interval_ns({}) == 0


def test_the_real_core_and_ports_run_on_a_simulated_clock_without_inputs_in_safe_state() -> None:
    """With no input frames at all the real core never opens a valve: every current is 0 mA."""
    cfg = load_config(CONFIG, ["bus.channel=test-runtime-wiring"])
    listener = can.Bus(interface="virtual", channel="test-runtime-wiring")
    clock = SimulatedClock()
    service = build_service(cfg, clock=clock, environ={})
    try:
        service.run(max_cycles=50)
        assert service.counters.cycle_errors == 0
        assert service.outputs.currents_ma() == (0.0, 0.0, 0.0, 0.0)
        assert service.counters.frames_sent >= 50
    finally:
        service.shutdown()
        listener.shutdown()
