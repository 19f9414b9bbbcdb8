"""The store contract suite, run on every backend (a SQLite file and a real PostgreSQL)."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from datetime import datetime, timedelta, timezone
from typing import Any

import pytest
from sqlalchemy import text

from autorl.client import models as wire
from autorl.server.db import Database, ensure_schema
from autorl.server.errors import ConflictError, InvalidArgumentError, NotFoundError
from autorl.server.store import Snapshot, Store, StudyDefinition
from autorl.server.suggestions import Suggester


class Clock:
    def __init__(self) -> None:
        self.now = datetime(2026, 1, 1, tzinfo=timezone.utc)

    def __call__(self) -> datetime:
        return self.now

    def advance(self, seconds: float) -> None:
        self.now += timedelta(seconds=seconds)


@pytest.fixture
def clock() -> Clock:
    return Clock()


@pytest.fixture
def store(db_url: str, clock: Clock) -> Iterator[Store]:
    db = Database(db_url)
    ensure_schema(db)
    yield Store(db, lease_seconds=60, max_attempts=2, clock=clock)
    db.dispose()


SUGGEST = Suggester(background=False)


def spec(name: str = "s", **kw: object) -> wire.StudySpec:
    base: dict[str, object] = {
        "name": name,
        "algorithm": "random",
        "parameters": [
            {"name": "x", "type": "float", "min": 0.0, "max": 1.0},
            {"name": "n", "type": "int", "min": 1, "max": 8},
        ],
        "max_trials": 4,
        "parallel_trials": 2,
    }
    base.update(kw)
    return wire.StudySpec.model_validate(base)


def test_create_get_list(store: Store) -> None:
    a = store.create_study(spec("a"))
    b = store.create_study(spec("b", executor="autorl-worker"))
    assert store.get_study(a.id).name == "a"
    page = store.list_studies(offset=1, limit=1)
    assert page.total == 2 and [s.id for s in page.studies] == [b.id]
    assert store.get_study(b.id).executor == "autorl-worker"


def test_duplicate_name_conflicts_and_stores_nothing(store: Store) -> None:
    store.create_study(spec("a"))
    with pytest.raises(ConflictError, match="exists already"):
        store.create_study(spec("a"))
    assert store.list_studies().total == 1


def test_unknown_ids(store: Store) -> None:
    with pytest.raises(NotFoundError, match="study 99"):
        store.get_study(99)
    with pytest.raises(NotFoundError, match="trial 99"):
        store.heartbeat(99, worker_id="w")


def test_seed_trial_outside_space_is_refused(store: Store) -> None:
    s = store.create_study(spec())
    with pytest.raises(InvalidArgumentError, match="outside"):
        store.add_trial(s.id, parameters={"x": 2.0, "n": 1})
    with pytest.raises(InvalidArgumentError, match="unknown"):
        store.add_trial(s.id, parameters={"x": 0.5, "n": 1, "y": 1})
    assert store.list_trials(s.id).total == 0


def test_seed_trials_come_first_then_suggestions(store: Store) -> None:
    s = store.create_study(spec())
    seed = store.add_trial(s.id, parameters={"x": 0.25, "n": 3})
    got = store.lease(s.id, worker_id="w1", count=2, source=SUGGEST)
    assert [t.number for t in got] == [0, 1]
    assert got[0].id == seed.id and got[0].parameters == {"x": 0.25, "n": 3}
    assert all(t.state == "active" and t.worker_id == "w1" and t.attempt == 1 for t in got)
    assert not got[1].is_seed


def test_parallel_and_max_trials_limits(store: Store) -> None:
    s = store.create_study(spec(max_trials=3, parallel_trials=2))
    first = store.lease(s.id, worker_id="w1", count=5, source=SUGGEST)
    assert len(first) == 2
    assert store.lease(s.id, worker_id="w2", count=1, source=SUGGEST) == []  # two active already
    store.complete(first[0].id, worker_id="w1", metrics={"fitness": 1.0})
    assert len(store.lease(s.id, worker_id="w2", count=5, source=SUGGEST)) == 1
    store.complete(first[1].id, worker_id="w1", metrics={"fitness": 2.0})
    assert (
        store.lease(s.id, worker_id="w3", count=5, source=SUGGEST) == []
    )  # three handed out: max_trials
    assert store.list_trials(s.id).total == 3
    with pytest.raises(ConflictError, match="max_trials"):
        store.add_trial(s.id, parameters={"x": 0.1, "n": 1})


def test_heartbeat_extends_and_other_worker_conflicts(store: Store, clock: Clock) -> None:
    s = store.create_study(spec())
    (t,) = store.lease(s.id, worker_id="w1", count=1, source=SUGGEST)
    clock.advance(50)
    lease = store.heartbeat(t.id, worker_id="w1")
    assert lease.should_stop is False
    assert lease.lease_expires_at == clock.now + timedelta(seconds=60)
    with pytest.raises(ConflictError, match="leased to worker 'w1'"):
        store.heartbeat(t.id, worker_id="w2")


def test_expired_lease_goes_back_with_same_parameters(store: Store, clock: Clock) -> None:
    s = store.create_study(spec(parallel_trials=1))
    (t,) = store.lease(s.id, worker_id="w1", count=1, source=SUGGEST)
    store.add_measurement(t.id, worker_id="w1", step=100, metrics={"fitness": 0.5})
    clock.advance(61)
    (again,) = store.lease(s.id, worker_id="w2", count=1, source=SUGGEST)
    assert again.id == t.id and again.parameters == t.parameters
    assert again.attempt == 2 and again.worker_id == "w2"
    assert store.get_trial(t.id).measurements == []  # the new attempt starts its own curve
    # The old worker's late writes change nothing.
    for late in (
        lambda: store.heartbeat(t.id, worker_id="w1"),
        lambda: store.add_measurement(t.id, worker_id="w1", step=200, metrics={"fitness": 9.0}),
        lambda: store.complete(t.id, worker_id="w1", metrics={"fitness": 9.0}),
    ):
        with pytest.raises(ConflictError):
            late()
    after = store.get_trial(t.id)
    assert after.state == "active" and after.worker_id == "w2" and after.measurements == []
    store.complete(t.id, worker_id="w2", metrics={"fitness": 3.0})
    assert store.get_trial(t.id).value == 3.0


def test_expired_but_not_retaken_still_completes(store: Store, clock: Clock) -> None:
    s = store.create_study(spec())
    (t,) = store.lease(s.id, worker_id="w1", count=1, source=SUGGEST)
    clock.advance(1000)
    assert store.heartbeat(t.id, worker_id="w1").should_stop is False  # nobody took it over
    clock.advance(1000)
    store.lease(s.id, worker_id="w9", count=1, source=SUGGEST)  # requeues t, leases it to w9
    with pytest.raises(ConflictError):
        store.complete(t.id, worker_id="w1", metrics={"fitness": 1.0})


def test_released_trial_refuses_an_older_holder(store: Store, clock: Clock) -> None:
    s = store.create_study(spec(parallel_trials=1, max_trials=1))
    (t,) = store.lease(s.id, worker_id="w1", count=1, source=SUGGEST)
    clock.advance(61)
    assert store.lease(s.id, worker_id="w2", count=1, source=SUGGEST)[0].id == t.id
    store.release(t.id, worker_id="w2")  # back in the queue, held by nobody
    with pytest.raises(ConflictError):
        store.complete(t.id, worker_id="w1", metrics={"fitness": 1.0})


def test_attempts_exhausted_fails_with_reason(store: Store, clock: Clock) -> None:
    s = store.create_study(spec(parallel_trials=1, max_trials=1))
    (t,) = store.lease(s.id, worker_id="w1", count=1, source=SUGGEST)
    clock.advance(61)
    store.lease(s.id, worker_id="w2", count=1, source=SUGGEST)
    clock.advance(61)
    assert store.lease(s.id, worker_id="w3", count=1, source=SUGGEST) == []
    failed = store.get_trial(t.id)
    assert failed.state == "failed" and "expired 2 times" in (failed.failure_reason or "")
    assert store.get_study(s.id).state == "completed"


def test_releases_are_not_failed_attempts(store: Store, clock: Clock) -> None:
    """max_attempts=2 counts expiries only: a worker giving its trial back on SIGTERM (twice
    here) costs the trial nothing, and the failure reason counts the expiries."""
    s = store.create_study(spec(parallel_trials=1, max_trials=1))
    (t,) = store.lease(s.id, worker_id="w1", count=1, source=SUGGEST)
    store.release(t.id, worker_id="w1")
    (t,) = store.lease(s.id, worker_id="w2", count=1, source=SUGGEST)
    store.release(t.id, worker_id="w2")
    (t,) = store.lease(s.id, worker_id="w3", count=1, source=SUGGEST)
    clock.advance(61)
    (again,) = store.lease(
        s.id, worker_id="w4", count=1, source=SUGGEST
    )  # one expiry: still in the running
    assert again.id == t.id and again.attempt == 4
    clock.advance(61)
    assert store.lease(s.id, worker_id="w5", count=1, source=SUGGEST) == []
    failed = store.get_trial(t.id)
    assert failed.state == "failed"
    assert failed.failure_reason == "lease expired 2 times (last worker 'w4')"


def test_lease_clock_starts_after_the_suggestion(store: Store, clock: Clock) -> None:
    """A suggestion that takes longer than the lease must not hand out an expired lease."""

    class Slow(Suggester):
        def suggest(self, snap: Snapshot, count: int) -> list[dict]:
            clock.advance(120)  # twice the lease
            return super().suggest(snap, count)

    s = store.create_study(spec(parallel_trials=1, max_trials=1))
    (t,) = store.lease(s.id, worker_id="w1", count=1, source=Slow(background=False))
    assert t.lease_expires_at == clock.now + timedelta(seconds=60)
    assert store.heartbeat(t.id, worker_id="w1").should_stop is False


def test_complete_is_idempotent_and_validated(store: Store) -> None:
    s = store.create_study(spec())
    a, b = store.lease(s.id, worker_id="w1", count=2, source=SUGGEST)
    with pytest.raises(InvalidArgumentError, match="objective 'fitness'"):
        store.complete(a.id, worker_id="w1", metrics={"reward": 1.0})
    assert store.get_trial(a.id).state == "active"
    done = store.complete(a.id, worker_id="w1", metrics={"fitness": 1.5, "standard_return": 10.0})
    again = store.complete(a.id, worker_id="w1", metrics={"fitness": 1.5, "standard_return": 10.0})
    assert done.state == again.state == "completed" and again.value == 1.5
    with pytest.raises(ConflictError, match="completed already"):
        store.complete(a.id, worker_id="w1", metrics={"fitness": 2.0})
    inf = store.complete(b.id, worker_id="w1", infeasible_reason="NaN in actor loss")
    assert inf.state == "infeasible" and inf.infeasible_reason == "NaN in actor loss"
    best = store.get_study(s.id).best_trial
    assert best is not None and best.id == a.id


def test_measurements_upsert_by_step(store: Store) -> None:
    s = store.create_study(spec())
    (t,) = store.lease(s.id, worker_id="w1", count=1, source=SUGGEST)
    store.add_measurement(t.id, worker_id="w1", step=10, metrics={"fitness": 1.0})
    store.add_measurement(t.id, worker_id="w1", step=20, metrics={"fitness": 2.0})
    store.add_measurement(t.id, worker_id="w1", step=10, metrics={"fitness": 1.5})  # a retried post
    got = store.get_trial(t.id).measurements
    assert [(m.step, m.metrics["fitness"]) for m in got] == [(10, 1.5), (20, 2.0)]


def test_stop_study(store: Store) -> None:
    s = store.create_study(spec(max_trials=4, parallel_trials=1))
    store.add_trial(s.id, parameters={"x": 0.1, "n": 1})
    store.add_trial(s.id, parameters={"x": 0.2, "n": 1})
    (t,) = store.lease(s.id, worker_id="w1", count=1, source=SUGGEST)
    stopped = store.stop_study(s.id)
    assert stopped.state == "stopped" and stopped.counts == {"active": 1, "stopped": 1}
    assert store.heartbeat(t.id, worker_id="w1").should_stop is True
    assert store.lease(s.id, worker_id="w2", count=1, source=SUGGEST) == []
    with pytest.raises(ConflictError, match="stopped"):
        store.add_trial(s.id, parameters={"x": 0.3, "n": 1})
    store.complete(t.id, worker_id="w1", metrics={"fitness": 1.0})  # its result is still kept
    assert store.get_trial(t.id).state == "completed"


def test_a_dead_workers_trial_in_a_stopped_study_stops(store: Store, clock: Clock) -> None:
    s = store.create_study(spec(executor="autorl-worker"))
    (t,) = store.lease(s.id, worker_id="dead", count=1, source=SUGGEST)
    store.stop_study(s.id)
    assert store.lease_any(worker_id="idle", executors=["autorl-worker"], source=SUGGEST) is None
    assert store.get_trial(t.id).state == "active"  # its lease has not expired yet
    clock.advance(61)
    assert store.lease_any(worker_id="idle", executors=["autorl-worker"], source=SUGGEST) is None
    assert store.get_trial(t.id).state == "stopped"
    assert store.get_study(s.id).counts == {"stopped": 1}


def test_study_completes_when_all_trials_finish(store: Store) -> None:
    s = store.create_study(spec(max_trials=2))
    a, b = store.lease(s.id, worker_id="w1", count=2, source=SUGGEST)
    store.complete(a.id, worker_id="w1", metrics={"fitness": 1.0})
    assert store.get_study(s.id).state == "running"
    store.complete(b.id, worker_id="w1", infeasible_reason="diverged")
    assert store.get_study(s.id).state == "completed"
    assert store.lease_any(worker_id="w2", executors=None, source=SUGGEST) is None


def test_release_hands_the_trial_to_another_worker(store: Store) -> None:
    s = store.create_study(spec(parallel_trials=1))
    (t,) = store.lease(s.id, worker_id="w1", count=1, source=SUGGEST)
    assert store.release(t.id, worker_id="w1").state == "queued"
    (again,) = store.lease(s.id, worker_id="w2", count=1, source=SUGGEST)
    assert again.id == t.id and again.attempt == 2


def test_artifacts(store: Store) -> None:
    s = store.create_study(spec())
    (t,) = store.lease(s.id, worker_id="w1", count=1, source=SUGGEST)
    with pytest.raises(ConflictError):
        store.put_artifact(t.id, worker_id="w2", content=b"nope")
    with pytest.raises(NotFoundError, match="no artifact"):
        store.get_artifact(t.id)
    info = store.put_artifact(t.id, worker_id="w1", content=b"policy-bytes")
    assert info.size == 12
    store.complete(t.id, worker_id="w1", metrics={"fitness": 1.0})
    with pytest.raises(ConflictError, match="cannot change"):  # not even its own worker
        store.put_artifact(t.id, worker_id="w1", content=b"policy-bytes-2")
    content, sha = store.get_artifact(t.id)
    assert content == b"policy-bytes" and len(sha) == 64
    assert store.get_trial(t.id).has_artifact


def test_lease_any_filters_by_executor_and_spreads(store: Store) -> None:
    client_driven = store.create_study(spec("client"))
    a = store.create_study(spec("a", executor="autorl-worker"))
    b = store.create_study(spec("b", executor="autorl-worker"))
    got = [
        store.lease_any(worker_id=f"w{i}", executors=["autorl-worker"], source=SUGGEST)
        for i in range(4)
    ]
    assert all(w is not None for w in got)
    studies = sorted(w.study.id for w in got if w is not None)
    assert studies == [a.id, a.id, b.id, b.id]  # the least busy study first
    assert (
        store.lease_any(worker_id="w9", executors=["autorl-worker"], source=SUGGEST) is None
    )  # both full
    assert store.get_study(client_driven.id).counts == {}
    work = store.lease_any(worker_id="w9", executors=None, source=SUGGEST)
    assert work is not None and work.study.id == client_driven.id


def test_lease_any_sees_studies_another_server_changed(store: Store) -> None:
    """The running-study list a store keeps for a second (RUNNING_TTL_S) never hides work: a
    study another server created is found before "no work" is answered, and one it deleted is
    skipped."""
    other = Store(store.db, lease_seconds=60)  # another server process on the same database
    first = store.create_study(spec("first", executor="autorl-worker", max_trials=1))
    held = store.lease_any(worker_id="w1", executors=["autorl-worker"], source=SUGGEST)
    assert held is not None and held.study.id == first.id  # the list is cached now
    second = other.create_study(spec("second", executor="autorl-worker"))
    work = store.lease_any(worker_id="w2", executors=["autorl-worker"], source=SUGGEST)
    assert work is not None and work.study.id == second.id
    other.delete_study(second.id, force=True)
    store.finish(held.trial.id, worker_id="w1", metrics={"fitness": 1.0})  # `first` is done
    assert store.lease_any(worker_id="w3", executors=["autorl-worker"], source=SUGGEST) is None


class GatedSource:
    """SUGGEST, except that its first `take` (made inside the first lease's transaction, with
    the study locked) waits for `release`; it records the count of each take."""

    def __init__(self) -> None:
        self.counts: list[int] = []
        self.inside = threading.Event()
        self.release = threading.Event()

    def take(self, store: Store, study: StudyDefinition, count: int) -> list[dict[str, Any]]:
        self.counts.append(count)
        if len(self.counts) == 1:
            self.inside.set()
            assert self.release.wait(30)
        return SUGGEST.take(store, study, count)

    def fill(self, store: Store, study_id: int) -> None:
        SUGGEST.fill(store, study_id)


def test_leases_waiting_for_a_study_are_made_together(store: Store) -> None:
    """Requests of one process that wait for a study's lock are leased in one transaction
    when it is free (server/combiner.py): each gets its own trial, numbered in turn, and its
    worker row says which."""
    s = store.create_study(spec(executor="autorl-worker", max_trials=20, parallel_trials=8))
    SUGGEST.fill(store, s.id)  # a batch of 8 ready: no lease below waits for suggestions
    source = GatedSource()

    def lease(worker: str) -> wire.Work | None:
        return store.lease_any(worker_id=worker, executors=["autorl-worker"], source=source)

    with ThreadPoolExecutor(6) as pool:
        first = pool.submit(lease, "w0")
        assert source.inside.wait(30)
        rest = [pool.submit(lease, f"w{i}") for i in range(1, 6)]
        deadline = time.monotonic() + 30
        while store._leases.pending((s.id, id(source))) < 5:
            assert time.monotonic() < deadline, "the other leases never queued"
            time.sleep(0.005)
        source.release.set()
        got = [f.result(30) for f in [first, *rest]]
    assert source.counts == [1, 5]  # one transaction for the five that waited
    trials = {f"w{i}": w.trial for i, w in enumerate(got) if w is not None}
    assert len(trials) == 6 and sorted(t.number for t in trials.values()) == list(range(6))
    assert all(t.worker_id == w and t.state == "active" for w, t in trials.items())
    runs = {w.id: w.trial_id for w in store.workers_summary(seen_seconds=60).workers}
    assert runs == {w: t.id for w, t in trials.items()}
    assert store.get_study(s.id).counts == {"active": 6}


def test_finish_completes_as_complete_does(store: Store) -> None:
    s = store.create_study(spec())
    a, b = store.lease(s.id, worker_id="w1", count=2, source=SUGGEST)
    with pytest.raises(InvalidArgumentError, match="objective 'fitness'"):
        store.finish(a.id, worker_id="w1", metrics={"reward": 1.0})
    with pytest.raises(ConflictError, match="not to 'w2'"):
        store.finish(a.id, worker_id="w2", metrics={"fitness": 1.0})
    assert store.finish(a.id, worker_id="w1", metrics={"fitness": 1.5}) == s.id
    assert store.finish(a.id, worker_id="w1", metrics={"fitness": 1.5}) == s.id  # a repeat
    with pytest.raises(ConflictError, match="completed already"):
        store.finish(a.id, worker_id="w1", metrics={"fitness": 2.0})
    assert store.get_trial(a.id).value == 1.5 and store.get_trial(b.id).state == "active"


def test_status_summary(store: Store) -> None:
    s = store.create_study(spec())
    (t,) = store.lease(s.id, worker_id="w1", count=1, source=SUGGEST)
    store.complete(t.id, worker_id="w1", metrics={"fitness": 4.0})
    st = store.status(worker_seen_seconds=60)
    assert st.completed_last_hour == 1
    assert [(x.id, x.best_value, x.counts) for x in st.studies] == [(s.id, 4.0, {"completed": 1})]
    assert [w.id for w in st.workers] == ["w1"]


def test_an_unreadable_stored_study_does_not_stop_the_others(store: Store) -> None:
    """A row today's rules refuse (written by an older server, or by hand) is served as it is
    and skipped by the lease path, with a 422 for a client that asks for it by id."""
    bad = store.create_study(spec("bad", executor="autorl-worker"))
    good = store.create_study(spec("good", executor="autorl-worker"))
    # What an older server stored for `"values": [1, NaN]`: read back, the value is not finite.
    bad_space = '[{"name": "x", "type": "categorical", "values": [1, 1e400]}]'
    with store.db.transaction(write=True) as s:
        s.execute(
            text("UPDATE studies SET parameters = :p WHERE id = :i"), {"p": bad_space, "i": bad.id}
        )
    assert store.get_study(bad.id).name == "bad"
    with pytest.raises(InvalidArgumentError, match="stored search space is unreadable"):
        store.lease(bad.id, worker_id="w1", count=1, source=SUGGEST)
    work = store.lease_any(worker_id="w1", executors=["autorl-worker"], source=SUGGEST)
    assert work is not None and work.study.id == good.id


def test_list_studies_best_trials_follow_each_goal(store: Store) -> None:
    """The page's best trials come from one grouped query: each study's own goal decides."""
    up = store.create_study(spec("up", max_trials=3, parallel_trials=3))
    down = store.create_study(spec("down", goal="minimize", max_trials=3, parallel_trials=3))
    for study, values in ((up, [1.0, 3.0, 2.0]), (down, [5.0, 4.0, 6.0])):
        for t, v in zip(
            store.lease(study.id, worker_id="w", count=3, source=SUGGEST), values, strict=True
        ):
            store.complete(t.id, worker_id="w", metrics={"fitness": v})
    page = store.list_studies(state="completed")
    best = {st.name: st.best_trial.value for st in page.studies if st.best_trial}
    assert best == {"up": 3.0, "down": 4.0} and page.total == 2
    assert store.list_studies(state="running").total == 0
    assert [st.counts for st in page.studies] == [{"completed": 3}, {"completed": 3}]
