"""server/combiner.py: asks that arrive while a key is served are served together, once.

Deterministic: the first serve call blocks on an event until the other asks are queued."""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence
from concurrent.futures import Future, ThreadPoolExecutor

import pytest

from autorl.server.combiner import Combiner


class Server:
    """A serve function whose first call waits for `release`; it records each call's asks."""

    def __init__(self, fail_on: int | None = None) -> None:
        self.calls: list[list[int]] = []
        self.inside = threading.Event()
        self.release = threading.Event()
        self.fail_on = fail_on  # the call (0-based) that raises

    def __call__(self, key: object, asks: Sequence[int]) -> list[int]:
        self.calls.append(list(asks))
        if len(self.calls) == 1:
            self.inside.set()
            assert self.release.wait(30)
        if self.fail_on == len(self.calls) - 1:
            raise RuntimeError(f"call {self.fail_on} failed")
        return [10 * a for a in asks]


def wait_until(predicate, timeout: float = 30.0) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, "the asks never queued"
        time.sleep(0.005)


def queue_behind_a_leader(
    combiner: Combiner[int, int], serve: Server, pool: ThreadPoolExecutor, n: int
) -> tuple[Future[int], list[Future[int]]]:
    first = pool.submit(combiner.submit, "k", 0, serve)
    assert serve.inside.wait(30)
    rest = [pool.submit(combiner.submit, "k", i, serve) for i in range(1, n + 1)]
    wait_until(lambda: combiner.pending("k") == n)
    serve.release.set()
    return first, rest


def test_asks_that_wait_are_served_in_one_call() -> None:
    combiner: Combiner[int, int] = Combiner()
    serve = Server()
    with ThreadPoolExecutor(6) as pool:
        first, rest = queue_behind_a_leader(combiner, serve, pool, 5)
        assert first.result(30) == 0
        assert sorted(f.result(30) for f in rest) == [10, 20, 30, 40, 50]
        assert [f.result() for f in rest] == [10 * i for i in range(1, 6)]  # each its own
    assert serve.calls[0] == [0] and sorted(serve.calls[1]) == [1, 2, 3, 4, 5]
    assert len(serve.calls) == 2 and (combiner.batches, combiner.served) == (2, 6)
    assert combiner.pending("k") == 0
    assert combiner.submit("k", 7, serve) == 70  # the key is free again: served at once, alone


def test_a_failed_call_fails_the_asks_it_served_only() -> None:
    combiner: Combiner[int, int] = Combiner()
    serve = Server(fail_on=1)
    with ThreadPoolExecutor(4) as pool:
        first, rest = queue_behind_a_leader(combiner, serve, pool, 3)
        assert first.result(30) == 0
        errors = []
        for f in rest:
            with pytest.raises(RuntimeError, match="call 1 failed") as caught:
                f.result(30)
            errors.append(caught.value)
        assert len({id(e) for e in errors}) == 3  # each thread raised its own copy
    assert combiner.submit("k", 4, serve) == 40  # nothing left waiting or stuck


def test_a_batch_is_bounded_and_the_rest_served_next() -> None:
    combiner: Combiner[int, int] = Combiner(max_batch=2)
    serve = Server()
    with ThreadPoolExecutor(6) as pool:
        first, rest = queue_behind_a_leader(combiner, serve, pool, 5)
        assert sorted(f.result(30) for f in [first, *rest]) == [0, 10, 20, 30, 40, 50]
    assert [len(c) for c in serve.calls] == [1, 2, 2, 1]


def test_other_keys_do_not_wait() -> None:
    combiner: Combiner[int, int] = Combiner()
    serve = Server()
    with ThreadPoolExecutor(2) as pool:
        first = pool.submit(combiner.submit, "k", 0, serve)
        assert serve.inside.wait(30)
        assert combiner.submit("other", 3, lambda _, asks: [a + 1 for a in asks]) == 4
        serve.release.set()
        assert first.result(30) == 0
