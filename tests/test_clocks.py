"""Leases judged by one clock (issue 18, item 9): the database's, carried forward on the
monotonic clock, so a step of a server's wall clock or two servers whose clocks disagree take
no healthy worker's trial; and a worker's heartbeat interval comes from the lease's length, not
from comparing its clock with the server's."""

from __future__ import annotations

from collections.abc import Iterator
from datetime import datetime, timedelta, timezone
from pathlib import Path

import pytest
from threadpoolctl import threadpool_limits

from autorl.client import models as wire
from autorl.server.db import Database, DatabaseClock, ensure_schema
from autorl.server.store import Store
from autorl.server.suggestions import Suggester
from autorl.worker.loop import _heartbeat_interval
from helpers import InProcess

SUGGEST = Suggester(background=False)
STUDY = wire.StudySpec.model_validate(
    {
        "name": "clocks",
        "algorithm": "random",
        "parameters": [{"name": "x", "type": "float", "min": 0.0, "max": 1.0}],
        "max_trials": 4,
        "parallel_trials": 1,
    }
)


class Wall:
    """A server's wall clock, which someone may step."""

    def __init__(self, offset_s: float = 0.0) -> None:
        self.offset = timedelta(seconds=offset_s)

    def __call__(self) -> datetime:
        return datetime.now(timezone.utc) + self.offset


class Monotonic:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


@pytest.fixture
def db(db_url: str) -> Iterator[Database]:
    database = Database(db_url)
    ensure_schema(database)
    yield database
    database.dispose()


def test_a_wall_clock_step_takes_no_healthy_lease(db: Database) -> None:
    wall, mono = Wall(), Monotonic()
    clock = DatabaseClock(db, wall=wall, monotonic=mono)
    clock.RESYNC_S = 1e9  # PostgreSQL's real clock would otherwise overtake the fake monotonic
    store = Store(db, lease_seconds=60, clock=clock)
    study = store.create_study(STUDY)
    (trial,) = store.lease(study.id, worker_id="w1", count=1, source=SUGGEST)
    for _ in range(5):  # a healthy worker beating every 3 s while the wall jumps an hour
        mono.now += 3
        wall.offset += timedelta(hours=1)
        assert store.lease(study.id, worker_id="w2", count=1, source=SUGGEST) == []
        store.heartbeat(trial.id, worker_id="w1")
    assert store.get_trial(trial.id).worker_id == "w1"
    # A lease that really runs out (61 s on the monotonic clock) still expires.
    mono.now += 61
    (again,) = store.lease(study.id, worker_id="w2", count=1, source=SUGGEST)
    assert again.id == trial.id and again.attempt == 2


def test_two_servers_ten_minutes_apart_agree(db: Database, db_url: str) -> None:
    if not db_url.startswith("postgresql"):
        pytest.skip("SQLite's clock is its machine's, the same for every process on the file")
    other = Database(db_url)
    try:
        a = Store(db, lease_seconds=60, clock=DatabaseClock(db, wall=Wall()))
        b = Store(other, lease_seconds=60, clock=DatabaseClock(other, wall=Wall(600)))
        assert abs((a.clock() - b.clock()).total_seconds()) < 5
        study = a.create_study(STUDY)
        (trial,) = a.lease(study.id, worker_id="w1", count=1, source=SUGGEST)
        # The server ten minutes ahead finds the lease still running, and extends it the same.
        assert b.lease(study.id, worker_id="w2", count=1, source=SUGGEST) == []
        b.heartbeat(trial.id, worker_id="w1")
        a.heartbeat(trial.id, worker_id="w1")
    finally:
        other.dispose()


def test_the_server_uses_the_database_clock_and_says_the_lease_length(tmp_path: Path) -> None:
    from autorl.server.app import create_app
    from autorl.server.config import Settings

    settings = Settings(
        database_url=f"sqlite:///{tmp_path / 'x.db'}", lease_seconds=10, suggestion_processes=0
    )
    with threadpool_limits(limits=None):  # create_app pins BLAS to one thread for good
        app = create_app(settings)
    http = InProcess(app)
    try:
        assert isinstance(app.state.store.clock, DatabaseClock)
        study = http.post("/studies", json=STUDY.model_dump(mode="json")).json()
        trial = http.post(f"/studies/{study['id']}/suggest", json={"worker_id": "w"}).json()
        assert trial["trials"][0]["lease_seconds"] == 10
        lease = http.post(f"/trials/{trial['trials'][0]['id']}/heartbeat", json={"worker_id": "w"})
        assert lease.json()["lease_seconds"] == 10
    finally:
        http.close()
        app.state.suggester.close()
        app.state.store.db.dispose()


def test_the_heartbeat_interval_needs_no_clock() -> None:
    # A 10 s lease seen by a worker whose clock is 60 s behind: its end looks 70 s away, and
    # comparing clocks gave 17.5 s between beats, past the lease's end.
    behind = datetime.now(timezone.utc) + timedelta(seconds=70)
    assert _heartbeat_interval(10.0, behind) == 2.5
    assert _heartbeat_interval(300.0, behind) == 30.0  # at most 30 s
    # A server from before lease_seconds: the clocks are all there is.
    assert _heartbeat_interval(None, None) == 10.0
