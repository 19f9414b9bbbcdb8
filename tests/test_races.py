"""What got a 200 stays done: completions racing the requeue of their expired lease, from real
concurrent processes, on SQLite and PostgreSQL.

Each round: worker A holds a study's trials and lets their leases expire; then, at once, A
completes them (allowed: nobody took them over yet) while worker B's suggest requeues and leases
them. Whatever interleaving the database picks, every completion the server acknowledged must
stay completed with its metrics, and no trial may be held by B after A's completion was
acknowledged (which would make it active for two workers)."""

from __future__ import annotations

import multiprocessing as mp
import time

from autorl.client import Client
from helpers import server_process
from race_roles import completer, leaser

ROUNDS = 25
TRIALS_PER_ROUND = 8
LEASE_SECONDS = 0.5


def _prepare(url: str) -> tuple[list[int], list[list[int]]]:
    """One study per round, its trials leased by A; returns once every lease has expired."""
    studies, rounds = [], []
    with Client(url) as c:
        for r in range(ROUNDS):
            study = c.create_study(
                {
                    "name": f"race-{r}",
                    "algorithm": "random",
                    "parameters": [{"name": "x", "type": "float", "min": 0, "max": 1}],
                    "max_trials": TRIALS_PER_ROUND,
                    "parallel_trials": TRIALS_PER_ROUND,
                    "seed": r,
                }
            )
            got = c.suggest(study.id, "A", TRIALS_PER_ROUND)
            assert len(got) == TRIALS_PER_ROUND
            studies.append(study.id)
            rounds.append([t.id for t in got])
    time.sleep(LEASE_SECONDS * 2)
    return studies, rounds


def _race(url: str, studies: list[int], rounds: list[list[int]]) -> dict[str, dict]:
    ctx = mp.get_context("spawn")
    barrier = ctx.Barrier(2)
    out = ctx.Queue()
    procs = [
        ctx.Process(target=completer, args=(url, rounds, barrier, out)),
        ctx.Process(target=leaser, args=(url, studies, TRIALS_PER_ROUND, barrier, out)),
    ]
    for p in procs:
        p.start()
    results = dict(out.get(timeout=300) for _ in procs)
    for p in procs:
        p.join(timeout=60)
        assert p.exitcode == 0
    return results


def test_acknowledged_completions_survive_requeue_races(db_url: str) -> None:
    with server_process(db_url, lease_seconds=LEASE_SECONDS) as url:
        studies, rounds = _prepare(url)
        results = _race(url, studies, rounds)
        a_acked: dict[int, float] = results["A"]
        b_leased: list[int] = results["B"]["leased"]
        b_acked: dict[int, float] = results["B"]["acked"]
        with Client(url) as c:
            final = {t.id: t for s in studies for t in c.all_trials(s)}

    assert len(b_leased) == len(set(b_leased)), "B was handed a trial twice"
    # A trial that B leased after A's completion was acknowledged was active for two workers.
    assert sorted(set(a_acked) & set(b_leased)) == []
    assert sorted(set(a_acked) & set(b_acked)) == []
    for trial_id, fitness in a_acked.items():
        t = final[trial_id]
        assert (t.state, t.worker_id, t.value) == ("completed", "A", fitness), t
    for trial_id in b_acked:
        t = final[trial_id]
        assert (t.state, t.worker_id, t.value) == ("completed", "B", -1.0), t
    # Every trial ended completed by exactly the worker whose completion was acknowledged.
    assert set(final) == set(a_acked) | set(b_acked)
    assert all(t.state == "completed" for t in final.values())
