"""The two sides of the completion-versus-requeue race, each in its own process.

Worker A leased a round's trials and let the leases expire; then, released by one barrier, A
completes every trial while worker B's suggest requeues and leases them. Each side records what
the server acknowledged, so the test can check that nothing acknowledged was undone.
Used by tests/test_races.py through multiprocessing (spawn).
"""

from __future__ import annotations

from multiprocessing.synchronize import Barrier
from typing import Any

from autorl.client import Client, Conflict


def completer(url: str, rounds: list[list[int]], barrier: Barrier, out: Any) -> None:
    """Worker A: completes each round's trials, one request each, as soon as the barrier opens."""
    acked: dict[int, float] = {}
    with Client(url, retries=0) as c:
        for trial_ids in rounds:
            barrier.wait()
            for i, trial_id in enumerate(trial_ids):
                fitness = 1000.0 + trial_id + i / 10
                try:
                    c.complete(trial_id, "A", {"fitness": fitness})
                except Conflict:
                    continue
                acked[trial_id] = fitness
            barrier.wait()
    out.put(("A", acked))


def leaser(url: str, studies: list[int], count: int, barrier: Barrier, out: Any) -> None:
    """Worker B: asks for a round's trials when the barrier opens, then completes what it got."""
    leased: list[int] = []
    acked: dict[int, float] = {}
    with Client(url, retries=0) as c:
        for study_id in studies:
            barrier.wait()
            got = c.suggest(study_id, "B", count)
            leased += [t.id for t in got]
            for t in got:
                try:
                    c.complete(t.id, "B", {"fitness": -1.0})
                except Conflict:
                    continue
                acked[t.id] = -1.0
            barrier.wait()
    out.put(("B", {"leased": leased, "acked": acked}))
