"""The ``cps-controller hub`` subprocess: two remote clients exchange frames; SIGTERM stops it."""

from __future__ import annotations

import json
import select
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from typing import Any

import can
import pytest

from cps_controller.canio.buses import open_bus
from cps_controller.canio.hub import Hub
from cps_controller.cli.main import main
from cps_controller.config import BusConfig
from cps_controller.errors import BusError

START_TIMEOUT_S = 20.0  # bounded waits for process start-up/shutdown, never asserted as timing
STOP_TIMEOUT_S = 10.0


def _read_event(proc: subprocess.Popen[str], event: str, timeout_s: float) -> dict[str, Any]:
    assert proc.stderr is not None
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        ready, _, _ = select.select([proc.stderr], [], [], 0.2)
        if not ready:
            if proc.poll() is not None:
                break
            continue
        line = proc.stderr.readline()
        if not line:
            break
        try:
            record: dict[str, Any] = json.loads(line)
        except json.JSONDecodeError:
            continue
        if record.get("event") == event:
            return record
    raise AssertionError(f"hub did not log {event!r} within {timeout_s} s")


@pytest.fixture
def hub_process() -> Iterator[tuple[subprocess.Popen[str], dict[str, Any]]]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "cps_controller", "--log-format", "json", "hub",
         "--port", "0", "--channel", "hub-test"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )
    try:
        yield proc, _read_event(proc, "hub_listening", START_TIMEOUT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(STOP_TIMEOUT_S)
        if proc.stderr is not None:
            proc.stderr.close()


@pytest.mark.bench
def test_two_remote_clients_exchange_a_frame_and_sigterm_exits_0(
    hub_process: tuple[subprocess.Popen[str], dict[str, Any]],
) -> None:
    """Two remote clients of the hub see each other's frames; SIGTERM makes the hub exit 0."""
    proc, listening = hub_process
    assert listening["host"] == "127.0.0.1" and listening["channel"] == "hub-test"
    assert listening["url"] == f"ws://127.0.0.1:{listening['port']}/"
    cfg = BusConfig(interface="remote", channel=listening["url"])
    first = open_bus(cfg)
    second = open_bus(cfg)
    try:
        first.send(can.Message(arbitration_id=0x100, is_extended_id=False, data=bytes(range(8))))
        received = second.recv(START_TIMEOUT_S)
        assert received is not None
        assert received.arbitration_id == 0x100 and bytes(received.data) == bytes(range(8))
    finally:
        first.shutdown()
        second.shutdown()
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(STOP_TIMEOUT_S) == 0


def test_hub_refuses_a_non_loopback_host_with_exit_2(capsys: pytest.CaptureFixture[str]) -> None:
    """`hub --host 0.0.0.0` exits 2 with a message, unless --allow-non-loopback is given."""
    assert main(["hub", "--host", "0.0.0.0", "--port", "0"]) == 2
    assert "outside loopback" in capsys.readouterr().err


def test_hub_object_serves_and_stops_in_process() -> None:
    """A Hub started on port 0 serves a remote client and stops without leaving the port bound."""
    with Hub(port=0, channel="hub-inproc") as hub:
        bus = open_bus(BusConfig(interface="remote", channel=hub.url))
        bus.shutdown()
        url = hub.url
    with pytest.raises(BusError):
        open_bus(BusConfig(interface="remote", channel=url))
