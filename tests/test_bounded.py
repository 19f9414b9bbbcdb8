"""What one client or one study may cost (issue 18, item 7): slow and unfinished requests are
cut off, connections are capped, answers and curve reads are bounded, the stopping rule reads
only what is new, and no study's designer keeps the others waiting. Real server processes and
sockets, the store on both backends; the limits set small through settings."""

from __future__ import annotations

import json
import socket
import time
from collections.abc import Iterator
from typing import Any

import httpx
import pytest
from pydantic import ValidationError
from sqlalchemy import insert

from autorl.client import models as wire
from autorl.server.designers.stopping import Curve, StoppingRule, should_stop
from autorl.server.errors import InvalidArgumentError
from autorl.server.models import Measurement
from autorl.server.store import Store
from autorl.server.suggestions import Suggester
from helpers import server_process

SUGGEST = Suggester(background=False)
LIMITS = {
    "AUTORL_HEADER_TIMEOUT_S": "1",
    "AUTORL_BODY_TIMEOUT_S": "1",
    "AUTORL_MAX_CONNECTIONS": "30",
    "AUTORL_MAX_HEADER_BYTES": "8192",
    "AUTORL_MAX_BODY_BYTES": "65536",
}


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    url = f"sqlite:///{tmp_path_factory.mktemp('bounded') / 'autorl.db'}"
    with server_process(url, env=LIMITS) as base:
        yield base


def _connect(base: str) -> socket.socket:
    host, port = base.removeprefix("http://").split(":")
    sock = socket.create_connection((host, int(port)), timeout=10)
    return sock


def _answer(sock: socket.socket) -> bytes:
    """Everything the server sends until it closes the connection (10 s at most; a reset, which
    closing with our bytes unread makes, ends it too)."""
    out = b""
    try:
        while chunk := sock.recv(65536):
            out += chunk
    except ConnectionResetError:
        pass
    return out


