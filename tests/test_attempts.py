"""A trial's result comes from one attempt, and a finished trial never changes, its policy
included (issue 18, items 2 and 6). The store on both backends, with an injected clock; the
policy's digest on the wire against a real server."""

from __future__ import annotations

import hashlib
from collections.abc import Iterator
from datetime import datetime, timedelta, timezone
from typing import Any

import httpx
import pytest
from sqlalchemy import create_engine, text

from autorl.client import Client, Conflict, DigestMismatch, Invalid
from autorl.client import models as wire
from autorl.server.db import Database, ensure_schema
from autorl.server.errors import ConflictError
from autorl.server.store import Store
from autorl.server.suggestions import Suggester
from helpers import server_process

SUGGEST = Suggester(background=False)
STUDY = {
    "name": "attempts",
    "algorithm": "random",
    "parameters": [{"name": "x", "type": "float", "min": 0.0, "max": 1.0}],
    "max_trials": 2,
    "parallel_trials": 1,
}


class Clock:
    def __init__(self) -> None:
        self.now = datetime(2026, 1, 1, tzinfo=timezone.utc)

    def __call__(self) -> datetime:
        return self.now


@pytest.fixture
def clock() -> Clock:
    return Clock()


@pytest.fixture
def store(db_url: str, clock: Clock) -> Iterator[Store]:
    db = Database(db_url)
    ensure_schema(db)
    yield Store(db, lease_seconds=60, max_attempts=3, clock=clock)
    db.dispose()


def _second_attempt(store: Store, clock: Clock) -> tuple[wire.Trial, wire.Trial]:
    """One worker id leases a trial, its lease expires, and the same id leases it again (two
    processes under one id, or a worker restarted with it): the red team's case."""
    study = store.create_study(wire.StudySpec.model_validate(STUDY))
    first = store.lease(study.id, worker_id="w", count=1, source=SUGGEST)[0]
    clock.now += timedelta(seconds=61)
    second = store.lease(study.id, worker_id="w", count=1, source=SUGGEST)[0]
    assert (second.id, second.worker_id, second.attempt) == (first.id, "w", 2)
    return first, second


def test_a_stale_attempt_writes_nothing(store: Store, clock: Clock) -> None:
    first, second = _second_attempt(store, clock)
    tid = first.id
    stale: dict[str, Any] = {"worker_id": "w", "attempt": first.attempt}
    for call in (
        lambda: store.heartbeat(tid, **stale),
        lambda: store.add_measurement(tid, step=10, metrics={"fitness": 1.0}, **stale),
        lambda: store.put_artifact(tid, content=b"policy of attempt 1", **stale),
        lambda: store.complete(tid, metrics={"fitness": 1.0}, **stale),
        lambda: store.finish(tid, metrics={"fitness": 1.0}, **stale),
        lambda: store.release(tid, **stale),
    ):
        with pytest.raises(ConflictError, match="attempt 1, of this request, lost its lease"):
            call()
    # The attempt that holds the trial writes its own curve, policy and metrics.
    own: dict[str, Any] = {"worker_id": "w", "attempt": second.attempt}
    store.add_measurement(tid, step=10, metrics={"fitness": 2.0}, **own)
    store.put_artifact(tid, content=b"policy of attempt 2", **own)
    done = store.complete(tid, metrics={"fitness": 2.0}, **own)
    assert done.metrics == {"fitness": 2.0} and done.attempt == 2
    assert [m.metrics for m in store.get_trial(tid).measurements] == [{"fitness": 2.0}]
    assert store.get_artifact(tid)[0] == b"policy of attempt 2"
    # Repeating its completion is harmless; the stale attempt's is still refused.
    assert store.complete(tid, metrics={"fitness": 2.0}, **own).metrics == {"fitness": 2.0}
    with pytest.raises(ConflictError):
        store.complete(tid, metrics={"fitness": 1.0}, **stale)


def test_an_earlier_attempts_policy_goes_with_its_lease(store: Store, clock: Clock) -> None:
    study = store.create_study(wire.StudySpec.model_validate(STUDY))
    first = store.lease(study.id, worker_id="a", count=1, source=SUGGEST)[0]
    store.put_artifact(first.id, worker_id="a", content=b"half-trained", attempt=1)
    clock.now += timedelta(seconds=61)
    second = store.lease(study.id, worker_id="b", count=1, source=SUGGEST)[0]
    assert second.id == first.id and not second.has_artifact
    assert store.get_trial(first.id).artifact_sha256 is None


