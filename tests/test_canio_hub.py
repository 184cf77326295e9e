"""The bench hub: our remote clients exchange frames through it; it serves no files, admits no
foreign or missing Origin, binds loopback by default; the ``hub`` subprocess stops on SIGTERM."""

from __future__ import annotations

import base64
import http.client
import json
import os
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import pytest

from cps_controller.canio.buses import open_bus
from cps_controller.canio.hub import Hub
from cps_controller.canio.hub_guard import DEFAULT_HUB_HOST, HUB_ORIGIN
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


# --- the web side: no files, no foreign or missing Origin (issue 17, item 6) -------------------

IO_TIMEOUT_S = 10.0  # bound on every socket read below; never asserted as timing
TRAVERSAL = "/.." * 24 + "/etc/hostname"


@pytest.fixture
def hub() -> Iterator[Hub]:
    with Hub(port=0, channel=f"hub-web-{os.getpid()}") as running:
        yield running


def raw_request(port: int, request: bytes) -> bytes:
    """Send ``request`` as is on a fresh TCP connection; everything the hub answers, to close."""
    with socket.create_connection(("127.0.0.1", port), timeout=IO_TIMEOUT_S) as sock:
        sock.sendall(request)
        chunks = []
        while chunk := sock.recv(65536):
            chunks.append(chunk)
    return b"".join(chunks)


def upgrade_request(path: str = "/", origin: str | None = HUB_ORIGIN, **extra: str) -> bytes:
    """A WebSocket client handshake as python-can-remote's client sends it, plus ``Origin``."""
    headers = {
        "Host": "127.0.0.1", "Upgrade": "WebSocket", "Connection": "Upgrade",
        "Sec-WebSocket-Key": base64.b64encode(os.urandom(16)).decode(),
        "Sec-WebSocket-Version": "13", "Sec-WebSocket-Protocol": "can.json.v1", **extra,
    }
    if origin is not None:
        headers["Origin"] = origin
    lines = [f"GET {path} HTTP/1.1", *(f"{name}: {value}" for name, value in headers.items())]
    return ("\r\n".join(lines) + "\r\n\r\n").encode()


def status_of(response: bytes) -> int:
    return int(response.split(b" ", 2)[1])


def hostname_bytes() -> bytes:
    return Path("/etc/hostname").read_bytes().strip()


def test_the_stock_python_can_remote_server_does_serve_files_by_traversal() -> None:
    """Why we wrap: the library's own server returns /etc/hostname for a ../ path (if this
    starts to fail, python-can-remote changed; re-read canio/hub.py's docstring)."""
    from can_remote import RemoteServer

    server = RemoteServer("127.0.0.1", 0, interface="virtual", channel="stock-server")
    thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.05})
    thread.start()
    try:
        conn = http.client.HTTPConnection("127.0.0.1", server.server_port, timeout=IO_TIMEOUT_S)
        conn.request("GET", TRAVERSAL)
        response = conn.getresponse()
        assert response.status == 200 and response.read().strip() == hostname_bytes()
        conn.close()
    finally:
        server.shutdown()
        server.server_close()
        thread.join(IO_TIMEOUT_S)


@pytest.mark.parametrize("path", [
    TRAVERSAL, "/..%2f..%2f..%2f..%2f..%2f..%2f..%2f..%2f..%2f..%2f..%2fetc%2fhostname",
    "/index.html", "/", "/assets/", "/web/index.html",
])
def test_a_get_of_any_path_is_404_and_serves_no_file(hub: Hub, path: str) -> None:
    """http.client GET of a ../ path, a file of the library's web page or / itself: 404."""
    conn = http.client.HTTPConnection("127.0.0.1", hub.port, timeout=IO_TIMEOUT_S)
    conn.request("GET", path)
    response = conn.getresponse()
    body = response.read()
    conn.close()
    assert response.status == 404
    assert hostname_bytes() not in body and b"<script" not in body.lower()
    assert hub.tally.snapshot()["refused"] == {"not_the_bus": 1}


