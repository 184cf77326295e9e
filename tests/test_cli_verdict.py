"""doctor's verdict: ready for a real bus, or what is missing, from the facts it collected."""

from __future__ import annotations

from typing import Any

import pytest

from cps_controller.cli.main import main
from cps_controller.cli.verdict import judge


def report(interface: str | None = "socketcan", channel: str = "can0", socketcan: bool = True,
           interfaces: list[dict[str, Any]] | None = None, **facts: Any) -> dict[str, Any]:
    """A doctor report with a good real-time host unless ``facts`` say otherwise."""
    data: dict[str, Any] = {
        "build": {"kind": facts.get("kind", "compiled")},
        "kernel": {"preempt_rt": facts.get("preempt_rt", True)},
        "scheduling": {"sched_fifo_permitted": facts.get("fifo", True)},
        "memory": {"mlockall_likely": True},
        "can": {"socketcan": socketcan, "socketcan_detail": "no AF_CAN",
                "interfaces": [{"name": "can0", "operstate": "up"}] if interfaces is None
                else interfaces},
    }
    if interface is not None:
        data["run_would_use"] = {"bus": {"interface": interface, "channel": channel}}
    return data


def test_a_good_host_with_can0_up_is_ready() -> None:
    """SocketCAN, can0 up, RT kernel, SCHED_FIFO, compiled: ready, no warnings."""
    verdict = judge(report())
    assert verdict.ready and verdict.warnings == []
    assert verdict.lines() == ["verdict: ready for a real bus"]


def test_a_virtual_bus_in_the_config_is_missing_a_real_bus() -> None:
    """bus.interface = virtual: run would talk to nobody, said as the missing item."""
    verdict = judge(report(interface="virtual", channel="cps"))
    assert not verdict.ready
    assert "talks to nobody" in verdict.missing[0]


@pytest.mark.parametrize(("kwargs", "expected"), [
    ({"socketcan": False}, "SocketCAN"),
    ({"channel": "can1"}, "'can1' (bus.channel) does not exist"),
    ({"interfaces": [{"name": "can0", "operstate": "down"}]}, "ip link set can0 up"),
])
def test_what_stops_a_socketcan_run_is_named(kwargs: dict[str, Any], expected: str) -> None:
    """No SocketCAN, an absent channel, a channel that is down: each named, with the fix."""
    verdict = judge(report(**kwargs))
    assert not verdict.ready and expected in verdict.missing[0]


def test_real_time_weaknesses_are_warnings_not_missing() -> None:
    """No RT kernel, no SCHED_FIFO, the pure build: ready, with three warnings."""
    verdict = judge(report(preempt_rt=False, fifo=False, kind="pure"))
    assert verdict.ready and len(verdict.warnings) == 3
    assert verdict.lines()[0] == "verdict: ready for a real bus; 3 warnings"


def test_doctor_ends_with_the_verdict(capsys: pytest.CaptureFixture[str]) -> None:
    """doctor --config with the shipped (virtual) bus: the last lines are the verdict."""
    from pathlib import Path

    config = Path(__file__).resolve().parents[1] / "config" / "paper_simulation.toml"
    assert main(["doctor", "--config", str(config)]) == 0
    out = capsys.readouterr().out.splitlines()
    verdict_line = next(i for i, line in enumerate(out) if line.startswith("verdict:"))
    assert "NOT ready" in out[verdict_line]
    assert all(line.startswith("  ") for line in out[verdict_line + 1:])


def test_version_says_which_build_runs(capsys: pytest.CaptureFixture[str]) -> None:
    """--version names the build: compiled in the CPS_COMPILE=1 install, pure otherwise."""
    import importlib

    with pytest.raises(SystemExit):
        main(["--version"])
    out = capsys.readouterr().out
    core = importlib.import_module("cps_controller.core.controller")
    expected = "pure" if str(core.__file__).endswith(".py") else "compiled"
    assert out.startswith("cps-controller ") and f"({expected} build)" in out
