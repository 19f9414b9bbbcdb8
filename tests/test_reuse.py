"""A training done once is never done again (server/reuse.py), on every backend: a finished
identical training is reused, one in progress is waited for, and a result that is no full
training (stopped early, infeasible) is reused by nobody. Then end to end with a real worker:
an experiment arm's seed trial, identical to HT's first trial, trains nothing."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from autorl.client import Client
from autorl.client import models as wire
from autorl.rl.studies import build_study_spec
from autorl.server.errors import ConflictError
from autorl.server.store import Store
from autorl.server.suggestions import Suggester

SUGGEST = Suggester(background=False)
FP = "ab" * 32
OTHER = "cd" * 32


def study(store: Store, name: str, *, trials: int = 1, metric: str = "fitness") -> int:
    spec = wire.StudySpec.model_validate(
        {
            "name": name,
            "algorithm": "random",
            "metric": metric,
            "parameters": [],
            "max_trials": trials,
            "parallel_trials": trials,
            "trials": [{"parameters": {}}] * trials,
        }
    )
    return store.create_study(spec).id


def lease(store: Store, study_id: int, worker: str) -> wire.Trial:
    (trial,) = store.lease(study_id, worker_id=worker, count=1, source=SUGGEST)
    return trial


def test_a_finished_identical_training_is_reused_with_its_curve_and_policy(store: Store) -> None:
    a = lease(store, study(store, "a"), "w1")
    assert store.claim(a.id, worker_id="w1", fingerprint=FP).action == "train"
    store.add_measurement(a.id, worker_id="w1", step=10, metrics={"fitness": 0.5})
    store.put_artifact(a.id, worker_id="w1", content=b"policy")
    store.complete(a.id, worker_id="w1", metrics={"fitness": 2.0, "x": 1.0}, fingerprint=FP)

    b_study = study(store, "b")
    b = lease(store, b_study, "w2")
    got = store.claim(b.id, worker_id="w2", fingerprint=FP)
    assert (got.action, got.source_trial_id) == ("reused", a.id)
    copy = store.get_trial(b.id)
    assert copy.state == "completed" and copy.reused_from == a.id
    assert (copy.metrics, copy.value) == ({"fitness": 2.0, "x": 1.0}, 2.0)
    assert [(m.step, m.metrics) for m in copy.measurements] == [(10, {"fitness": 0.5})]
    assert store.get_artifact(b.id)[0] == b"policy"
    assert store.get_study(b_study).state == "completed"
    # Another fingerprint is another training.
    c = lease(store, study(store, "c"), "w3")
    assert store.claim(c.id, worker_id="w3", fingerprint=OTHER).action == "train"


def test_a_twin_in_progress_is_waited_for_and_its_completion_completes_the_waiter(
    store: Store,
) -> None:
    heard: list[int] = []
    store.outcome_listeners.append(heard.append)
    a = lease(store, study(store, "a"), "w1")
    assert store.claim(a.id, worker_id="w1", fingerprint=FP).action == "train"
    b_study = study(store, "b", trials=2)
    b = lease(store, b_study, "w2")
    got = store.claim(b.id, worker_id="w2", fingerprint=FP)
    assert (got.action, got.source_trial_id) == ("deferred", a.id)
    assert (got.trial.state, got.trial.waiting_for, got.trial.worker_id) == ("queued", a.id, None)
    # Nobody is handed the waiter while its twin trains: the study's other trial comes instead.
    other = lease(store, b_study, "w2")
    assert other.number == 1 and store.lease(b_study, worker_id="w3", count=1, source=SUGGEST) == []
    with pytest.raises(ConflictError):  # w2 no longer holds the deferred trial
        store.claim(b.id, worker_id="w2", fingerprint=FP)

    store.complete(a.id, worker_id="w1", metrics={"fitness": 3.0}, fingerprint=FP)
    copy = store.get_trial(b.id)
    assert (copy.state, copy.value, copy.reused_from, copy.waiting_for) == (
        "completed",
        3.0,
        a.id,
        None,
    )
    assert heard == [b_study]  # its study's designer hears of the result


@pytest.mark.parametrize("ending", ["stopped_early", "infeasible"])
def test_a_twin_that_ends_without_a_full_training_frees_its_waiter(
    store: Store, ending: str
) -> None:
    a = lease(store, study(store, "a"), "w1")
    store.claim(a.id, worker_id="w1", fingerprint=FP)
    b_study = study(store, "b")
    b = lease(store, b_study, "w2")
    assert store.claim(b.id, worker_id="w2", fingerprint=FP).action == "deferred"
    if ending == "infeasible":
        store.complete(a.id, worker_id="w1", infeasible_reason="diverged", fingerprint=FP)
    else:  # a result, but of fewer steps than the budget: the worker names no fingerprint
        store.complete(a.id, worker_id="w1", metrics={"fitness": 1.0, "stopped_early": 1.0})
    assert store.get_trial(a.id).state in ("completed", "infeasible")
    # The waiter is handed out again, and trains: nothing holds the fingerprint as a result.
    again = lease(store, b_study, "w3")
    assert again.id == b.id
    assert store.claim(b.id, worker_id="w3", fingerprint=FP).action == "train"


def test_a_claim_in_a_stopped_study_stops_the_trial_as_a_release_would(store: Store) -> None:
    a = lease(store, study(store, "a"), "w1")
    store.claim(a.id, worker_id="w1", fingerprint=FP)
    b_study = study(store, "b")
    b = lease(store, b_study, "w2")
    store.stop_study(b_study)
    got = store.claim(b.id, worker_id="w2", fingerprint=FP)
    assert got.action == "deferred"
    stopped = store.get_trial(b.id)
    assert (stopped.state, stopped.waiting_for) == ("stopped", None)
    assert stopped.completed_at is not None  # finished, as every stopped trial is


def test_a_copy_needs_the_objective_of_its_own_study(store: Store) -> None:
    a = lease(store, study(store, "a"), "w1")
    store.claim(a.id, worker_id="w1", fingerprint=FP)
    store.complete(a.id, worker_id="w1", metrics={"fitness": 1.0}, fingerprint=FP)
    b = lease(store, study(store, "b", metric="reward"), "w2")
    assert store.claim(b.id, worker_id="w2", fingerprint=FP).action == "train"


# --- end to end -------------------------------------------------------------------------------


@pytest.mark.slow
def test_a_seed_trial_and_a_repeated_retraining_train_nothing(tmp_path: Path) -> None:
    """A real server and a real worker: HT's first trial and the AutoRL arm's seed trial (the
    hand-tuned reward on the same training seed) are one training; so are the HT and AutoRL
    re-trainings of a seed trial that won (one configuration, the same re-training seed). Two
    agents are trained for the four trials, and the report counts the two copies apart."""
    from autorl.experiments.report import build_report, fetch_study
    from helpers import server_process

    common = dict(
        task="Walker2d-v5",
        algorithm="ppo",
        objective="task",
        train_steps=128,
        eval_episodes=1,
        trials=1,
        parallel=1,
        eval_interval=64,
        hyperparameters={"n_envs": 4, "n_steps": 16, "batch_size": 32, "n_epochs": 1},
    )
    with server_process(f"sqlite:///{tmp_path / 'db.sqlite'}") as url, Client(url) as client:
        pairs = []
        for seed, suffix in ((5, ""), (1_000_008, "-retrain")):
            ht_spec, _ = build_study_spec(search="none", name=f"x-ht{suffix}", seed=seed, **common)  # type: ignore[arg-type]
            rl_spec, seeds = build_study_spec(
                search="reward",
                name=f"x-autorl{suffix}",
                seed=seed,
                **common,  # type: ignore[arg-type]
            )
            pairs.append(
                (client.create_study(ht_spec), client.create_study({**rl_spec, "trials": seeds}))
            )
        worker = subprocess.run(
            [sys.executable, "-m", "autorl.worker.cli", "--server", url, "--worker-id", "w",
             "--outbox", str(tmp_path / "outbox"), "--max-trials", "4", "--poll-max", "1"],
            capture_output=True, text=True, timeout=300,
        )  # fmt: skip
        assert worker.returncode == 0, worker.stderr
        for ht, rl in pairs:
            (trained,) = client.all_trials(ht.id)
            (copy,) = client.all_trials(rl.id)
            first, second = sorted([trained, copy], key=lambda t: t.completed_at or 0)
            assert second.reused_from == first.id and first.reused_from is None
            assert second.metrics == first.metrics and second.value == first.value
            assert client.get_trial(second.id).has_artifact
        assert worker.stderr.count("reused trial") == 2
        assert worker.stderr.count("done: fitness=") == 2  # two agents trained for four trials
        ht, rl = pairs[0]
        arms = {"ht": fetch_study(client, ht, "ht"), "autorl": fetch_study(client, rl, "autorl")}
        compute = build_report(arms, name="x")["compute"]
        steps = int(next(iter(client.all_trials(ht.id))).metrics["train_steps"])  # type: ignore[index]
        assert (compute["reused"], compute["train_steps_reused"]) == (1, steps)
        assert compute["train_steps_used"] == steps  # the copy is no compute spent
