"""The store's checkpoints (server/checkpoints.py, Store.put/get/delete_checkpoint), on every
backend; and the HTTP answers for what it refuses, from a real server process.

The checkpoints here are real containers of the checkpoint format (worker/artifact.py's `pack`
with the meta.json and the policy tensors the server reads), not trained ones: the server reads
nothing else of them. tests/test_resume.py uploads trained ones through real workers."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import httpx
import pytest
import torch
from test_store import SUGGEST, Clock, spec

from autorl.client import Client, Invalid, PayloadTooLarge
from autorl.server.checkpoints import read_header
from autorl.server.db import Database, ensure_schema
from autorl.server.errors import ConflictError, InvalidArgumentError, NotFoundError
from autorl.server.store import Store
from autorl.worker.artifact import CHECKPOINT_FORMAT, pack
from helpers import server_process


@pytest.fixture
def store(db_url: str) -> Iterator[Store]:
    db = Database(db_url)
    ensure_schema(db)
    yield Store(db, lease_seconds=60, max_attempts=3, clock=Clock())
    db.dispose()


def checkpoint(study_id: int, trial_id: int, step: int, width: int = 4) -> bytes:
    meta = {"format": CHECKPOINT_FORMAT, "study_id": study_id, "trial_id": trial_id, "step": step}
    tensors = {"policy/pi.weight": torch.zeros(width, 3), "policy/pi.bias": torch.zeros(width)}
    return pack({"meta.json": meta}, {"state.safetensors": tensors})


def put(store: Store, trial: Any, worker: str, step: int, blob: bytes | None = None) -> Any:
    blob = checkpoint(trial.study_id, trial.id, step) if blob is None else blob
    return store.put_checkpoint(
        trial.id, worker_id=worker, step=step, content=blob, header=read_header(blob)
    )


def test_a_checkpoint_is_kept_per_trial_and_the_latest_replaces_the_one_before(
    store: Store,
) -> None:
    study = store.create_study(spec())
    (trial,) = store.lease(study.id, worker_id="w", count=1, source=SUGGEST)
    with pytest.raises(NotFoundError, match="no checkpoint"):
        store.get_checkpoint(trial.id)
    put(store, trial, "w", 100)
    info = put(store, trial, "w", 200)
    content, got = store.get_checkpoint(trial.id)
    assert got == info and got.step == 200 and got.attempt == 1 and got.size == len(content)
    assert store.get_trial(trial.id).checkpoint == info
    assert store.list_trials(study.id).trials[0].checkpoint == info
    with pytest.raises(ConflictError, match="later checkpoint"):
        put(store, trial, "w", 150)  # an out-of-order upload of the same attempt
    with pytest.raises(ConflictError, match="not to 'other'"):
        put(store, trial, "other", 300)
    store.complete(trial.id, worker_id="w", metrics={"fitness": 1.0})
    # Completed: nothing resumes from it (the result is the policy artifact).
    with pytest.raises(NotFoundError):
        store.get_checkpoint(trial.id)
    assert store.get_trial(trial.id).checkpoint is None


def test_checkpoints_of_another_trial_study_step_or_network_are_refused(store: Store) -> None:
    study = store.create_study(spec("a"))
    other = store.create_study(spec("b"))
    (trial,) = store.lease(study.id, worker_id="w", count=1, source=SUGGEST)
    (theirs,) = store.lease(other.id, worker_id="w2", count=1, source=SUGGEST)
    with pytest.raises(InvalidArgumentError, match=f"of trial {theirs.id} of study {other.id}"):
        put(store, trial, "w", 10, checkpoint(other.id, theirs.id, 10))
    with pytest.raises(InvalidArgumentError, match="the request says step 20"):
        put(store, trial, "w", 20, checkpoint(study.id, trial.id, 10))
    put(store, trial, "w", 10)
    with pytest.raises(InvalidArgumentError, match="incompatible architecture"):
        put(store, trial, "w", 20, checkpoint(study.id, trial.id, 20, width=8))
    assert store.get_checkpoint(trial.id)[1].step == 10  # nothing changed
    store.delete_checkpoint(trial.id, worker_id="w")  # the trial started over
    assert put(store, trial, "w", 20, checkpoint(study.id, trial.id, 20, width=8)).step == 20
    with pytest.raises(InvalidArgumentError, match="not a checkpoint this server keeps"):
        read_header(b"not a zip")
    with pytest.raises(InvalidArgumentError, match="unknown checkpoint format"):
        read_header(pack({"meta.json": {"format": "autorl-policy/2", "step": 1}}, {}))


def test_a_trial_leased_again_keeps_its_curve_up_to_its_checkpoint(store: Store) -> None:
    clock = store.clock
    assert isinstance(clock, Clock)
    study = store.create_study(spec(parallel_trials=1, max_trials=2))
    (trial,) = store.lease(study.id, worker_id="w1", count=1, source=SUGGEST)
    for step in (100, 200, 300):
        store.add_measurement(trial.id, worker_id="w1", step=step, metrics={"fitness": step})
    put(store, trial, "w1", 200)
    clock.advance(120)  # w1 died: its lease expires
    (again,) = store.lease(study.id, worker_id="w2", count=1, source=SUGGEST)
    assert again.id == trial.id and again.attempt == 2
    assert again.checkpoint is not None and again.checkpoint.step == 200
    assert [m.step for m in store.get_trial(trial.id).measurements] == [100, 200]
    # The new attempt's checkpoints replace the old attempt's, from any step on.
    assert put(store, again, "w2", 200).attempt == 2
    clock.advance(120)
    (third,) = store.lease(study.id, worker_id="w3", count=1, source=SUGGEST)
    assert third.attempt == 3 and [m.step for m in store.get_trial(trial.id).measurements] == [
        100,
        200,
    ]


def test_the_api_refuses_bad_checkpoints_with_a_4xx(sqlite_url: str) -> None:
    limit = {"AUTORL_MAX_CHECKPOINT_BYTES": "4000"}
    with server_process(sqlite_url, env=limit) as url, Client(url) as c:
        study = c.create_study(spec().model_dump())
        (trial,) = c.suggest(study.id, "w")
        with pytest.raises(Invalid, match="not a checkpoint this server keeps") as bad:
            c.upload_checkpoint(trial.id, "w", 5, b"not a checkpoint")
        assert bad.value.status_code == 422
        with pytest.raises(PayloadTooLarge):
            c.upload_checkpoint(trial.id, "w", 5, b"x" * 5000)
        blob = checkpoint(study.id, trial.id, 5)
        assert c.upload_checkpoint(trial.id, "w", 5, blob).step == 5
        assert c.download_checkpoint(trial.id) == blob
        resp = httpx.get(f"{url}/api/v1/trials/{trial.id}/checkpoint")
        assert resp.headers["X-Autorl-Step"] == "5"
        assert c.get_trial(trial.id).checkpoint is not None
        c.delete_checkpoint(trial.id, "w")
        assert c.get_trial(trial.id).checkpoint is None
