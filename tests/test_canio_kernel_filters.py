"""Socketcan options: kernel receive filters from the input port (the contract's IDs), CAN FD.

No AF_CAN is needed: python-can's ``can.Bus`` is replaced by a recorder of its arguments.
The socketcan suite (tests/socketcan/) proves the kernel side in the vcan guest.
"""

from __future__ import annotations

from typing import Any, ClassVar

import can
import pytest

from cps_controller.canio.buses import open_bus
from cps_controller.canio.contract import GROUPS, Contract
from cps_controller.canio.port import InputPort
from cps_controller.config import BusConfig, CpsConfig
from cps_controller.runtime.build import build_service

# dbc/cps.dbc: chamber 0x100, currents 0x110, position 0x120, joystick 0x200, supply 0x210,
# status 0x300.
CONTRACT_IDS = [0x100, 0x110, 0x120, 0x200, 0x210, 0x300]


class RecordingBus:
    """Stands in for ``can.Bus``: keeps the keyword arguments it was opened with."""

    opened: ClassVar[list[dict[str, Any]]] = []

    def __init__(self, **kwargs: Any) -> None:
        RecordingBus.opened.append(kwargs)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        return None

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        return None

    def shutdown(self) -> None:
        return None


@pytest.fixture
def recorded(monkeypatch: pytest.MonkeyPatch) -> list[dict[str, Any]]:
    RecordingBus.opened = []
    monkeypatch.setattr(can, "Bus", RecordingBus)
    return RecordingBus.opened


def test_the_input_port_filters_every_contract_id_on_its_11_id_bits(contract: Contract) -> None:
    """The port's filters are the contract's IDs (its input groups and our own outputs, the
    six of dbc/cps.dbc among them), once each, mask 0x7FF each."""
    filters = InputPort(contract).kernel_filters()
    ids = sorted({contract.message(group).frame_id for group in GROUPS})
    assert set(CONTRACT_IDS) <= set(ids)
    assert filters == [{"can_id": frame_id, "can_mask": 0x7FF} for frame_id in ids]


def test_socketcan_is_opened_with_the_filters_given(recorded: list[dict[str, Any]]) -> None:
    """open_bus hands can_filters to the socketcan backend."""
    filters = [{"can_id": 0x100, "can_mask": 0x7FF}]
    open_bus(BusConfig(interface="socketcan", channel="vcan0"), can_filters=filters)
    assert recorded[0]["interface"] == "socketcan"
    assert recorded[0]["can_filters"] == filters


def test_filters_named_in_the_bus_kwargs_win(recorded: list[dict[str, Any]]) -> None:
    """A bus.kwargs can_filters entry is kept as configured."""
    own = [{"can_id": 0x7A0, "can_mask": 0x7FF}]
    cfg = BusConfig(interface="socketcan", channel="vcan0", kwargs={"can_filters": own})
    open_bus(cfg, can_filters=[{"can_id": 0x100, "can_mask": 0x7FF}])
    assert recorded[0]["can_filters"] == own


def test_a_virtual_bus_ignores_the_filters_so_the_port_still_counts_foreign_frames() -> None:
    """On the virtual backend a frame of another ID still arrives (no software filter)."""
    cfg = BusConfig(interface="virtual", channel="test-kernel-filters-virtual")
    filters = [{"can_id": 0x100, "can_mask": 0x7FF}]
    receiver, sender = open_bus(cfg, can_filters=filters), open_bus(cfg)
    try:
        sender.send(can.Message(arbitration_id=0x7A0, is_extended_id=False, data=bytes(8)))
        received = receiver.recv(1.0)
        assert received is not None and received.arbitration_id == 0x7A0
    finally:
        receiver.shutdown()
        sender.shutdown()


def test_the_live_service_opens_socketcan_with_the_ports_filters(
        cfg: CpsConfig, recorded: list[dict[str, Any]]) -> None:
    """build_service (run) opens socketcan, and re-opens it, with the contract's filters."""
    bus = type(cfg.bus).model_validate({**cfg.bus.model_dump(), "interface": "socketcan",
                                        "channel": "vcan0"})
    service = build_service(cfg.model_copy(update={"bus": bus}))
    service.open_bus()  # what the service calls to re-open after a bus error
    expected = InputPort(Contract.from_config(cfg)).kernel_filters()
    assert {item["can_id"] for item in expected} >= set(CONTRACT_IDS)
    assert [item["can_filters"] for item in recorded] == [expected, expected]


def test_socketcan_takes_can_fd_frames_so_the_port_can_count_them(
        recorded: list[dict[str, Any]]) -> None:
    """The socketcan socket is opened with fd=True (a classic socket never sees FD frames)."""
    open_bus(BusConfig(interface="socketcan", channel="vcan0"))
    assert recorded[0]["fd"] is True


def test_fd_can_be_turned_off_in_the_bus_kwargs(recorded: list[dict[str, Any]]) -> None:
    """bus.kwargs fd = false is kept."""
    open_bus(BusConfig(interface="socketcan", channel="vcan0", kwargs={"fd": False}))
    assert recorded[0]["fd"] is False



def _kernel_passes(filters: list[dict[str, Any]], arbitration_id: int, extended: bool) -> bool:
    """What the kernel's CAN_RAW filter does with python-can's filter dicts: with an
    ``extended`` key the frame kind must match too (the EFF flag joins id and mask)."""
    for item in filters:
        mask, can_id = item["can_mask"], item["can_id"]
        if "extended" in item and item["extended"] != extended:
            continue
        if arbitration_id & mask == can_id & mask:
            return True
    return False


def test_the_j1939_example_filters_pass_its_29_bit_ids_from_any_priority() -> None:
    """29-bit messages (config/examples/j1939_excavator.toml) get 29-bit filters: every mapped
    message passes, a J1939 one also under another priority; an unrelated 29-bit ID does not."""
    from pathlib import Path

    from cps_controller.canio.ids import EXTENDED_FLAG
    from cps_controller.config import load_config

    example = Path(__file__).resolve().parents[1] / "config" / "examples" / "j1939_excavator.toml"
    contract = Contract.from_config(load_config(example))
    filters = InputPort(contract).kernel_filters()
    keys = [key for key in contract.messages_by_key() if key & EXTENDED_FLAG]
    assert keys, "the example has 29-bit messages"
    for key in keys:
        arbitration_id = key & ~EXTENDED_FLAG
        assert _kernel_passes(filters, arbitration_id, True), hex(arbitration_id)
        reprioritised = (arbitration_id & 0x03FFFFFF) | (7 << 26)
        if contract.matcher.key_of(reprioritised, True) is not None:  # matched by PGN
            assert _kernel_passes(filters, reprioritised, True), hex(reprioritised)
    assert not _kernel_passes(filters, 0x1CEBFF00, True)
