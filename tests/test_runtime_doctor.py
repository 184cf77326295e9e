"""`cps-controller doctor`: host facts without changing the host, here without SocketCAN."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from conftest import is_compiled
from cps_controller.cli.commands.doctor import can_interfaces, collect, kernel_facts
from cps_controller.cli.main import build_parser

CONFIG = Path(__file__).resolve().parents[1] / "config" / "paper_simulation.toml"


def make_net(root: Path, name: str, if_type: int, operstate: str) -> None:
    folder = root / "class" / "net" / name
    folder.mkdir(parents=True)
    (folder / "type").write_text(f"{if_type}\n")
    (folder / "operstate").write_text(f"{operstate}\n")


def test_can_interfaces_are_those_of_type_280_with_state_and_bitrate(tmp_path: Path) -> None:
    """Only type-280 interfaces are listed, with the bitrate and state `ip -json` reports."""
    make_net(tmp_path, "can0", 280, "up")
    make_net(tmp_path, "vcan0", 280, "unknown")
    make_net(tmp_path, "eth0", 1, "up")
    links = [{"ifname": "can0", "linkinfo": {"info_kind": "can", "info_data": {
        "state": "ERROR-ACTIVE", "bittiming": {"bitrate": 1000000}}}},
        {"ifname": "vcan0", "linkinfo": {"info_kind": "vcan"}}]
    found = can_interfaces(tmp_path, links)
    assert [item["name"] for item in found] == ["can0", "vcan0"]
    assert found[0]["bitrate"] == 1000000 and found[0]["can_state"] == "ERROR-ACTIVE"
    assert found[1]["kind"] == "vcan" and found[1]["bitrate"] is None


def test_a_missing_sysfs_gives_no_interfaces_rather_than_an_error(tmp_path: Path) -> None:
    """Without /sys/class/net the interface list is empty."""
    assert can_interfaces(tmp_path, None) == []


def test_the_kernel_flag_file_marks_a_preempt_rt_kernel(tmp_path: Path) -> None:
    """/sys/kernel/realtime containing 1 means PREEMPT_RT."""
    (tmp_path / "kernel").mkdir()
    (tmp_path / "kernel" / "realtime").write_text("1\n")
    assert kernel_facts(tmp_path)["preempt_rt"] is True


def test_doctor_leaves_the_scheduling_policy_as_it_was() -> None:
    """The SCHED_FIFO probe reverts: the test process's policy is unchanged afterwards."""
    before = os.sched_getscheduler(0)
    report = collect(CONFIG)
    assert os.sched_getscheduler(0) == before
    assert report["run_would_use"]["period_us"] == 1500.0
    assert isinstance(report["can"]["socketcan"], bool)


def test_doctor_prints_json_and_exits_0(capsys: pytest.CaptureFixture[str]) -> None:
    """`doctor --json --config FILE` exits 0 and prints every section as JSON."""
    # Through the parser, not cli.main: main configures structlog onto pytest's captured stderr.
    args = build_parser().parse_args(["doctor", "--json", "--config", str(CONFIG)])
    assert args.func(args) == 0
    report = json.loads(capsys.readouterr().out)
    sections = {"build", "kernel", "cpus", "scheduling", "memory", "can", "run_would_use"}
    assert sections <= set(report)
    # The build this suite runs: pure from the editable install, compiled under check_compiled.sh
    expected = "compiled" if is_compiled("cps_controller.core.controller") else "pure"
    assert report["build"]["kind"] == expected
