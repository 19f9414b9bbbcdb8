"""Studies that move: `autorl study export` and `autorl study import` between real servers on a
SQLite file and on PostgreSQL, both ways; every kind of bad file refused with nothing stored."""

from __future__ import annotations

import base64
import contextlib
import hashlib
import io
import json
import socket
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from datetime import datetime, timedelta, timezone
from pathlib import Path
from typing import Any

import httpx
import pytest
from sqlalchemy import text

from autorl.cli.main import main
from autorl.client import Client, Conflict, Invalid, Unauthorized
from autorl.client import models as wire
from autorl.client import study_file as sf
from autorl.server.db import Database, ensure_schema
from autorl.server.models import Artifact, Measurement, Study, Trial
from autorl.server.store import Store
from autorl.server.suggestions import Suggester
from autorl.server.transfer import CURVE_PAGE, TRIAL_PAGE
from helpers import PostgresCluster, server_process

TOKEN = "study-files-token-0123456789"
# The PostgreSQL server's limits are small, to be met by small files.
PG_LIMITS = {"AUTORL_MAX_IMPORT_BYTES": str(2 << 20), "AUTORL_MAX_ARTIFACT_BYTES": str(4096)}
SUGGEST = Suggester(background=False)
F1, F2 = "f1" * 16, "f2" * 16  # two trainings' fingerprints


@dataclass(frozen=True)
class Side:
    """A real server and the database behind it."""

    db_url: str
    url: str

    def client(self) -> Client:
        return Client(self.url, token=TOKEN, retries=0)

    def rows(self) -> dict[str, int]:
        db = Database(self.db_url)
        try:
            with db.engine.connect() as conn:
                tables = ("studies", "trials", "measurements", "artifacts")
                return {
                    t: conn.execute(text(f"SELECT count(*) FROM {t}")).scalar_one() for t in tables
                }
        finally:
            db.dispose()


class Clock:
    def __init__(self) -> None:
        self.now = datetime(2026, 3, 1, 12, 0, 0, 123456, tzinfo=timezone.utc)

    def __call__(self) -> datetime:
        self.now += timedelta(microseconds=1001)  # every timestamp its own
        return self.now

    def advance(self, seconds: float) -> None:
        self.now += timedelta(seconds=seconds)


@pytest.fixture(scope="module")
def sqlite_side(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Side]:
    db_url = f"sqlite:///{tmp_path_factory.mktemp('files') / 'source.db'}"
    db = Database(db_url)
    ensure_schema(db)
    populate(Store(db, lease_seconds=60, max_attempts=2, clock=Clock()))
    db.dispose()
    with server_process(db_url, token=TOKEN) as url:
        yield Side(db_url, url)


@pytest.fixture(scope="module")
def pg_side(postgres: PostgresCluster) -> Iterator[Side]:
    db_url = postgres.new_database()
    with server_process(db_url, token=TOKEN, env=PG_LIMITS) as url:
        yield Side(db_url, url)


