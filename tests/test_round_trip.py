"""One round trip per trial: POST /work with `finished` completes a trial and leases the next."""

from __future__ import annotations

import pytest

from autorl.client import Client, Conflict


def _study(c: Client, name: str, max_trials: int) -> int:
    return c.create_study(
        {
            "name": name,
            "algorithm": "random",
            "parameters": [{"name": "x", "type": "float", "min": 0, "max": 1}],
            "max_trials": max_trials,
            "parallel_trials": 2,
            "executor": "sim",
        }
    ).id


def test_complete_and_lease_in_one_request(server: str) -> None:
    with Client(server) as c:
        study = _study(c, "rt", 3)
        first = c.work("w1", ["sim"])
        assert first is not None
        ids = [first.trial.id]
        trial = first.trial
        while True:
            done = {"trial_id": trial.id, "metrics": {"fitness": trial.parameters["x"]}}
            nxt = c.work("w1", ["sim"], finished=done)
            if nxt is None:
                break
            ids.append(nxt.trial.id)
            trial = nxt.trial
        trials = c.all_trials(study)
        assert sorted(t.id for t in trials) == sorted(ids) and len(ids) == 3
        assert all(t.state == "completed" and t.worker_id == "w1" for t in trials)
        assert all(t.value == t.parameters["x"] for t in trials)
        assert c.get_study(study).state == "completed"


def test_a_refused_completion_leases_nothing(server: str) -> None:
    with Client(server) as c:
        study = _study(c, "rt-refused", 4)
        mine = c.work("w1", ["sim"])
        assert mine is not None
        with pytest.raises(Conflict):  # w2 does not hold w1's trial
            c.work("w2", ["sim"], finished={"trial_id": mine.trial.id, "metrics": {"fitness": 1}})
        assert c.get_study(study).counts == {"active": 1}
        assert c.get_trial(mine.trial.id).state == "active"