@pytest.mark.parametrize("request_bytes", [
    f"GET {TRAVERSAL} HTTP/1.0\r\n\r\n".encode(),
    f"GET {TRAVERSAL}\r\n\r\n".encode(),  # HTTP/0.9: the answer is the body alone
    b"GET /../../../../../../../../../../../../etc/passwd HTTP/1.1\r\nHost: x\r\n\r\n",
])
def test_a_raw_socket_traversal_gets_no_file(hub: Hub, request_bytes: bytes) -> None:
    """A ../ request written straight to the socket (1.1, 1.0, 0.9) answers 404, no file."""
    response = raw_request(hub.port, request_bytes)
    assert b"404" in response.split(b"\r\n", 1)[0]
    assert hostname_bytes() not in response and b"root:" not in response


@pytest.mark.parametrize("method", ["HEAD", "POST", "PUT", "DELETE", "OPTIONS", "FOO"])
def test_every_other_method_is_404(hub: Hub, method: str) -> None:
    """HEAD, POST, OPTIONS... and an unknown method get 404, not python-can-remote's 501."""
    response = raw_request(
        hub.port, f"{method} / HTTP/1.1\r\nHost: x\r\nContent-Length: 0\r\n\r\n".encode()
    )
    assert status_of(response) == 404


@pytest.mark.parametrize("origin", ["http://evil.example", "null", "http://127.0.0.1"])
def test_a_websocket_upgrade_with_a_foreign_origin_is_refused(hub: Hub, origin: str) -> None:
    """A browser's upgrade (a web page's Origin, null, even the hub's own host): 403."""
    response = raw_request(hub.port, upgrade_request(origin=origin))
    assert status_of(response) == 403 and b"101" not in response.split(b"\r\n", 1)[0]
    snapshot = hub.tally.snapshot()
    assert snapshot["refused"] == {"origin_foreign": 1} and snapshot["admitted"] == 0


def test_a_websocket_upgrade_without_origin_is_refused(hub: Hub) -> None:
    """An upgrade with no Origin (python-can-remote's stock client sends none): 403."""
    response = raw_request(hub.port, upgrade_request(origin=None))
    assert status_of(response) == 403 and HUB_ORIGIN.encode() in response
    assert hub.tally.snapshot()["refused"] == {"origin_missing": 1}


def test_the_stock_remote_client_is_refused_and_ours_is_admitted(hub: Hub) -> None:
    """can.Bus(interface="remote") sends no Origin and fails the handshake; open_bus succeeds."""
    with pytest.raises(AssertionError, match="Unexpected response status"):
        can.Bus(interface="remote", channel=hub.url)
    bus = open_bus(BusConfig(interface="remote", channel=hub.url))
    bus.shutdown()
    snapshot = hub.tally.snapshot()
    assert snapshot["refused"] == {"origin_missing": 1} and snapshot["admitted"] == 1


def test_an_upgrade_with_our_origin_on_another_path_is_404(hub: Hub) -> None:
    """WebSocket is served on the bus path only: /other with our Origin gets 404."""
    assert status_of(raw_request(hub.port, upgrade_request(path="/other"))) == 404


def test_a_bad_version_gets_426_naming_13(hub: Hub) -> None:
    """An upgrade of a version the hub does not speak gets 426 and Sec-WebSocket-Version: 13."""
    response = raw_request(hub.port, upgrade_request(**{"Sec-WebSocket-Version": "8"}))
    assert status_of(response) == 426 and b"Sec-WebSocket-Version: 13" in response


def test_our_clients_exchange_frames_both_ways_through_the_guarded_hub(hub: Hub) -> None:
    """Two open_bus clients of the hub see each other's frames, after refusals too."""
    raw_request(hub.port, upgrade_request(origin="http://evil.example"))
    raw_request(hub.port, f"GET {TRAVERSAL} HTTP/1.0\r\n\r\n".encode())
    cfg = BusConfig(interface="remote", channel=hub.url)
    first, second = open_bus(cfg), open_bus(cfg)
    try:
        first.send(can.Message(arbitration_id=0x101, is_extended_id=False, data=b"\x01" * 8))
        got = second.recv(IO_TIMEOUT_S)
        assert got is not None and (got.arbitration_id, bytes(got.data)) == (0x101, b"\x01" * 8)
        second.send(can.Message(arbitration_id=0x102, is_extended_id=False, data=b"\x02" * 8))
        got = first.recv(IO_TIMEOUT_S)
        assert got is not None and (got.arbitration_id, bytes(got.data)) == (0x102, b"\x02" * 8)
    finally:
        first.shutdown()
        second.shutdown()
    snapshot = hub.tally.snapshot()
    assert snapshot["admitted"] == 2 and sum(snapshot["refused"].values()) == 2