def populate(store: Store) -> None:
    """Studies whose trials are in every state a trial can be in, made through the store's own
    transitions (an injected clock moves leases past their end)."""
    clock = store.clock
    assert isinstance(clock, Clock)
    moving = store.create_study(
        wire.StudySpec.model_validate(
            {
                "name": "moving",
                "goal": "minimize",
                "metric": "loss",
                "algorithm": "random",
                "parameters": [
                    {"name": "lr", "type": "float", "min": 1e-5, "max": 0.1, "scale": "log"},
                    {"name": "layers", "type": "int", "min": 1, "max": 4},
                    {"name": "act", "type": "categorical", "values": ["tanh", "relu", True, 3]},
                ],
                "max_trials": 9,
                "parallel_trials": 4,
                "seed": 7,
                "config": {"task": "Hopper-v5", "nested": {"weights": [0.1, 1e-300, -2.5]}},
                "executor": "autorl-worker",
                "requires": ["package:gymnasium", "gpu"],
                "early_stopping": {"rule": "median", "grace_steps": 100, "min_trials": 2},
            }
        )
    )
    store.add_trial(moving.id, parameters={"lr": 0.001, "layers": 2, "act": True})
    seed, infeasible, expiring, released = store.lease(
        moving.id, worker_id="w-1", count=4, source=SUGGEST
    )
    for step, loss in ((100, 0.9), (200, 0.30000000000000004)):
        store.add_measurement(seed.id, worker_id="w-1", step=step, metrics={"loss": loss})
    store.put_artifact(seed.id, worker_id="w-1", content=bytes(range(256)) * 3)
    store.complete(seed.id, worker_id="w-1", metrics={"loss": 0.1 + 0.2, "train_steps": 200.0})
    store.complete(infeasible.id, worker_id="w-1", infeasible_reason="diverged: NaN in the loss")
    # Both remaining leases pass: each back to the queue once; the second time one fails.
    clock.advance(61)
    (again,) = store.lease(moving.id, worker_id="w-2", count=1, source=SUGGEST)
    store.add_measurement(again.id, worker_id="w-2", step=50, metrics={"loss": 2.0, "x": -1.0})
    clock.advance(61)
    (other,) = store.lease(moving.id, worker_id="w-3", count=1, source=SUGGEST)
    store.release(other.id, worker_id="w-3")  # queued again, its holder gone
    assert {again.id, other.id} == {expiring.id, released.id}

    done = store.create_study(wire.StudySpec(name="done", algorithm="random", max_trials=2))
    for t in store.lease(done.id, worker_id="w-1", count=2, source=SUGGEST):
        store.complete(t.id, worker_id="w-1", metrics={"fitness": float(t.number)})
    assert store.get_study(done.id).state == "completed"

    # Reuse (server/reuse.py): a copy of a finished training, a trial waiting for one in
    # progress, and a copy of another study's training.
    twins = store.create_study(wire.StudySpec(name="twins", algorithm="random", max_trials=4))
    first, copy, trainer = store.lease(twins.id, worker_id="w-1", count=3, source=SUGGEST)
    assert store.claim(first.id, worker_id="w-1", fingerprint=F1).action == "train"
    store.complete(first.id, worker_id="w-1", metrics={"fitness": 3.5}, fingerprint=F1)
    assert store.claim(copy.id, worker_id="w-1", fingerprint=F1).action == "reused"
    assert store.claim(trainer.id, worker_id="w-1", fingerprint=F2).action == "train"
    (waiter,) = store.lease(twins.id, worker_id="w-2", count=1, source=SUGGEST)
    assert store.claim(waiter.id, worker_id="w-2", fingerprint=F2).action == "deferred"
    store.release(trainer.id, worker_id="w-1")  # its twin waits on, for whoever trains it
    reuser = store.create_study(wire.StudySpec(name="reuser", algorithm="random", max_trials=1))
    (elsewhere,) = store.lease(reuser.id, worker_id="w-3", count=1, source=SUGGEST)
    assert store.claim(elsewhere.id, worker_id="w-3", fingerprint=F1).action == "reused"

    held = store.create_study(wire.StudySpec(name="held", algorithm="random", max_trials=3))
    first, _ = store.lease(held.id, worker_id="w-9", count=2, source=SUGGEST)
    store.complete(first.id, worker_id="w-9", metrics={"fitness": 1.0})


def cli(*args: str) -> tuple[int, str, str]:
    """`autorl ARGS` in this process (the command's own code, without an interpreter's start
    per call), with the servers' token: exit code, stdout, stderr."""
    out = io.TextIOWrapper(io.BytesIO(), encoding="utf-8")  # has the .buffer an export writes
    err = io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main([*args, "--token", TOKEN])
    out.flush()
    return code, out.buffer.getvalue().decode(), err.getvalue()


def export(side: Side, study: str, path: Path, *flags: str) -> list[dict[str, Any]]:
    code, out, err = cli("study", "export", study, "--server", side.url, "-o", str(path), *flags)
    assert code == 0 and f"-> {path}" in out, err
    return read_lines(path)


def import_(side: Side, path: Path, *flags: str) -> int:
    code, out, err = cli("study", "import", str(path), "--server", side.url, *flags)
    assert code == 0, err
    return int(out)


def without_header(lines: list[dict[str, Any]], **changes: Any) -> list[dict[str, Any]]:
    """The file's lines less its header (when and by which version it was exported), with
    `changes` made to its study line."""
    assert lines[0]["format"] == "autorl-study" and lines[0]["version"] == 1
    return [{**lines[1], **changes}, *lines[2:]]


