"""The bus factory: virtual, socketcan, remote, other interfaces, and refusals."""

from __future__ import annotations

import socket

import can
import pytest

from cps_controller.canio.buses import is_loopback_host, open_bus, remote_url
from cps_controller.config import BusConfig
from cps_controller.errors import BusError, BusUnavailableError


def _af_can_available() -> bool:
    try:
        sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except (OSError, AttributeError):
        return False
    sock.close()
    return True


HAS_AF_CAN = _af_can_available()


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


def test_two_virtual_buses_on_one_channel_exchange_frames() -> None:
    """Two virtual buses opened from one BusConfig see each other's frames."""
    cfg = BusConfig(interface="virtual", channel="test-buses-exchange")
    first, second = open_bus(cfg), open_bus(cfg)
    try:
        first.send(can.Message(arbitration_id=0x123, is_extended_id=False, data=b"\x01"))
        received = second.recv(1.0)
        assert received is not None and received.arbitration_id == 0x123
    finally:
        first.shutdown()
        second.shutdown()


def test_receive_own_messages_is_passed_to_the_backend() -> None:
    """With receive_own_messages a virtual bus receives what it sent."""
    bus = open_bus(BusConfig(channel="test-buses-own"), receive_own_messages=True)
    try:
        bus.send(can.Message(arbitration_id=0x10, is_extended_id=False))
        assert bus.recv(1.0) is not None
    finally:
        bus.shutdown()


def test_udp_multicast_is_refused() -> None:
    """interface udp_multicast is refused with a BusError naming the alternatives."""
    with pytest.raises(BusError, match=r"multicast.*hub"):
        open_bus(BusConfig(interface="udp_multicast"))


def test_an_unknown_interface_is_a_bus_error() -> None:
    """An interface python-can does not know raises BusError naming it."""
    with pytest.raises(BusError, match="no_such_iface"):
        open_bus(BusConfig(interface="no_such_iface"))


@pytest.mark.parametrize("host", ["127.0.0.1", "127.5.6.7", "::1", "localhost", "[::1]"])
def test_loopback_hosts_are_recognised(host: str) -> None:
    """127.0.0.0/8, ::1 and localhost count as loopback."""
    assert is_loopback_host(host)


@pytest.mark.parametrize("host", ["10.0.0.1", "0.0.0.0", "example.com", "192.168.1.5"])
def test_other_hosts_are_not_loopback(host: str) -> None:
    """Private, wildcard and named hosts are not loopback."""
    assert not is_loopback_host(host)


def test_remote_outside_loopback_is_refused_without_the_flag() -> None:
    """A remote hub address outside loopback is refused unless allow_non_loopback is set."""
    with pytest.raises(BusError, match="outside loopback"):
        open_bus(BusConfig(interface="remote", channel="ws://10.1.2.3:54701/"))


def test_remote_without_a_hub_says_to_start_one() -> None:
    """Connecting to a port where no hub listens raises BusError telling to start the hub."""
    port = _free_port()
    with pytest.raises(BusError, match=f"cps-controller hub --port {port}"):
        open_bus(BusConfig(interface="remote", channel=f"ws://127.0.0.1:{port}/"))


def test_remote_channel_without_scheme_is_normalised() -> None:
    """A remote channel given as host:port becomes ws://host:port."""
    assert remote_url("127.0.0.1:1234") == ("ws://127.0.0.1:1234", "127.0.0.1", 1234)


@pytest.mark.skipif(HAS_AF_CAN, reason="this host has SocketCAN")
def test_socketcan_without_af_can_is_unavailable_with_advice() -> None:
    """On a kernel without AF_CAN, socketcan raises BusUnavailableError naming virtual/hub."""
    with pytest.raises(BusUnavailableError, match=r"no SocketCAN on this host.*virtual.*hub"):
        open_bus(BusConfig(interface="socketcan", channel="vcan0"))


@pytest.mark.socketcan
@pytest.mark.skipif(not HAS_AF_CAN, reason="socket.AF_CAN cannot be opened on this host")
def test_socketcan_vcan0_opens_or_names_the_missing_interface() -> None:
    """Where SocketCAN exists, vcan0 opens, or a missing vcan0 is a BusError saying how."""
    try:
        bus = open_bus(BusConfig(interface="socketcan", channel="vcan0"))
    except BusError as err:
        assert "vcan0" in str(err)
    else:
        bus.shutdown()
