"""Population-based training with real SB3 training: a member following an exploit in this
process, and a population of 4 trained by real `autorl-worker` processes against a real
server (one of them SIGKILLed right after an exploit of its member)."""

from __future__ import annotations

import os
import signal
from pathlib import Path
from typing import Any

import pytest
from test_checkpoints import PPO, WEIGHTS, _same_weights
from test_worker import create, start_worker, wait_for

from autorl.client import Client
from autorl.client.models import PopulationEvent
from autorl.worker.training import Exploit, train
from helpers import server_process, stop_process

pytestmark = pytest.mark.slow

MEMBER = {
    **PPO,
    "checkpoint_every": 128,
    "population_hyperparameters": ["learning_rate"],
}
PARAMS = {**WEIGHTS, "learning_rate": 1e-4}
EXPLORED = {"achievement": 0.5, "cost": 0.2, "survival": 1.0, "learning_rate": 3e-4}


def _donor() -> list[tuple[int, bytes]]:
    """Another member's checkpoints (at 128, 256, 384)."""
    kept: list[tuple[int, bytes]] = []
    train(MEMBER, PARAMS, seed=7, on_checkpoint=lambda s, b: kept.append((s, b)))
    return kept


def test_a_member_follows_an_exploit_as_a_worker_that_died_would_resume_it() -> None:
    copy = _donor()[1][1]
    asked: list[tuple[int, bool]] = []

    def ask(step: int, diverged: bool) -> Exploit | None:
        asked.append((step, diverged))
        return Exploit(256, EXPLORED, copy) if step == 256 else None

    followed = train(MEMBER, PARAMS, seed=9, on_report=ask)
    assert asked == [(s, False) for s in (128, 256, 384, 512)]
    assert followed.metrics["exploits"] == 1 and followed.metrics["train_steps"] == 512
    assert followed.hyperparameters["learning_rate"] == 3e-4
    assert followed.weights == {k: EXPLORED[k] for k in WEIGHTS}
    # The same member resumed from the copy by another worker (its own died right after the
    # decision): the same run from there on, bit for bit.
    resumed = train(MEMBER, EXPLORED, seed=9, resume_from=copy, resume_at=256)
    assert _same_weights(followed, resumed)
    assert resumed.metrics["fitness"] == followed.metrics["fitness"]
    assert resumed.curve == [p for p in followed.curve if p[0] > 256]


def test_a_diverged_member_is_rescued_by_exploit() -> None:
    donor = _donor()
    asked: list[tuple[int, bool]] = []

    def ask(step: int, diverged: bool) -> Exploit | None:
        asked.append((step, diverged))
        return Exploit(step, EXPLORED, donor[0][1]) if diverged else None

    wild = {**PARAMS, "learning_rate": 1e6}  # blows the network up at its first update
    out = train(MEMBER, wild, seed=9, on_report=ask)
    rescues = [a for a in asked if a[1]]
    assert len(rescues) == 1 and out.metrics["exploits"] == 1
    assert out.metrics["train_steps"] == 512 and out.hyperparameters["learning_rate"] == 3e-4


BUDGET, INTERVAL = 1024, 256


def _chains(events: list[PopulationEvent]) -> dict[int, list[PopulationEvent]]:
    out: dict[int, list[PopulationEvent]] = {}
    for e in sorted(events, key=lambda e: (e.trial_id, e.step)):
        out.setdefault(e.trial_id, []).append(e)
    return out


def test_a_population_of_4_trains_with_exploits_and_a_consistent_lineage(
    sqlite_url: str, tmp_path: Path
) -> None:
    with server_process(sqlite_url, lease_seconds=6) as url, Client(url) as c:
        study_id = create(
            url,
            trials=4,
            parallel=4,
            train_steps=BUDGET,
            population="pbt",
            population_interval=INTERVAL,
            population_hyperparameters=["learning_rate"],
            hyperparameters={"n_steps": 32, "batch_size": 64, "n_epochs": 2},
        )
        workers = {
            f"w{i}": start_worker(url, tmp_path, f"w{i}", "--exit-when-idle") for i in (0, 1)
        }
        try:

            def exploited_and_running() -> Any:
                for e in c.population_history(study_id).events:
                    t = c.get_trial(e.trial_id)
                    if e.action == "exploit" and t.state == "active" and t.worker_id in workers:
                        return t
                return None

            # A member's worker is SIGKILLed right after the server told it to exploit: the
            # member is re-leased and goes on from the checkpoint it was told to load.
            victim = wait_for(exploited_and_running, timeout=600, what="an exploit")
            os.killpg(workers[victim.worker_id].pid, signal.SIGKILL)
            workers.pop(victim.worker_id).wait(timeout=30)
            workers["w2"] = start_worker(url, tmp_path, "w2", "--exit-when-idle")
            for w in workers.values():
                assert w.wait(timeout=900) == 0
        finally:
            for w in workers.values():
                stop_process(w)
        study = c.get_study(study_id)
        trials = c.all_trials(study_id)
        events = c.population_history(study_id).events

    assert study.state == "completed" and [t.state for t in trials] == ["completed"] * 4
    assert all((t.metrics or {})["train_steps"] == BUDGET for t in trials)
    assert any(e.action == "exploit" for e in events) and any(
        e.action == "continue" for e in events
    )
    ids = {t.id for t in trials}
    for member, chain in _chains(events).items():
        generation = 0
        for before, e in zip([None, *chain], chain, strict=False):
            if before is not None:  # each decision starts from the one before it
                assert e.parameters_before == before.parameters
            if e.action == "exploit":
                # (Asynchronous: the donor's checkpoint may be of a later step than the member's.)
                assert e.source_trial_id in ids - {member} and e.source_step is not None
                generation += 1
            else:
                assert e.parameters == e.parameters_before
            assert e.generation == generation
        final = next(t for t in trials if t.id == member)
        assert final.parameters == chain[-1].parameters  # it ended with what it was last told
        if final.id != victim.id:  # one attempt: it followed every exploit of its line
            assert (final.metrics or {})["exploits"] == sum(e.action == "exploit" for e in chain)
    killed = next(t for t in trials if t.id == victim.id)
    assert killed.attempt >= 2
    logs = "".join(p.read_text() for p in tmp_path.glob("w*.log"))
    assert f"trial {victim.id} resumes from its checkpoint" in logs