def seen(c: Client, study_id: int) -> dict[str, Any]:
    """Everything a user sees of a study through the API, ids aside: the study, each trial with
    its whole curve, each policy's bytes."""
    study = c.get_study(study_id).model_dump(exclude={"id"})
    if study["best_trial"] is not None:
        study["best_trial"] = {k: v for k, v in study["best_trial"].items() if "id" not in k}
    trials = []
    for t in c.all_trials(study_id):
        full = c.get_trial(t.id).model_dump(exclude={"id", "study_id", "measurements"})
        full["curve"] = [p.model_dump() for p in c.trial_curve(t.id)]
        full["policy"] = c.download_artifact(t.id) if t.has_artifact else None
        trials.append(full)
    return {"study": study, "trials": trials}


def test_round_trip_sqlite_to_postgresql_and_back_is_exact(
    sqlite_side: Side, pg_side: Side, tmp_path: Path
) -> None:
    for name in ("moving", "done"):
        source = export(sqlite_side, name, tmp_path / f"{name}.jsonl", "--artifacts")
        copy_id = import_(pg_side, tmp_path / f"{name}.jsonl")
        there = export(pg_side, str(copy_id), tmp_path / f"{name}-pg.jsonl", "--artifacts")
        assert without_header(there) == without_header(source)
        back_id = import_(sqlite_side, tmp_path / f"{name}-pg.jsonl", "--name", f"{name}-back")
        back = export(sqlite_side, f"{name}-back", tmp_path / f"{name}-back.jsonl", "--artifacts")
        assert without_header(back) == without_header(source, name=f"{name}-back")
        # What the API shows of the three is the same, ids aside.
        with sqlite_side.client() as a, pg_side.client() as b:
            original = seen(a, a.lookup_study(name).id)
            assert seen(b, copy_id) == original
            moved_back = seen(a, back_id)
            assert moved_back["study"].pop("name") == f"{name}-back"
            original["study"].pop("name")
            assert moved_back == original
    moving = read_lines(tmp_path / "moving.jsonl")
    states = [x["state"] for x in moving if x["kind"] == "trial"]
    assert states == ["completed", "infeasible", "failed", "queued"]
    assert [x["kind"] for x in moving].count("measurement") == 3


def test_reuse_moves_with_its_trials(sqlite_side: Side, pg_side: Side, tmp_path: Path) -> None:
    """A trial reused from another, or waiting for one, names it by number (and by study name
    when it is of another study); the import finds it there, or names none."""
    reuser = export(sqlite_side, "reuser", tmp_path / "reuser.jsonl", "--artifacts")
    (elsewhere,) = [x for x in reuser if x["kind"] == "trial"]
    assert elsewhere["reused_from"] == {"number": 0, "study": "twins"}
    assert elsewhere["fingerprint"] == F1
    with pg_side.client() as c:
        # The study it was copied from is not on this server yet: the copy names none.
        alone = c.all_trials(import_(pg_side, tmp_path / "reuser.jsonl", "--name", "reuser-0"))
        assert alone[0].reused_from is None and alone[0].metrics == {"fitness": 3.5}
        twins = export(sqlite_side, "twins", tmp_path / "twins.jsonl", "--artifacts")
        trials = [x for x in twins if x["kind"] == "trial"]
        assert [(x["state"], x["reused_from"], x["waiting_for"]) for x in trials] == [
            ("completed", None, None),
            ("completed", {"number": 0, "study": None}, None),
            ("queued", None, None),
            ("queued", None, {"number": 2, "study": None}),
        ]
        assert [x["fingerprint"] for x in trials] == [F1, F1, F2, F2]
        twins_id = import_(pg_side, tmp_path / "twins.jsonl")
        again = export(pg_side, str(twins_id), tmp_path / "twins-pg.jsonl", "--artifacts")
        assert without_header(again) == without_header(twins)
        moved = c.all_trials(twins_id)
        assert moved[1].reused_from == moved[0].id and moved[3].waiting_for == moved[2].id
        reuser_id = import_(pg_side, tmp_path / "reuser.jsonl")
        assert c.all_trials(reuser_id)[0].reused_from == moved[0].id
        back = export(pg_side, "reuser", tmp_path / "reuser-pg.jsonl", "--artifacts")
        assert without_header(back) == without_header(reuser)
    bad = [x for x in twins if x["kind"] != "trial" or x["number"] != 3]
    bad[-1]["trials"] -= 1
    bad[1]["name"] = "twins-bad"
    with pg_side.client() as c, pytest.raises(Invalid, match="names trial 3 of this study"):
        lines = [{**x, "reused_from": {"number": 3}} if x.get("number") == 1 else x for x in bad]
        c.import_study(write_lines(tmp_path / "bad.jsonl", lines))


