"""The SDK's own behaviour: retries, backoff and error mapping. The transport is injected (as
httpx intends) to script server answers; the real server is exercised in test_api.py."""

from __future__ import annotations

import json
import ssl

import httpx
import pytest

from autorl.client import (
    APIError,
    Client,
    Conflict,
    Invalid,
    NotFound,
    PayloadTooLarge,
    ServerError,
    ServerUnavailable,
    Unauthorized,
)
from helpers import free_port

LEASE = {"should_stop": False, "lease_expires_at": None}


def scripted(*answers: tuple[int, object]) -> tuple[Client, list[httpx.Request]]:
    seen: list[httpx.Request] = []
    queue = list(answers)

    def handler(request: httpx.Request) -> httpx.Response:
        seen.append(request)
        status, body = queue.pop(0)
        return httpx.Response(status, json=body)

    client = Client("http://test", retries=3, backoff=0.001, transport=httpx.MockTransport(handler))
    return client, seen


def test_idempotent_calls_retry_5xx() -> None:
    c, seen = scripted((503, {"detail": "busy"}), (500, {"detail": "x"}), (200, LEASE))
    assert c.heartbeat(1, "w").should_stop is False
    assert len(seen) == 3


def test_non_idempotent_calls_retry_only_503() -> None:
    c, seen = scripted((500, {"detail": "boom", "code": "internal"}))
    with pytest.raises(ServerError, match="boom"):
        c.suggest(1, "w")
    assert len(seen) == 1  # a 500 may have leased: not repeated
    c, seen = scripted((503, {"detail": "busy"}), (200, {"trials": []}))
    assert c.suggest(1, "w") == []
    assert len(seen) == 2


def test_gives_up_after_the_retries() -> None:
    c, seen = scripted(*[(503, {"detail": "busy"})] * 4)
    with pytest.raises(ServerError, match="busy"):
        c.get_study(1)
    assert len(seen) == 4


@pytest.mark.parametrize(
    ("status", "error"),
    [(401, Unauthorized), (404, NotFound), (409, Conflict), (413, PayloadTooLarge), (422, Invalid)],
)
def test_errors_map_to_the_sdk_tree(status: int, error: type[APIError]) -> None:
    c, seen = scripted((status, {"detail": "what went wrong", "code": "x"}))
    with pytest.raises(error, match="what went wrong") as info:
        c.get_trial(5)
    assert info.value.status_code == status and len(seen) == 1
    if status == 404:
        assert isinstance(info.value, KeyError)


def test_token_and_body_on_the_wire() -> None:
    seen: list[httpx.Request] = []

    def handler(request: httpx.Request) -> httpx.Response:
        seen.append(request)
        return httpx.Response(200, json=LEASE)

    c = Client("http://test/", token="secret-token-123456", transport=httpx.MockTransport(handler))
    c.add_measurement(3, "w1", 100, {"fitness": 1.5})
    (req,) = seen
    assert req.headers["Authorization"] == "Bearer secret-token-123456"
    assert req.url.path == "/api/v1/trials/3/measurements"
    assert json.loads(req.content) == {"worker_id": "w1", "step": 100, "metrics": {"fitness": 1.5}}


def test_unreachable_server() -> None:
    with Client(f"http://127.0.0.1:{free_port()}", retries=2, backoff=0.001) as c:
        with pytest.raises(ServerUnavailable, match="cannot reach"):
            c.list_studies()
        assert c.health() is False


def test_clients_share_one_verifying_tls_context() -> None:
    """Made once per process (a client used to read the CA bundle for itself, ~20 ms each), and
    as strict as httpx's own default: certificates and host names are checked."""
    from autorl.client._client import tls_context

    a, b = Client("https://example.invalid"), Client("http://127.0.0.1:1")
    try:
        assert tls_context() is tls_context()
        ctx = tls_context()
        assert ctx.verify_mode == ssl.CERT_REQUIRED and ctx.check_hostname
        assert ctx.cert_store_stats()["x509_ca"] > 0  # the CA bundle is loaded
    finally:
        a.close()
        b.close()
