"""The Suggester on a real store: batch sizing, one computation for many waiting leases, and
the same suggestions for the same history."""

from __future__ import annotations

import os
import signal
import threading
import time
from datetime import datetime, timezone
from pathlib import Path

import pytest
from sqlalchemy import text, update

from autorl.client import models as wire
from autorl.server import queries
from autorl.server.db import Database, ensure_schema, upgrade
from autorl.server.designers.space import FloatParam, SearchSpace
from autorl.server.models import Trial
from autorl.server.store import Store, StudyDefinition
from autorl.server.suggestions import AHEAD_MIN, Suggester, ahead_for


def definition(num_trials: int, parallel: int = 100) -> StudyDefinition:
    return StudyDefinition(
        id=1,
        algorithm="gp_bandit",
        goal="maximize",
        parallel_trials=parallel,
        max_trials=1000,
        seed=0,
        space=SearchSpace((FloatParam("x", 0.0, 1.0, "linear"),)),
        num_trials=num_trials,
        created_at=datetime(2026, 1, 1, tzinfo=timezone.utc),
    )


def test_batches_are_sized_to_outlast_their_computation() -> None:
    # The quasi-random start: one point per worker that will ask at once.
    assert ahead_for(definition(0)) == 100
    assert ahead_for(definition(95)) == AHEAD_MIN
    # After it: eight times what is asked for while a batch is made, within [8, parallel].
    assert ahead_for(definition(500), rate=25.0, compute_s=0.25) == 50
    assert ahead_for(definition(500), rate=25.0, compute_s=5.0) == 100
    assert ahead_for(definition(500), rate=0.1, compute_s=0.5) == AHEAD_MIN
    assert ahead_for(definition(500, parallel=1)) == AHEAD_MIN


def gp_study(store: Store, name: str = "gp") -> wire.Study:
    study = store.create_study(
        wire.StudySpec.model_validate(
            {
                "name": name,
                "algorithm": "gp_bandit",
                "parameters": [
                    {"name": "x", "type": "float", "min": 0.0, "max": 1.0},
                    {"name": "y", "type": "float", "min": 0.0, "max": 1.0},
                ],
                "max_trials": 200,
                "parallel_trials": 40,
                "seed": 3,
            }
        )
    )
    return study


def complete_some(store: Store, study_id: int, suggester: Suggester, n: int) -> None:
    for t in store.lease(study_id, worker_id="seed", count=n, source=suggester):
        x, y = float(t.parameters["x"]), float(t.parameters["y"])
        store.complete(t.id, worker_id="seed", metrics={"fitness": -((x - 0.3) ** 2) - y})