def test_a_client_that_breaks_the_protocol_ends_only_its_session(hub: Hub) -> None:
    """An admitted client whose first message is not a bus request is counted; others go on."""
    with socket.create_connection(("127.0.0.1", hub.port), timeout=IO_TIMEOUT_S) as sock:
        sock.sendall(upgrade_request())
        assert sock.recv(4096).startswith(b"HTTP/1.1 101")
        payload = b"not json"
        mask = b"\x00\x00\x00\x00"
        sock.sendall(bytes([0x81, 0x80 | len(payload)]) + mask + payload)  # masked text frame
        while sock.recv(4096):  # the hub closes this session
            pass
    bus = open_bus(BusConfig(interface="remote", channel=hub.url))
    bus.shutdown()
    snapshot = hub.tally.snapshot()
    assert snapshot["admitted"] == 2 and snapshot["client_errors"] == 1
    assert "JSONDecodeError" in snapshot["last_client_error"]


def test_a_connection_that_never_sends_a_request_is_closed_and_the_hub_serves_on() -> None:
    """An idle connection is dropped after the handshake time-out; clients are served on."""
    with Hub(port=0, channel="hub-idle", handshake_timeout_s=0.2) as hub, \
            socket.create_connection(("127.0.0.1", hub.port), timeout=IO_TIMEOUT_S) as idle:
        assert idle.recv(1) == b""  # closed by the hub (bounded by IO_TIMEOUT_S)
        bus = open_bus(BusConfig(interface="remote", channel=hub.url))
        try:
            bus.send(can.Message(arbitration_id=0x103, is_extended_id=False, data=b"\x03" * 8))
        finally:
            bus.shutdown()
        assert hub.tally.snapshot()["admitted"] == 1


def test_an_admitted_session_outlives_the_handshake_time_out() -> None:
    """The time-out guards the request only: a quiet bus session longer than it stays open."""
    with Hub(port=0, channel="hub-quiet", handshake_timeout_s=0.2) as hub:
        cfg = BusConfig(interface="remote", channel=hub.url)
        first, second = open_bus(cfg), open_bus(cfg)
        try:
            assert first.recv(0.5) is None  # quiet for longer than the time-out
            second.send(can.Message(arbitration_id=0x104, is_extended_id=False, data=b"\x04" * 8))
            got = first.recv(IO_TIMEOUT_S)
            assert got is not None and got.arbitration_id == 0x104
        finally:
            first.shutdown()
            second.shutdown()


def test_a_non_positive_handshake_time_out_is_refused() -> None:
    """Hub(handshake_timeout_s=0) raises BusError naming the value."""
    with pytest.raises(BusError, match="time-out 0"):
        Hub(port=0, handshake_timeout_s=0)


def test_the_hub_binds_loopback_by_default(hub: Hub) -> None:
    """With no host given the hub listens on 127.0.0.1 only, and `hub --help` says so."""
    assert DEFAULT_HUB_HOST == "127.0.0.1" and hub.host == "127.0.0.1"
    assert hub._server is not None and hub._server.socket.getsockname()[0] == "127.0.0.1"
    with pytest.raises(BusError, match="outside loopback"):
        Hub(host="0.0.0.0", port=0)


@pytest.mark.bench
def test_the_hub_process_logs_refused_requests(
    hub_process: tuple[subprocess.Popen[str], dict[str, Any]],
) -> None:
    """A refused upgrade shows as one hub_refused line with its kind, and in hub_stopped."""
    proc, listening = hub_process
    assert listening["origin"] == HUB_ORIGIN
    raw_request(listening["port"], upgrade_request(origin="http://evil.example"))
    refused = _read_event(proc, "hub_refused", START_TIMEOUT_S)
    assert refused["refused"] == {"origin_foreign": 1}
    assert "evil.example" in refused["last_refused"]["reason"]
    proc.send_signal(signal.SIGTERM)
    stopped = _read_event(proc, "hub_stopped", STOP_TIMEOUT_S)
    assert stopped["refused"] == {"origin_foreign": 1} and stopped["admitted"] == 0
    assert proc.wait(STOP_TIMEOUT_S) == 0