def test_an_unfinished_head_is_cut_off(live: str) -> None:
    with _connect(live) as sock:
        sock.sendall(b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: ")  # and no more
        got = _answer(sock)  # a server that kept it would time this recv out instead
    assert got.startswith(b"HTTP/1.1 408"), got


def test_a_trickled_body_is_cut_off(live: str) -> None:
    with _connect(live) as sock:
        head = b"POST /api/v1/studies HTTP/1.1\r\nHost: 127.0.0.1\r\n"
        sock.sendall(head + b"Content-Type: application/json\r\nContent-Length: 1000\r\n\r\n{")
        for _ in range(3):  # a byte now and then, as a slow-loris client sends
            time.sleep(0.3)
            sock.sendall(b" ")
        got = _answer(sock)
    assert got.startswith(b"HTTP/1.1 408"), got
    assert b'"code":"timeout"' in got.replace(b" ", b"")


def test_an_endless_head_is_refused(live: str) -> None:
    with _connect(live) as sock:
        sock.sendall(b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\n")
        try:
            for i in range(40):
                sock.sendall(f"X-Pad-{i}: {'a' * 1000}\r\n".encode())
        except OSError:  # closed under our feet: that is the refusal
            pass
        got = _answer(sock)
    assert got.startswith(b"HTTP/1.1 431") or got == b"", got  # b"": reset with the answer


def test_connections_are_capped_and_the_server_recovers(live: str) -> None:
    idle = [_connect(live) for _ in range(40)]
    try:
        idle[-1].settimeout(5)
        assert _answer(idle[-1]).startswith(b"HTTP/1.1 503")  # past the cap: refused at once
    finally:
        for sock in idle:
            sock.close()
    deadline = time.monotonic() + 10
    while True:  # the ones it held are freed by the head deadline
        try:
            if httpx.get(f"{live}/healthz", timeout=5).status_code == 200:
                break
        except httpx.TransportError:
            pass
        assert time.monotonic() < deadline, "the server did not recover"
        time.sleep(0.2)


def test_large_bodies_are_checked_alike(live: str) -> None:
    """Bodies above strict_json.OFFLOAD_BYTES are checked on a thread: the same answers."""
    pad = {"pad": "x" * 40_000}
    ok = {"name": "big-config", "parameters": [], "max_trials": 1, "config": pad}
    assert httpx.post(f"{live}/api/v1/studies", json=ok).status_code == 201
    bad = json.dumps({**ok, "name": "nan", "config": {**pad, "v": 1}}).replace('"v": 1', '"v": NaN')
    r = httpx.post(
        f"{live}/api/v1/studies", content=bad, headers={"Content-Type": "application/json"}
    )
    assert r.status_code == 422 and "NaN is not a finite number" in r.json()["detail"], r.text


# --- answers and reads bounded ----------------------------------------------------------------


def _spec(**kw: Any) -> wire.StudySpec:
    base: dict[str, Any] = {
        "name": "bounded",
        "algorithm": "random",
        "parameters": [{"name": "x", "type": "float", "min": 0.0, "max": 1.0}],
        "max_trials": 20,
        "parallel_trials": 20,
    }
    return wire.StudySpec.model_validate({**base, **kw})


def test_a_long_curve_comes_in_pages(store: Store) -> None:
    study = store.create_study(_spec())
    (trial,) = store.lease(study.id, worker_id="w", count=1, source=SUGGEST)
    n = wire.CURVE_INLINE + 100
    with store.db.transaction(write=True) as s:  # the points as a worker posts them, at once
        rows = [{"trial_id": trial.id, "step": i, "metrics": {"fitness": i}} for i in range(n)]
        s.execute(insert(Measurement), rows)
    seen = store.get_trial(trial.id)
    assert len(seen.measurements) == wire.CURVE_INLINE and seen.measurements_more
    steps, after = [], -1
    while True:
        page = store.trial_curve(trial.id, after_step=after, limit=250)
        steps += [m.step for m in page.measurements]
        if not page.more:
            break
        after = page.measurements[-1].step
    assert steps == list(range(n))


def test_what_one_request_may_store_is_bounded() -> None:
    too_many = {f"m{i}": 1.0 for i in range(wire.MAX_METRICS + 1)}
    with pytest.raises(ValidationError, match="at most 100 items"):
        wire.MeasurementRequest(worker_id="w", step=1, metrics=too_many)
    with pytest.raises(ValidationError, match="at most 100 items"):
        wire.CompleteRequest(worker_id="w", metrics=too_many)
    with pytest.raises(ValidationError, match="config is"):
        _spec(config={"blob": "x" * wire.MAX_CONFIG_BYTES})


def test_the_stopping_rule_reads_only_what_is_new(store: Store) -> None:
    # median_best: the rule that counts running trials, so it decides from the first points.
    study = store.create_study(_spec(early_stopping={"rule": "median_best", "min_trials": 2}))
    trials = store.lease(study.id, worker_id="w", count=8, source=SUGGEST)
    curves: dict[int, list[tuple[int, float]]] = {t.id: [] for t in trials}
    decisions = []
    for step in range(1, 31):
        for k, t in enumerate(trials):
            value = float(k * step % 7)
            curves[t.id].append((step, value))
            answer = store.add_measurement(
                t.id, worker_id="w", step=step, metrics={"fitness": value}
            )
            others = [Curve(c, c[-1][0]) for tid, c in curves.items() if tid != t.id and c]
            rule = StoppingRule(rule="median_best", min_trials=2)
            want = should_stop(rule, goal="maximize", step=step, own=curves[t.id], others=others)
            decisions.append((answer.should_stop, want))
    assert all(got == want for got, want in decisions)  # the same as the rule on everything
    assert any(want for _, want in decisions)
    cache = next(iter(store._curves.values()))
    before = cache.rows_read
    store.add_measurement(trials[0].id, worker_id="w", step=31, metrics={"fitness": 0.0})
    # Its own curve (31 points) and the one new point, not the study's 241.
    assert cache.rows_read - before <= 32 + 1


def test_a_gp_study_too_wide_for_its_designer_is_refused(store: Store) -> None:
    values = list(range(1000))
    wide = [{"name": f"c{i}", "type": "categorical", "values": values} for i in range(21)]
    with pytest.raises(InvalidArgumentError, match=r"at most 100 dimensions.*21000"):
        store.create_study(_spec(name="wide", algorithm="gp_bandit", parameters=wide))
    assert store.list_studies().total == 0
    store.create_study(_spec(name="wide-random", parameters=wide))  # random takes any width


def test_a_designer_past_its_time_limit_gives_way() -> None:
    from autorl.server.designers.base import Observation
    from autorl.server.designers.space import FloatParam, SearchSpace
    from autorl.server.store import Snapshot, StudyDefinition

    space = SearchSpace(tuple(FloatParam(f"p{i}", 0.0, 1.0) for i in range(4)))
    study = StudyDefinition(1, "gp_bandit", "maximize", 2, 100, 0, space, num_trials=10)
    done = [Observation({f"p{i}": k / 10 for i in range(4)}, float(k)) for k in range(10)]
    snap = Snapshot(study, done, [])
    # A limit no batch in the designer process can meet (starting it takes longer).
    suggester = Suggester(background=False, processes=1, timeout_s=0.001)
    try:
        out = suggester.suggest(snap, 3)
        assert len(out) == 3 and all(set(p) == set(space.names) for p in out)
        assert suggester.designer_errors == 1
        again = suggester.suggest(snap, 2)  # random at once, without waiting for the child
        assert len(again) == 2
    finally:
        suggester.close()