def test_many_waiting_leases_cause_few_computations(store: Store) -> None:
    """Thirty leases that find no ready GP suggestion at once wait for the background thread's
    batches instead of each computing one (which made a hundred workers queue behind a
    hundred GP fits)."""
    suggester = Suggester(background=True)
    try:
        study = gp_study(store)
        complete_some(store, study.id, suggester, 40)  # past the quasi-random start
        calls = suggester.calls
        got: list[wire.Trial] = []
        errors: list[BaseException] = []
        barrier = threading.Barrier(30)

        def lease(i: int) -> None:
            try:
                barrier.wait()
                got.extend(store.lease(study.id, worker_id=f"w{i}", count=1, source=suggester))
            except BaseException as exc:  # reported below
                errors.append(exc)

        threads = [threading.Thread(target=lease, args=(i,)) for i in range(30)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(timeout=60)
        assert not errors
        assert len(got) == 30
        assert len({t.id for t in got}) == 30
        # Thirty leases, a handful of batches (each as large as the demand asks for).
        assert suggester.calls - calls <= 6
    finally:
        suggester.close()


def test_a_batch_is_a_function_of_the_history(tmp_path_factory: pytest.TempPathFactory) -> None:
    """Two servers (here two suggesters on two databases) given the same history make the same
    suggestions, whatever their pace was."""
    answers = []
    for i in range(2):
        db = Database(f"sqlite:///{tmp_path_factory.mktemp(f'h{i}') / 'a.db'}")
        ensure_schema(db)
        store = Store(db)
        suggester = Suggester(background=False)
        study = gp_study(store)
        complete_some(store, study.id, suggester, 40)
        if i == 1:  # a different pace: many small leases first
            for _ in range(3):
                suggester.take(store, store.snapshot(study.id).definition, 1)
        trials = store.lease(study.id, worker_id="w", count=5, source=suggester)
        answers.append([t.parameters for t in trials])
        db.dispose()
    assert answers[0] == answers[1]


def test_nothing_kept_for_a_deleted_study_reaches_its_successor(tmp_path: Path) -> None:
    """A database whose ids are reused (SQLite before migration 0006, whose AUTOINCREMENT now
    prevents it): the new study with the deleted one's id gets suggestions of its own, whether
    or not the suggester was told of the delete (`forget`), and `forget` keeps nothing."""
    db = Database(f"sqlite:///{tmp_path / 'reused.db'}")
    upgrade(db)
    store, suggester = Store(db), Suggester(background=False)

    def reuse_ids() -> None:
        # Today's schema with ids as before 0006: without its AUTOINCREMENT counter, SQLite
        # gives a new row the largest id in the table plus one, i.e. the deleted study's.
        with db.engine.begin() as conn:
            conn.execute(text("DELETE FROM sqlite_sequence"))

    spec = wire.StudySpec.model_validate(
        {
            "name": "reused",
            "algorithm": "gp_bandit",
            "parameters": [{"name": "x", "type": "float", "min": 0.0, "max": 1.0}],
            "max_trials": 1,
        }
    )
    ids = []
    for told in (False, True):
        study = store.create_study(spec)
        (trial,) = store.lease(study.id, worker_id="w", count=1, source=suggester)
        store.complete(trial.id, worker_id="w", metrics={"fitness": 1.0})
        store.delete_study(study.id)
        reuse_ids()
        if told:
            suggester.forget(store, study.id)
            kept = [*suggester._batches, *suggester._paces, *suggester._computing]
            assert [k for k in kept if k[1] == study.id] == []
            assert [k for k in suggester._designers if k[0] == study.id] == []
        again = store.create_study(spec)
        assert store.lease(again.id, worker_id="w", count=1, source=suggester)
        store.delete_study(again.id, force=True)
        reuse_ids()
        ids += [study.id, again.id]
    assert len(set(ids)) == 1  # the same id every time: the case the caches must survive
    db.dispose()


def test_a_dead_designer_process_is_replaced(store: Store) -> None:
    """The GP runs in a child process; one killed (for memory, say) is replaced on the next
    batch, so the study keeps its GP instead of falling back to random points for good."""
    suggester = Suggester(background=False, processes=1)
    try:
        study = gp_study(store)
        complete_some(store, study.id, suggester, 40)  # past the start: the GP is the child's
        pool = suggester._pool
        assert pool is not None
        pid = pool._executor.submit(os.getpid).result()
        os.kill(pid, signal.SIGKILL)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and os.path.exists(f"/proc/{pid}"):
            time.sleep(0.05)  # a zombie until the pool reaps it: the kill is what matters
        got = store.lease(study.id, worker_id="after", count=5, source=suggester)
        assert len(got) == 5
        assert suggester.designer_errors == 0
        assert pool._executor.submit(os.getpid).result() != pid
    finally:
        suggester.close()


def test_the_history_catches_rows_its_watermark_missed(
    store: Store, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Snapshots read only trials finished since the last one; a row that appears with an older
    completion time (another server's late commit) is caught by the count check, which runs
    every HISTORY_CHECK_S, and the history stays in trial order."""
    study = store.create_study(
        wire.StudySpec.model_validate(
            {
                "name": "h",
                "algorithm": "random",
                "parameters": [{"name": "x", "type": "float", "min": 0.0, "max": 1.0}],
                "max_trials": 10,
                "parallel_trials": 3,
            }
        )
    )
    suggester = Suggester(background=False)
    a, b, c = store.lease(study.id, worker_id="w", count=3, source=suggester)
    for t in (a, c):
        store.complete(t.id, worker_id="w", metrics={"fitness": float(t.number)})
    assert [o.value for o in store.snapshot(study.id).completed] == [0.0, 2.0]
    with store.db.transaction(write=True) as s:  # b finished "long ago", behind the watermark
        s.execute(
            update(Trial)
            .where(Trial.id == b.id)
            .values(
                state="completed",
                value=1.0,
                metrics={"fitness": 1.0},
                completed_at=datetime(2000, 1, 1, tzinfo=timezone.utc),
            )
        )
    assert len(store.snapshot(study.id).completed) == 2  # not seen until the next check
    monkeypatch.setattr(queries, "HISTORY_CHECK_S", 0.0)
    assert [o.value for o in store.snapshot(study.id).completed] == [0.0, 1.0, 2.0]