def test_without_artifacts_the_copy_has_no_policies(
    sqlite_side: Side, pg_side: Side, tmp_path: Path
) -> None:
    lines = export(sqlite_side, "moving", tmp_path / "plain.jsonl")
    assert lines[0]["artifacts"] is False and not [x for x in lines if x["kind"] == "artifact"]
    assert [x["has_artifact"] for x in lines if x["kind"] == "trial"].count(True) == 1
    copy_id = import_(pg_side, tmp_path / "plain.jsonl", "--name", "moving-plain")
    with pg_side.client() as c:
        assert not any(t.has_artifact or t.artifact_sha256 for t in c.all_trials(copy_id))


def test_active_trials_come_in_queued_or_stopped(
    sqlite_side: Side, pg_side: Side, tmp_path: Path
) -> None:
    running = export(sqlite_side, "held", tmp_path / "running.jsonl")
    active = [x for x in running if x["kind"] == "trial" and x["state"] == "active"]
    assert len(active) == 1 and active[0]["lease_expires_at"] is not None
    with pg_side.client() as c:
        queued = c.all_trials(import_(pg_side, tmp_path / "running.jsonl"))[1]
        assert (queued.state, queued.worker_id, queued.lease_expires_at) == ("queued", None, None)
        assert (queued.attempt, queued.started_at) == (
            1,
            datetime.fromisoformat(active[0]["started_at"]),
        )
    with sqlite_side.client() as c:
        c.stop_study(c.lookup_study("held").id)
    stopped = export(sqlite_side, "held", tmp_path / "stopped.jsonl")
    assert [x["state"] for x in stopped if x["kind"] == "trial"] == ["completed", "active"]
    with pg_side.client() as c:
        copy = c.all_trials(import_(pg_side, tmp_path / "stopped.jsonl", "--name", "held-stopped"))
        assert copy[1].state == "stopped" and copy[1].completed_at is not None


