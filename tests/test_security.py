"""What the server answers to (issue 18): only its own names, no state change asked for by a
browser page of another origin, tokens kept out of the process list and refused when no client
could send them, nosniff on every answer. Against a real token-less server on loopback (the
default, and what `autorl run` starts), as the red-team pass probed it."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from pydantic import SecretStr
from threadpoolctl import threadpool_limits

from autorl.client import Client, Forbidden, Invalid
from autorl.client._errors import error_for
from helpers import ROOT, InProcess, server_process

TOKEN = "a-security-test-token-0123456789"
STUDY = {
    "name": "guarded",
    "algorithm": "random",
    "parameters": [{"name": "x", "type": "float", "min": 0.0, "max": 1.0}],
    "max_trials": 4,
    "parallel_trials": 2,
}


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    url = f"sqlite:///{tmp_path_factory.mktemp('site') / 'autorl.db'}"
    with server_process(url) as base:
        yield base


def _port(base: str) -> int:
    return int(base.rsplit(":", 1)[1])


def _running_study(base: str, name: str) -> int:
    with Client(base, retries=0) as c:
        return c.create_study({**STUDY, "name": name}).id


def test_a_rebound_name_is_refused_and_the_own_names_answer(live: str) -> None:
    port = _port(live)
    page = httpx.get(f"{live}/api/v1/studies", headers={"Host": f"rebind.test:{port}"})
    assert page.status_code == 403, page.text
    assert page.json()["code"] == "forbidden" and "rebind.test" in page.json()["detail"]
    assert "--allowed-host" in page.json()["detail"]
    # The artifact download the rebound page made, and the dashboard itself.
    assert httpx.get(f"{live}/", headers={"Host": f"rebind.test:{port}"}).status_code == 403
    for own in (f"127.0.0.1:{port}", f"localhost:{port}", f"[::1]:{port}", "LOCALHOST."):
        assert httpx.get(f"{live}/api/v1/studies", headers={"Host": own}).status_code == 200, own


def test_a_page_of_another_origin_cannot_stop_a_study(live: str) -> None:
    port = _port(live)
    study = _running_study(live, "cross-site")
    stop = f"{live}/api/v1/studies/{study}/stop"
    # What Chromium sent for the red team's fetch(stop, {method: "POST", mode: "no-cors"}) from
    # a page on another port of localhost, then the same without the fetch metadata (an older
    # browser), a sandboxed page, and a form on another site.
    for headers in (
        {"Origin": f"http://127.0.0.1:{port + 1}", "Sec-Fetch-Site": "same-site"},
        {"Origin": f"http://localhost:{port + 1}"},
        {"Origin": "null"},
        {"Origin": "https://evil.test", "Sec-Fetch-Site": "cross-site"},
        {"Sec-Fetch-Site": "cross-site"},
    ):
        r = httpx.post(stop, headers=headers)
        assert r.status_code == 403, (headers, r.text)
        assert r.json()["code"] == "forbidden" and "another" in r.json()["detail"]
    with Client(live) as c:
        assert c.get_study(study).state == "running"
    # The dashboard's own request (same origin) and a program's (no Origin at all) go through.
    own = {"Origin": f"http://127.0.0.1:{port}", "Sec-Fetch-Site": "same-origin"}
    assert httpx.post(stop, headers=own).status_code == 200
    assert httpx.post(stop).status_code == 200


def test_json_operations_take_only_json(live: str) -> None:
    body = '{"name": "plain", "parameters": [], "max_trials": 1}'
    r = httpx.post(f"{live}/api/v1/studies", content=body, headers={"Content-Type": "text/plain"})
    assert r.status_code == 415, r.text
    assert r.json()["code"] == "unsupported_media_type" and "application/json" in r.json()["detail"]
    r = httpx.post(f"{live}/api/v1/studies", content=body)  # no Content-Type at all
    assert r.status_code == 415, r.text
    with Client(live) as c:
        assert c.find_study("plain") is None


def test_every_answer_says_nosniff(live: str) -> None:
    study = _running_study(live, "sniff")
    with Client(live) as c:
        trial = c.suggest(study, "w1")[0]
        c.upload_artifact(trial.id, "w1", b"<script>alert(1)</script>")
    for path in (f"/api/v1/trials/{trial.id}/artifact", "/api/v1/studies", "/healthz", "/nope"):
        r = httpx.get(live + path)
        assert r.headers.get("x-content-type-options") == "nosniff", path


@pytest.fixture
def app_with(tmp_path: Path) -> Iterator[Any]:
    """A factory of in-process apps with given settings (each on its own SQLite file)."""
    from autorl.server.app import create_app
    from autorl.server.config import Settings

    made: list[Any] = []

    def make(**kw: object) -> object:
        db = f"sqlite:///{tmp_path / f'{len(made)}.db'}"
        with threadpool_limits(limits=None):  # create_app pins BLAS to one thread for good
            app = create_app(Settings(database_url=db, suggestion_processes=0, **kw))  # type: ignore[arg-type]
        made.append(app)
        return app

    yield make
    for app in made:
        app.state.suggester.close()  # type: ignore[attr-defined]
        app.state.store.db.dispose()  # type: ignore[attr-defined]


def test_allowed_hosts_extend_the_names(app_with: Any) -> None:
    app = app_with(allowed_hosts=["autorl.example.org"])
    for host, status in (("autorl.example.org", 200), ("other.example.org", 403)):
        http = InProcess(app, host=host)
        assert http.get("/studies").status_code == status, host
        http.close()


def test_host_names_follow_the_listening_address() -> None:
    from autorl.server.config import Settings

    assert Settings(host="127.0.0.1").host_names() == {"127.0.0.1", "localhost", "::1"}
    assert Settings(allowed_hosts=["*"]).host_names() is None  # any name
    assert "10.0.0.5" in (Settings(host="10.0.0.5", token=SecretStr(TOKEN)).host_names() or set())
    # All addresses: the names are not known here; the token guards it (see the README).
    assert Settings(host="0.0.0.0", token=SecretStr(TOKEN)).host_names() is None
    env = Settings(host="0.0.0.0", token=SecretStr(TOKEN), allowed_hosts="a.test, b.test")  # type: ignore[arg-type]
    assert env.host_names() == {"127.0.0.1", "localhost", "::1", "a.test", "b.test"}


def test_the_sdk_says_what_a_403_means(live: str) -> None:
    r = httpx.get(f"{live}/api/v1/studies", headers={"Host": "rebind.test"})
    err = error_for(r.status_code, r.json()["detail"], r.json()["code"])
    # Invalid, so a worker refused for the name it uses exits with the message (not retrying).
    assert isinstance(err, Forbidden) and isinstance(err, Invalid)


# --- the token --------------------------------------------------------------------------------


def test_a_token_file_is_the_token(app_with: Any, tmp_path: Path) -> None:
    secret = tmp_path / "token"
    secret.write_text(TOKEN + "\n")  # as `echo TOKEN > FILE` leaves it
    app = app_with(token_file=secret)
    without, holding = InProcess(app), InProcess(app, token=TOKEN)
    assert without.get("/studies").status_code == 401
    assert holding.get("/studies").status_code == 200
    without.close()
    holding.close()


def _server(*args: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    """`autorl server` with these arguments, expected to refuse to start."""
    base = {k: v for k, v in os.environ.items() if not k.startswith("AUTORL_TOKEN")}
    return subprocess.run(
        [sys.executable, "-m", "autorl.cli.main", "server", "--port", "1", *args],
        capture_output=True,
        text=True,
        timeout=60,
        cwd=ROOT,
        env={**base, **(env or {})},
    )


@pytest.mark.parametrize(
    "how",
    ["file-leading-space", "file-two-newlines", "env-trailing-newline", "env-inner-tab"],
)
def test_tokens_no_client_could_send_are_refused_at_start(how: str, tmp_path: Path) -> None:
    secret = tmp_path / "token"
    args: list[str] = []
    env: dict[str, str] = {}
    if how == "file-leading-space":
        secret.write_text(" " + TOKEN)
        args = ["--token-file", str(secret)]
    elif how == "file-two-newlines":
        secret.write_text(TOKEN + "\n\n")
        env = {"AUTORL_TOKEN_FILE": str(secret)}
    elif how == "env-trailing-newline":
        env = {"AUTORL_TOKEN": TOKEN + "\n"}
    else:
        env = {"AUTORL_TOKEN": TOKEN[:8] + "\t" + TOKEN[8:]}
    done = _server(*args, "--db", f"sqlite:///{tmp_path / 'x.db'}", env=env)
    assert done.returncode == 2, done.stderr
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("autorl server: "), done.stderr
    assert "token" in lines[0] and ("whitespace" in lines[0] or "printable" in lines[0])
    assert not (tmp_path / "x.db").exists()  # refused before anything was made


def test_a_token_on_the_command_line_is_warned_against(tmp_path: Path) -> None:
    # An invalid lease makes it stop right after the warning.
    done = _server("--token", TOKEN, "--lease-seconds", "-1")
    assert done.returncode == 2
    warning = done.stderr.splitlines()[0]
    assert "--token shows the token to every local user" in warning and "--token-file" in warning
