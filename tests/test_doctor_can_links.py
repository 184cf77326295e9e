"""`doctor`: each CAN interface's link state (up), MTU and CAN FD capability from sysfs."""

from __future__ import annotations

from pathlib import Path

from cps_controller.cli.commands.doctor import can_interfaces


def make_can_link(root: Path, name: str, *, flags: str | None, mtu: str | None) -> None:
    folder = root / "class" / "net" / name
    folder.mkdir(parents=True)
    (folder / "type").write_text("280\n")
    (folder / "operstate").write_text("unknown\n")
    if flags is not None:
        (folder / "flags").write_text(f"{flags}\n")
    if mtu is not None:
        (folder / "mtu").write_text(f"{mtu}\n")


def test_an_up_fd_vcan_and_a_down_classic_can_are_told_apart(tmp_path: Path) -> None:
    """IFF_UP in the flags says up; MTU 72 says CAN FD, 16 classic only."""
    make_can_link(tmp_path, "can0", flags="0x80", mtu="16")
    make_can_link(tmp_path, "vcan0", flags="0x81", mtu="72")
    found = {item["name"]: item for item in can_interfaces(tmp_path, [])}
    assert (found["can0"]["up"], found["can0"]["mtu"], found["can0"]["fd_capable"]) == (
        False, 16, False)
    assert (found["vcan0"]["up"], found["vcan0"]["mtu"], found["vcan0"]["fd_capable"]) == (
        True, 72, True)


def test_missing_or_garbled_sysfs_values_are_none_not_an_error(tmp_path: Path) -> None:
    """No flags file and a non-numeric MTU give None for up, mtu and fd_capable."""
    make_can_link(tmp_path, "can0", flags=None, mtu="n/a")
    (item,) = can_interfaces(tmp_path, [])
    assert (item["up"], item["mtu"], item["fd_capable"]) == (None, None, None)