def test_a_study_of_many_pages_round_trips(
    pg_side: Side, sqlite_side: Side, tmp_path: Path
) -> None:
    """More trials than one read of the export takes (TRIAL_PAGE), and more curve points in a
    page of trials than one read of them takes (CURVE_PAGE, a curve split between two reads):
    every one comes back, in order."""
    path = tmp_path / "big.jsonl"
    trials = 2 * TRIAL_PAGE + 10
    points = [CURVE_PAGE // TRIAL_PAGE + 1 if n < TRIAL_PAGE else 1 for n in range(trials)]
    write_lines(path, big_file(points))
    for side in (sqlite_side, pg_side):
        copy_id = import_(side, path, "--name", "big")
        back = export(side, str(copy_id), tmp_path / "big-back.jsonl")
        assert without_header(back) == without_header(read_lines(path))


def big_file(points: list[int]) -> list[dict[str, Any]]:
    """A study of len(points) completed trials, trial n with points[n] curve points."""
    trials = len(points)
    at = "2026-02-01T00:00:00.000001Z"
    lines: list[dict[str, Any]] = [
        sf.Header().model_dump(mode="json"),
        sf.StudyRecord(
            name="big",
            algorithm="random",
            max_trials=trials,
            created_at=datetime(2026, 2, 1, tzinfo=timezone.utc),
        ).model_dump(mode="json"),
    ]
    for n in range(trials):
        record = sf.TrialRecord(
            number=n,
            state="completed",
            parameters={},
            worker_id="w",
            attempt=1,
            metrics={"fitness": n / 7},
            value=n / 7,
            created_at=datetime(2026, 2, 1, tzinfo=timezone.utc),
            completed_at=datetime(2026, 2, 2, tzinfo=timezone.utc),
        )
        lines.append(record.model_dump(mode="json"))
        lines += [
            {
                "kind": "measurement",
                "trial": n,
                "step": s,
                "metrics": {"fitness": s / 3},
                "created_at": at,
            }
            for s in range(points[n])
        ]
    lines.append({"kind": "end", "trials": trials, "measurements": sum(points), "artifacts": 0})
    return lines


def write_lines(path: Path, lines: list[dict[str, Any]]) -> Path:
    path.write_text("".join(json.dumps(x) + "\n" for x in lines))
    return path


def read_lines(path: Path) -> list[dict[str, Any]]:
    return [json.loads(line) for line in path.read_text().splitlines()]


# --- bad files: each refused with a message that names the line, and nothing stored ----------


@pytest.fixture(scope="module")
def good(sqlite_side: Side, tmp_path_factory: pytest.TempPathFactory) -> list[dict[str, Any]]:
    path = tmp_path_factory.mktemp("good") / "good.jsonl"
    return [
        {**x, "name": "bad-file"} if x["kind"] == "study" else x
        for x in export(sqlite_side, "moving", path, "--artifacts")
    ]


Edit = Callable[[list[dict[str, Any]]], object]


def _trial(lines: list[dict[str, Any]], number: int) -> dict[str, Any]:
    return next(x for x in lines if x["kind"] == "trial" and x["number"] == number)


def _first(lines: list[dict[str, Any]], kind: str) -> dict[str, Any]:
    return next(x for x in lines if x["kind"] == kind)


BAD: dict[str, tuple[Edit, str]] = {
    "no header": (lambda ls: ls.pop(0), "line 1: not an autorl study file"),
    "a later version": (lambda ls: ls[0].update(version=2), "format version 2"),
    "an unknown field": (
        lambda ls: _trial(ls, 1).update(colour="red"),
        "line 7: trial 1: colour: Extra inputs are not permitted",
    ),
    "an unknown state": (
        lambda ls: _trial(ls, 1).update(state="running"),
        "line 7: trial 1: state",
    ),
    "a number skipped": (lambda ls: _trial(ls, 1).update(number=2), "trial number 2 where 1 was"),
    "past max_trials": (lambda ls: ls[1].update(max_trials=2), "past the study's max_trials=2"),
    "a value that is not its metric": (
        lambda ls: _trial(ls, 0).update(value=0.5),
        "line 3: trial 0: value 0.5 is not its metrics' 'loss'",
    ),
    "a finished trial without completed_at": (
        lambda ls: _trial(ls, 1).update(completed_at=None),
        "line 7: trial 1: a finished trial (infeasible) needs completed_at",
    ),
    "a queued trial with metrics": (
        lambda ls: next(x for x in ls if x.get("state") == "queued").update(metrics={"loss": 1.0}),
        "only a completed trial has metrics and a value; this one is queued",
    ),
    "parameters outside the space": (
        lambda ls: _trial(ls, 0)["parameters"].update(layers=9),
        "line 3: trial 0: layers=9 is outside [1, 4]",
    ),
    "an invalid study": (lambda ls: ls[1].update(goal="up"), "line 2: study: goal"),
    "a measurement out of order": (
        lambda ls: _first(ls, "measurement").update(step=999),
        "step 200 after step 999",
    ),
    "a measurement of another trial": (
        lambda ls: _first(ls, "measurement").update(trial=3),
        "a measurement of trial 3 after trial 0",
    ),
    "a wrong end count": (lambda ls: ls[-1].update(trials=5), "the end line counts 5 trials"),
    "no end line": (lambda ls: ls.pop(), "without its end line: it was cut off"),
    "a stopped study with queued trials": (
        lambda ls: ls[1].update(state="stopped"),
        "a stopped study holds no queued trial",
    ),
    "an artifact that is not base64": (
        lambda ls: _first(ls, "artifact").update(content="not base64!"),
        "content is not base64",
    ),
    "an artifact of the wrong size": (
        lambda ls: _first(ls, "artifact").update(size=5),
        "content holds 768 bytes, size says 5",
    ),
    "an artifact over the artifact limit": (
        lambda ls: _first(ls, "artifact").update(
            content=base64.b64encode(b"x" * 5000).decode(), size=5000
        ),
        "over this server's artifact limit of 4096 bytes",
    ),
}


@pytest.mark.parametrize("kind", list(BAD))
def test_bad_files_are_refused_and_nothing_is_stored(
    kind: str, good: list[dict[str, Any]], pg_side: Side, tmp_path: Path
) -> None:
    edit, message = BAD[kind]
    lines = json.loads(json.dumps(good))
    edit(lines)
    path = write_lines(tmp_path / "bad.jsonl", lines)
    before = pg_side.rows()
    with pg_side.client() as c, pytest.raises(Invalid) as refused:
        c.import_study(path)
    assert refused.value.status_code == 422 and message in refused.value.message
    assert pg_side.rows() == before


def test_a_wrong_digest_is_refused_and_nothing_is_stored(
    good: list[dict[str, Any]], pg_side: Side, tmp_path: Path
) -> None:
    lines = json.loads(json.dumps(good))
    artifact = _first(lines, "artifact")
    content = bytearray(base64.b64decode(artifact["content"]))
    content[100] ^= 1  # one bit of the policy changed on the way
    artifact["content"] = base64.b64encode(bytes(content)).decode()
    path = write_lines(tmp_path / "damaged.jsonl", lines)
    before = pg_side.rows()
    code, _, err = cli("study", "import", str(path), "--server", pg_side.url)
    assert code == 1 and len(err.strip().splitlines()) == 1, err
    assert "line 6: artifact of trial 0: the content's sha256 is" in err
    assert "the file is damaged" in err
    # A digest made to match the damaged content is not its trial's.
    artifact["sha256"] = hashlib.sha256(bytes(content)).hexdigest()
    with pg_side.client() as c, pytest.raises(Invalid, match="not its trial's artifact_sha256"):
        c.import_study(write_lines(path, lines))
    assert pg_side.rows() == before


def test_lines_that_are_not_strict_json_are_refused(
    good: list[dict[str, Any]], pg_side: Side, tmp_path: Path
) -> None:
    text_lines = [json.dumps(x) for x in good]
    cases = {
        "not JSON": (2, "{nope", "line 3: invalid JSON"),
        "NaN": (
            2,
            text_lines[2].replace('"value": 0.30000000000000004', '"value": NaN'),
            "line 3: value: NaN is not a finite number",
        ),
        "an empty line": (3, "", "line 4: is empty"),
        "an array": (3, "[1, 2]", "line 4: holds a JSON list"),
    }
    before = pg_side.rows()
    for what, (at, replacement, message) in cases.items():
        changed = list(text_lines)
        changed[at] = replacement
        path = tmp_path / "broken.jsonl"
        path.write_text("\n".join(changed) + "\n")
        with pg_side.client() as c, pytest.raises(Invalid) as refused:
            c.import_study(path)
        assert message in refused.value.message, what
    assert pg_side.rows() == before


def test_a_taken_name_is_a_conflict_that_names_the_flag(
    good: list[dict[str, Any]], pg_side: Side, tmp_path: Path
) -> None:
    path = write_lines(tmp_path / "twice.jsonl", good)
    first = import_(pg_side, path, "--name", "twice")
    before = pg_side.rows()
    code, _, err = cli("study", "import", str(path), "--server", pg_side.url, "--name", "twice")
    assert code == 1 and "409: a study named 'twice' exists already" in err
    assert "--name NEW_NAME" in err
    with pg_side.client() as c:
        with pytest.raises(Conflict):
            c.import_study(path, name="twice")
        with pytest.raises(Invalid, match="line 2: study: name"):
            c.import_study(path, name="tab\there")
        assert c.get_study(first).name == "twice"
    assert pg_side.rows() == before


def test_the_import_is_behind_the_token_and_its_own_limits(
    good: list[dict[str, Any]], pg_side: Side, tmp_path: Path
) -> None:
    path = write_lines(tmp_path / "f.jsonl", good)
    before = pg_side.rows()
    with Client(pg_side.url, retries=0) as anonymous, pytest.raises(Unauthorized):
        anonymous.import_study(path)
    body = path.read_bytes()
    headers = {"Authorization": f"Bearer {TOKEN}"}
    plain = httpx.post(
        f"{pg_side.url}/api/v1/studies/import",
        content=body,
        headers={**headers, "Content-Type": "text/plain"},
    )
    assert plain.status_code == 415 and "application/x-ndjson" in plain.json()["detail"]
    # A page of another site may not import (issue 18's origin check applies here too).
    foreign = httpx.post(
        f"{pg_side.url}/api/v1/studies/import",
        content=body,
        headers={**headers, "Content-Type": sf.MEDIA_TYPE, "Origin": "http://evil.example"},
    )
    assert foreign.status_code == 403
    # Over AUTORL_MAX_IMPORT_BYTES (2 MiB here): refused on its Content-Length, unread.
    assert "413 " in raw_post(pg_side.url, "/api/v1/studies/import", length=3 << 20)
    assert pg_side.rows() == before


def raw_post(url: str, path: str, *, length: int) -> str:
    """The status line of a POST that declares `length` bytes of body and sends none of them
    (what a client meets before it has sent a body the server refuses)."""
    host, port = url.removeprefix("http://").split(":")
    with socket.create_connection((host, int(port)), timeout=10) as conn:
        conn.sendall(
            f"POST {path} HTTP/1.1\r\nHost: {host}\r\nAuthorization: Bearer {TOKEN}\r\n"
            f"Content-Type: {sf.MEDIA_TYPE}\r\nContent-Length: {length}\r\n\r\n".encode()
        )
        return conn.recv(4096).decode().split("\r\n", 1)[0]


def test_export_errors_are_one_line(sqlite_side: Side, tmp_path: Path) -> None:
    target = tmp_path / "x.jsonl"
    code, _, err = cli("study", "export", "nope", "--server", sqlite_side.url, "-o", str(target))
    assert code == 1 and "no study named 'nope'" in err and not target.exists()
    nowhere = tmp_path / "no" / "such" / "dir" / "f.jsonl"
    code, _, err = cli("study", "export", "moving", "--server", sqlite_side.url, "-o", str(nowhere))
    assert code == 2 and f"cannot write {nowhere}" in err
    # Written whole, then refused its place (a folder is there): nothing is left behind.
    folder = tmp_path / "taken"
    folder.mkdir()
    code, _, err = cli("study", "export", "moving", "--server", sqlite_side.url, "-o", str(folder))
    assert code == 2 and f"cannot write {folder}" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["taken"] and not any(folder.iterdir())
    absent = str(tmp_path / "absent.jsonl")
    code, _, err = cli("study", "import", absent, "--server", sqlite_side.url)
    assert code == 2 and "no such file" in err
    code, out, _ = cli("study", "export", "done", "--server", sqlite_side.url)  # to stdout
    assert code == 0 and json.loads(out.splitlines()[-1])["kind"] == "end"


def test_the_file_carries_every_field_a_user_sees() -> None:
    """A field added to the wire Study or Trial, or a column to their tables, fails here until
    the study file carries it: a field of client/study_file.py's record, written by
    server/convert.py (study_record, trial_record) and read by server/transfer.py (add_study,
    trial_row), and documented in the README's "Moving a study" (or it is named below as one
    the file leaves out, and the README says why)."""
    study_fields = set(sf.StudyRecord.model_fields) - {"kind"}
    assert set(wire.Study.model_fields) - study_fields == {"id", "counts", "best_trial"}
    # The columns the file does not carry: ids, and the time of the last change (the import's).
    assert {c.name for c in Study.__table__.columns} - study_fields == {"id", "updated_at"}
    trial_fields = set(sf.TrialRecord.model_fields) - {"kind"}
    # Ids; the curve (measurement lines); the lease's length (the server's setting) and whether
    # the curve goes on past what GET /trials/{id} shows; a running trial's checkpoint (its
    # training state, not a result: an imported active trial is queued, to train again).
    derived = {
        "id",
        "study_id",
        "measurements",
        "measurements_more",
        "lease_seconds",
        "checkpoint",
    }
    assert set(wire.Trial.model_fields) - trial_fields == derived
    # `reason` is the wire's infeasible_reason or failure_reason, by state.
    assert {c.name for c in Trial.__table__.columns} - trial_fields == {"id", "study_id", "reason"}
    measurement_fields = set(sf.MeasurementRecord.model_fields)
    assert {c.name for c in Measurement.__table__.columns} - measurement_fields == {
        "id",
        "trial_id",
    }
    artifact_fields = set(sf.ArtifactRecord.model_fields)
    assert {c.name for c in Artifact.__table__.columns} - artifact_fields == {"trial_id"}
