"""Population-based training: the pure rule (server/designers/population.py) and its decisions
in the store (server/population.py) on every backend, two servers on one database included.

The checkpoints are real containers of the checkpoint format, not trained ones (the server
reads only their meta.json and tensor layout); tests/test_pbt.py trains a population with real
workers."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest
from test_checkpoint_store import put
from test_store import SUGGEST, Clock

from autorl.client import models as wire
from autorl.server.db import Database, ensure_schema
from autorl.server.designers.population import (
    Improvement,
    Member,
    PopulationRule,
    decide,
    explore_pbt,
)
from autorl.server.designers.space import FloatParam, IntParam, SearchSpace
from autorl.server.store import Store

SPACE = SearchSpace(
    (FloatParam("a", 0.0, 4.0), FloatParam("b", 0.01, 10.0, "log"), IntParam("n", 1, 9))
)
RULE = PopulationRule(rule="pbt", interval=100)


def member(i: int, fitness: float | None, *, kept: bool = True, layout: str = "L") -> Member:
    return Member(i, {"a": 1.0, "b": 1.0, "n": 5}, fitness, 100 if kept else None, layout)


def test_the_bottom_member_copies_one_of_the_top_and_explores_its_parameters() -> None:
    members = [member(1, 4.0), member(2, 3.0), member(3, 2.0), member(4, 1.0)]
    worst = decide(RULE, members[3], members, SPACE, np.random.default_rng(0), step=100)
    assert (worst.action, worst.source, worst.source_step) == ("exploit", 1, 100)
    assert SPACE.check(worst.parameters) == worst.parameters  # within the ranges
    # The same history and seed: the same decision, on any server.
    again = decide(RULE, members[3], members, SPACE, np.random.default_rng(0), step=100)
    assert again == worst
    for me in members[:3]:  # with 4 members the bottom quantile (0.25) is the last one
        kept = decide(RULE, me, members, SPACE, np.random.default_rng(0), step=100)
        assert kept.action == "continue" and kept.parameters == me.parameters


def test_explore_perturbs_by_the_factors_or_resamples() -> None:
    rng = np.random.default_rng(1)
    seen = [explore_pbt(RULE, {"a": 1.0, "b": 1.0, "n": 5}, SPACE, rng) for _ in range(200)]
    a = {round(x["a"], 9) for x in seen}
    assert {0.8, 1.2} <= a  # perturbed...
    assert len(a) > 2  # ...or resampled (probability 0.25)
    assert all(0.0 <= x["a"] <= 4.0 and isinstance(x["n"], int) and 1 <= x["n"] <= 9 for x in seen)
    never = PopulationRule(rule="pbt", interval=100, resample_probability=0.0)
    only = {
        round(explore_pbt(never, {"a": 1.0, "b": 1.0, "n": 5}, SPACE, rng)["a"], 9)
        for _ in range(50)
    }
    assert only == {0.8, 1.2}


def test_who_does_not_exploit() -> None:
    rng = np.random.default_rng(0)
    alone = [member(1, 1.0)]
    assert (
        decide(RULE, alone[0], alone, SPACE, rng, step=100).reason
        == "too few members have reported"
    )
    no_donor = [member(1, 4.0, kept=False), member(2, 1.0)]
    d = decide(RULE, no_donor[1], no_donor, SPACE, rng, step=100)
    assert d.action == "continue" and "checkpoint" in d.reason
    other_net = [member(1, 4.0, layout="other"), member(2, 1.0)]
    assert decide(RULE, other_net[1], other_net, SPACE, rng, step=100).action == "continue"


def test_a_diverged_member_is_replaced_whatever_its_fitness() -> None:
    members = [member(1, 9.0), member(2, 3.0), member(3, 2.0)]
    d = decide(RULE, members[0], members, SPACE, np.random.default_rng(0), step=150, diverged=True)
    assert d.action == "exploit" and d.source == 2 and d.reason == "diverged"


def test_pb2_picks_from_a_gp_of_the_improvements_and_is_seeded() -> None:
    rule = PopulationRule(rule="pb2", interval=100)
    members = [member(1, 4.0), member(2, 3.0), member(3, 2.0), member(4, 1.0)]
    # The more `a`, the more the population improved.
    history = [
        Improvement(100 * (1 + i % 3), {"a": a, "b": 1.0, "n": 5}, gain=a)
        for i, a in enumerate([0.2, 0.5, 1.0, 2.0, 3.0, 3.5])
    ]
    one = decide(
        rule, members[3], members, SPACE, np.random.default_rng(3), step=300, history=history
    )
    two = decide(
        rule, members[3], members, SPACE, np.random.default_rng(3), step=300, history=history
    )
    assert one == two and one.action == "exploit"
    assert one.parameters["a"] > 2.0  # where the GP's bound is highest
    # Too little history: pbt's explore.
    short = decide(
        rule, members[3], members, SPACE, np.random.default_rng(3), step=300, history=history[:1]
    )
    pbt = decide(RULE, members[3], members, SPACE, np.random.default_rng(3), step=300)
    assert short == pbt


# --- in the store ---------------------------------------------------------------------------


@pytest.fixture
def db(db_url: str) -> Iterator[Database]:
    database = Database(db_url)
    ensure_schema(database)
    yield database
    database.dispose()


def population_spec(**rule: Any) -> wire.StudySpec:
    return wire.StudySpec.model_validate(
        {
            "name": "pop",
            "algorithm": "random",
            "parameters": [
                {"name": "a", "type": "float", "min": 0.0, "max": 4.0},
                {"name": "b", "type": "float", "min": 0.01, "max": 10.0, "scale": "log"},
            ],
            "max_trials": 4,
            "parallel_trials": 4,
            "population": {"rule": "pbt", "interval": 100, **rule},
        }
    )


def four(store: Store, **spec: Any) -> tuple[wire.Study, list[wire.Trial]]:
    study = store.create_study(population_spec().model_copy(update=spec))
    trials = [
        store.lease(study.id, worker_id=f"w{i}", count=1, source=SUGGEST)[0] for i in range(4)
    ]
    return study, trials


def report(store: Store, trial: wire.Trial, step: int, fitness: float, **kw: Any) -> wire.Lease:
    return store.add_measurement(
        trial.id, worker_id=trial.worker_id or "", step=step, metrics={"fitness": fitness}, **kw
    )


def test_the_worst_member_copies_the_best_checkpoint_and_the_lineage_is_kept(db: Database) -> None:
    store = Store(db, clock=Clock())
    study, trials = four(store)
    for t, fitness in zip(trials[:3], (4.0, 3.0, 2.0), strict=True):
        put(store, t, t.worker_id or "", 100)
        assert report(store, t, 100, fitness).decision is not None  # one is due at 100
    worst = trials[3]
    put(store, worst, "w3", 100)
    lease = report(store, worst, 100, 1.0)
    d = lease.decision
    assert d is not None and d.action == "exploit" and d.source_trial_id == trials[0].id
    assert d.generation == 1 and d.step == 100 and d.source_step == 100
    # In the same transaction: the donor's checkpoint is the member's, and so are the explored
    # parameters (a worker killed now resumes from what it was told to load).
    copied, info = store.get_checkpoint(worst.id)
    assert copied == store.get_checkpoint(trials[0].id)[0]
    assert info.source_trial_id == trials[0].id and info.step == 100 and info.worker_id == "w3"
    assert store.get_trial(worst.id).parameters == d.parameters != worst.parameters
    # The same report again (a retried POST): the decision made, not a second one.
    assert report(store, worst, 100, 1.0).decision == d
    # Another point within the same interval: none due; the next interval's: one.
    assert report(store, worst, 150, 1.0).decision is None
    assert report(store, worst, 200, 9.0).decision is not None
    events = store.population_history(study.id).events
    mine = [e for e in events if e.trial_id == worst.id]
    assert [(e.step, e.action, e.generation) for e in mine] == [
        (100, "exploit", 1),
        (200, "continue", 1),
    ]
    assert mine[0].parameters_before == worst.parameters and mine[0].fitness == 1.0
    assert mine[1].parameters_before == d.parameters


def test_no_decision_at_the_end_of_a_members_budget(db: Database) -> None:
    """An exploit at a member's last point would make it a copy of its donor, evaluated as if
    it had trained with the explored parameters: none is made there."""
    store = Store(db, clock=Clock())
    _, trials = four(store, config={"train_steps": 200})
    for t, fitness in zip(trials, (4.0, 3.0, 2.0, 1.0), strict=True):
        put(store, t, t.worker_id or "", 100)
        report(store, t, 100, fitness)
    worst = trials[3]
    assert store.get_trial(worst.id).parameters != worst.parameters  # exploited at 100...
    put(store, worst, "w3", 200)
    for t, fitness in zip(trials[:3], (4.0, 3.0, 2.0), strict=True):
        put(store, t, t.worker_id or "", 200)
        report(store, t, 200, fitness)
    assert report(store, worst, 200, 0.5).decision is None  # ...but not at its end
    assert report(store, worst, 250, 0.5).decision is None  # (nor past it)


def test_a_diverged_member_is_replaced_and_keeps_no_point(db: Database) -> None:
    store = Store(db, clock=Clock())
    _, trials = four(store)
    put(store, trials[0], "w0", 100)
    report(store, trials[0], 100, 5.0)
    report(store, trials[1], 100, 1.0)
    lease = store.add_measurement(trials[2].id, worker_id="w2", step=130, metrics={}, diverged=True)
    assert lease.decision is not None and lease.decision.action == "exploit"
    assert lease.decision.reason == "diverged" and lease.decision.source_trial_id == trials[0].id
    assert store.get_trial(trials[2].id).measurements == []


def test_two_servers_on_one_database_decide_once_per_member_and_step(db: Database) -> None:
    """Two Stores (two servers' worth of caches) answer the same report at once."""
    a, b = Store(db, clock=Clock()), Store(db, clock=Clock())
    study, trials = four(a)
    for t, fitness in zip(trials, (4.0, 3.0, 2.0, 1.0), strict=True):
        put(a, t, t.worker_id or "", 100)
        if t is not trials[3]:
            report(a, t, 100, fitness)
    worst = trials[3]
    answers: list[Any] = []
    start = threading.Barrier(8)

    def post(store: Store) -> None:
        start.wait()
        answers.append(report(store, worst, 100, 1.0).decision)

    threads = [threading.Thread(target=post, args=(s,)) for s in (a, b) * 4]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=60)
    assert len(answers) == 8 and all(x == answers[0] for x in answers)
    mine = [e for e in a.population_history(study.id).events if e.trial_id == worst.id]
    assert len(mine) == 1 and mine[0].action == "exploit"


def test_a_completed_member_stays_a_donor_until_its_study_is_done(db: Database) -> None:
    store = Store(db, clock=Clock())
    _, trials = four(store)
    put(store, trials[0], "w0", 100)
    store.complete(trials[0].id, worker_id="w0", metrics={"fitness": 5.0})
    assert store.get_trial(trials[0].id).checkpoint is not None  # others may still copy it
    for t in trials[1:]:
        store.complete(t.id, worker_id=t.worker_id or "", metrics={"fitness": 1.0})
    assert store.get_trial(trials[0].id).checkpoint is None  # the study is done


def test_a_population_needs_its_interval() -> None:
    with pytest.raises(ValueError, match="needs interval"):
        wire.Population.model_validate({"rule": "pbt"})