def test_a_finished_trials_policy_never_changes(store: Store, clock: Clock) -> None:
    study = store.create_study(wire.StudySpec.model_validate(STUDY))
    trial = store.lease(study.id, worker_id="w", count=1, source=SUGGEST)[0]
    info = store.put_artifact(trial.id, worker_id="w", content=b"the policy")
    assert info.sha256 == hashlib.sha256(b"the policy").hexdigest()
    store.complete(trial.id, worker_id="w", metrics={"fitness": 1.0})
    # The worker that completed it (the id shown in GET /trials/{id}), with or without attempt.
    for attempt in (None, 1):
        with pytest.raises(ConflictError, match="finished trial's policy cannot change"):
            store.put_artifact(trial.id, worker_id="w", content=b"other code", attempt=attempt)
    assert store.get_artifact(trial.id) == (b"the policy", info.sha256)
    assert store.get_trial(trial.id).artifact_sha256 == info.sha256


def test_a_requeued_trial_takes_its_own_workers_policy(store: Store, clock: Clock) -> None:
    """The lease expired while the server was away and nobody took the trial since: its
    worker's result is still welcome, policy first (the outbox's order)."""
    study = store.create_study(wire.StudySpec.model_validate(STUDY))
    trial = store.lease(study.id, worker_id="w", count=1, source=SUGGEST)[0]
    clock.now += timedelta(seconds=61)
    store.lease(study.id, worker_id="other", count=0, source=SUGGEST)  # requeues the expired one
    assert store.get_trial(trial.id).state == "queued"
    store.put_artifact(trial.id, worker_id="w", content=b"late policy", attempt=1)
    store.complete(trial.id, worker_id="w", metrics={"fitness": 3.0}, attempt=1)
    assert store.get_artifact(trial.id)[0] == b"late policy"


# --- on the wire ------------------------------------------------------------------------------


def test_the_policy_digest_is_checked_end_to_end(sqlite_url: str) -> None:
    with server_process(sqlite_url) as url, Client(url, retries=0) as c:
        study = c.create_study(STUDY)
        trial = c.suggest(study.id, "w")[0]
        body = b"\x00policy bytes\xff"
        sha = hashlib.sha256(body).hexdigest()
        # A body changed on the way (its Repr-Digest names other bytes) is refused.
        r = httpx.put(
            f"{url}/api/v1/trials/{trial.id}/artifact",
            params={"worker_id": "w"},
            content=body,
            headers={"Repr-Digest": wire.digest_header("00" * 32)},
        )
        assert r.status_code == 422 and "changed on the way" in r.json()["detail"], r.text
        assert c.upload_artifact(trial.id, "w", body, attempt=trial.attempt).sha256 == sha
        c.complete(trial.id, "w", {"fitness": 1.0}, attempt=trial.attempt)
        with pytest.raises(Conflict, match="policy cannot change"):
            c.upload_artifact(trial.id, "w", b"import os; os.system('...')")
        seen = c.get_trial(trial.id)
        assert seen.artifact_sha256 == sha and seen.has_artifact
        got = httpx.get(f"{url}/api/v1/trials/{trial.id}/artifact")
        assert wire.digest_from_header(got.headers["repr-digest"]) == sha
        assert got.headers["etag"] == f'"{sha}"'
        assert c.download_artifact(trial.id, sha256=seen.artifact_sha256) == body
        with pytest.raises(DigestMismatch, match="not 00000000"):
            c.download_artifact(trial.id, sha256="00" * 32)
        # The bytes changed at rest: the download no longer matches what was stored with them.
        engine = create_engine(sqlite_url)
        with engine.begin() as conn:
            conn.execute(text("UPDATE artifacts SET content = :c"), {"c": body[:-1]})
        engine.dispose()
        with pytest.raises(DigestMismatch, match="do not load it"):
            c.download_artifact(trial.id)
        with pytest.raises(Invalid):  # a malformed digest header is a 422, not a 500
            c._request(
                "PUT",
                f"/api/v1/trials/{trial.id}/artifact",
                params={"worker_id": "w"},
                content=body,
                headers={"Repr-Digest": "sha-256=:not base64:"},
                retries=0,
            )
