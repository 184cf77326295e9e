"""The hub's admission rule: only our clients' WebSocket upgrade of ``/`` is admitted."""

from __future__ import annotations

import base64

import pytest
from hypothesis import given
from hypothesis import strategies as st

from cps_controller.canio.hub_guard import BUS_PATH, HUB_ORIGIN, check_request


def upgrade_headers(**overrides: list[str] | None) -> dict[str, list[str]]:
    """A well-formed client handshake with our Origin; ``name=None`` removes a header."""
    headers: dict[str, list[str] | None] = {
        "host": ["127.0.0.1:54701"],
        "upgrade": ["WebSocket"],
        "connection": ["Upgrade"],
        "sec-websocket-key": [base64.b64encode(bytes(range(16))).decode()],
        "sec-websocket-version": ["13"],
        "sec-websocket-protocol": ["can.binary+json.v1,can.json.v1"],
        "origin": [HUB_ORIGIN],
    }
    headers.update({name.replace("_", "-"): value for name, value in overrides.items()})
    return {name: value for name, value in headers.items() if value is not None}


def test_our_clients_handshake_is_admitted() -> None:
    """GET / with Upgrade: websocket, our Origin and a valid key and version is admitted."""
    assert check_request("GET", BUS_PATH, upgrade_headers()) is None


@pytest.mark.parametrize("target", [
    "/../../../../etc/hostname", "/..%2f..%2fetc/hostname", "/index.html", "/assets/app.js",
    "//", "/?x=1", "http://127.0.0.1:54701/", "*", "",
])
def test_any_other_path_is_404_even_as_an_upgrade_with_our_origin(target: str) -> None:
    """A request for any path but / gets 404, even a well-formed upgrade with our Origin."""
    refusal = check_request("GET", target, upgrade_headers())
    assert refusal is not None and refusal.status == 404 and refusal.kind == "not_the_bus"


@pytest.mark.parametrize("method", ["HEAD", "POST", "PUT", "DELETE", "OPTIONS", "TRACE", "FOO"])
def test_any_other_method_is_404(method: str) -> None:
    """HEAD, POST, OPTIONS... and unknown methods get 404, whatever the headers."""
    refusal = check_request(method, BUS_PATH, upgrade_headers())
    assert refusal is not None and refusal.status == 404


def test_a_plain_get_of_the_bus_path_is_404() -> None:
    """GET / without Upgrade: websocket (a browser opening the page) gets 404, not a page."""
    refusal = check_request("GET", BUS_PATH, upgrade_headers(upgrade=None))
    assert refusal is not None and refusal.status == 404
    refusal = check_request("GET", BUS_PATH, upgrade_headers(upgrade=["h2c"]))
    assert refusal is not None and refusal.status == 404


def test_a_missing_origin_is_403() -> None:
    """An upgrade without Origin (a stock non-browser client) is refused with 403."""
    refusal = check_request("GET", BUS_PATH, upgrade_headers(origin=None))
    assert refusal is not None and (refusal.status, refusal.kind) == (403, "origin_missing")
    assert HUB_ORIGIN in refusal.reason  # tells the operator what our clients send


@pytest.mark.parametrize("origin", [
    "http://evil.example", "null", "", "http://127.0.0.1:54701", "http://localhost:54701",
    "https://127.0.0.1", "file://", HUB_ORIGIN.upper(), HUB_ORIGIN + "/", HUB_ORIGIN + ".evil",
])
def test_a_foreign_origin_is_403(origin: str) -> None:
    """Any Origin but ours, the hub's own loopback address and null included, gets 403."""
    refusal = check_request("GET", BUS_PATH, upgrade_headers(origin=[origin]))
    assert refusal is not None and refusal.status == 403


def test_two_origin_headers_are_403_even_if_one_is_ours() -> None:
    """A repeated Origin header is refused, whichever order the values come in."""
    for values in ([HUB_ORIGIN, "http://evil.example"], ["http://evil.example", HUB_ORIGIN]):
        refusal = check_request("GET", BUS_PATH, upgrade_headers(origin=values))
        assert refusal is not None and (refusal.status, refusal.kind) == (403, "origin_foreign")


@pytest.mark.parametrize(("overrides", "status"), [
    ({"connection": ["keep-alive"]}, 400),
    ({"connection": None}, 400),
    ({"sec_websocket_version": ["8"]}, 426),
    ({"sec_websocket_version": None}, 426),
    ({"sec_websocket_key": None}, 400),
    ({"sec_websocket_key": ["not base64!"]}, 400),
    ({"sec_websocket_key": [base64.b64encode(b"short").decode()]}, 400),
    ({"sec_websocket_key": ["ÄÖÜ"]}, 400),
    ({"sec_websocket_key": ["a", "b"]}, 400),
])
def test_a_malformed_handshake_with_our_origin_is_refused(
    overrides: dict[str, list[str] | None], status: int
) -> None:
    """A bad Connection, version or key is refused with 400 or 426, never handed on."""
    refusal = check_request("GET", BUS_PATH, upgrade_headers(**overrides))
    assert refusal is not None and refusal.status == status


def test_connection_with_several_tokens_naming_upgrade_is_admitted() -> None:
    """``Connection: keep-alive, Upgrade`` (what browsers send) names upgrade."""
    assert check_request("GET", BUS_PATH, upgrade_headers(connection=["keep-alive, Upgrade"])) \
        is None


@given(origin=st.text(max_size=60))
def test_no_origin_but_ours_is_ever_admitted(origin: str) -> None:
    """Whatever single Origin value arrives, only HUB_ORIGIN itself is admitted."""
    refusal = check_request("GET", BUS_PATH, upgrade_headers(origin=[origin]))
    assert (refusal is None) == (origin.strip() == HUB_ORIGIN)


@given(method=st.text(max_size=10), target=st.text(max_size=60),
       names=st.lists(st.sampled_from(["origin", "upgrade", "connection", "sec-websocket-key",
                                       "sec-websocket-version", "x"]), max_size=8),
       value=st.text(max_size=30))
def test_the_rule_never_raises_and_admits_only_get_of_the_bus_path(
    method: str, target: str, names: list[str], value: str
) -> None:
    """Arbitrary request lines and headers give a refusal or None, never an exception."""
    headers: dict[str, list[str]] = {}
    for name in names:
        headers.setdefault(name, []).append(value)
    refusal = check_request(method, target, headers)
    if refusal is None:
        assert method == "GET" and target == BUS_PATH
        assert [origin.strip() for origin in headers["origin"]] == [HUB_ORIGIN]
    else:
        assert refusal.status in (400, 403, 404, 426)
