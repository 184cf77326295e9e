"""`cps-controller doctor` in the guest: vcan0 and its state, and the kernel's RT flavour.

The CI stage says which guest kernel it booted (CPS_SOCKETCAN_KERNEL=standard or rt); on a
machine of one's own the kernel's build configuration (/boot/config-RELEASE) says it.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest

from .rig import CHANNEL, Background, needs_vcan

pytestmark = [pytest.mark.socketcan, needs_vcan]


def expected_preempt_rt() -> bool:
    """True if this kernel is PREEMPT_RT, by the CI stage's word or the build config."""
    kernel = os.environ.get("CPS_SOCKETCAN_KERNEL", "")
    if kernel in ("standard", "rt"):
        return kernel == "rt"
    assert not kernel, f"CPS_SOCKETCAN_KERNEL={kernel!r}: expected standard or rt"
    config = Path(f"/boot/config-{os.uname().release}")
    return "CONFIG_PREEMPT_RT=y" in config.read_text().splitlines()


def test_doctor_reports_vcan0_up_and_fd_capable_and_the_kernels_rt_flavour(
        doctor_run: Background) -> None:
    """doctor --json: SocketCAN available, vcan0 listed as a vcan that is up with MTU 72,
    and PREEMPT_RT exactly when the guest booted the RT kernel."""
    code, out, err = doctor_run.result()
    assert code == 0, err
    report = json.loads(out)
    assert report["can"]["socketcan"] is True, report["can"]
    links = {item["name"]: item for item in report["can"]["interfaces"]}
    assert CHANNEL in links, report["can"]
    vcan = links[CHANNEL]
    assert (vcan["kind"], vcan["up"], vcan["mtu"], vcan["fd_capable"]) == (
        "vcan", True, 72, True), vcan
    assert report["kernel"]["preempt_rt"] is expected_preempt_rt(), report["kernel"]
