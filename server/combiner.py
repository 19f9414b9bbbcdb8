"""Requests for the same thing that arrive together are served together (flat combining).

A lease must lock its study's row: every lease of a study waits for the one before it, so one
study's lease rate is one over the time that lock is held. On PostgreSQL that time is a few
round trips, and under load each round trip also waits for the GIL, about 6 ms in all on the
project's 2-core machine: 160 leases/s, whatever else the machine could do. Leasing for every
request of this process that is waiting when the lock is taken, in the same transaction, holds
the lock about as long for many as for one.

`Combiner.submit(key, ask, serve)`: if no thread is serving `key`, this thread serves its own
ask and every ask that arrived meanwhile, in one call of `serve(key, asks)`, then hands the
asks that arrived during that call to one of their threads. Otherwise it waits for its result.
Nothing is delayed that would not have waited anyway: a request that finds the key idle is
served at once, alone. Nothing here knows about studies or databases.
"""

from __future__ import annotations

import copy
import threading
from collections import deque
from collections.abc import Callable, Hashable, Sequence
from dataclasses import dataclass, field
from typing import Generic, TypeVar

A = TypeVar("A")
R = TypeVar("R")

# Asks served in one call at most (a study hands out at most parallel_trials at once anyway).
MAX_BATCH = 256


@dataclass(eq=False)
class _Slot(Generic[A, R]):
    ask: A
    done: threading.Event = field(default_factory=threading.Event)
    lead: bool = False  # woken to serve, not with a result
    result: R | None = None
    error: BaseException | None = None


def _own_copy(exc: BaseException) -> BaseException:
    """The error for one waiting thread: a copy (same type, arguments and attributes, no
    traceback), so that threads raising it at once do not each rewrite one object's traceback;
    the serving thread raises the original."""
    try:
        return copy.copy(exc)
    except Exception:
        return exc


class Combiner(Generic[A, R]):
    def __init__(self, max_batch: int = MAX_BATCH) -> None:
        self._max_batch = max_batch
        self._lock = threading.Lock()
        self._waiting: dict[Hashable, deque[_Slot[A, R]]] = {}  # keys being served: their queue
        self.batches = 0  # calls of serve, and asks they served (a figure for tests and benches)
        self.served = 0

    def submit(
        self, key: Hashable, ask: A, serve: Callable[[Hashable, Sequence[A]], Sequence[R]]
    ) -> R:
        """`serve(key, asks)` returns one result per ask, in order; an exception it raises is
        raised to every ask it was serving."""
        slot: _Slot[A, R] = _Slot(ask)
        with self._lock:
            queue = self._waiting.get(key)
            if queue is None:
                self._waiting[key] = deque()
            else:
                queue.append(slot)
        if queue is not None:
            slot.done.wait()
            if not slot.lead:
                if slot.error is not None:
                    raise _own_copy(slot.error)
                return slot.result  # type: ignore[return-value]
        return self._lead(key, slot, serve)

    def pending(self, key: Hashable) -> int:
        """Asks waiting for the thread that serves `key` (for tests)."""
        with self._lock:
            return len(self._waiting.get(key, ()))

    def _lead(
        self,
        key: Hashable,
        own: _Slot[A, R],
        serve: Callable[[Hashable, Sequence[A]], Sequence[R]],
    ) -> R:
        with self._lock:
            queue = self._waiting[key]
            batch = [own] + [queue.popleft() for _ in range(min(len(queue), self._max_batch - 1))]
            self.batches += 1
            self.served += len(batch)
        try:
            results = serve(key, [slot.ask for slot in batch])
            for slot, result in zip(batch[1:], results[1:], strict=True):
                slot.result = result
        except BaseException as exc:
            for slot in batch[1:]:
                slot.error = exc
            raise
        finally:
            for slot in batch[1:]:
                slot.done.set()
            self._hand_over(key)
        return results[0]

    def _hand_over(self, key: Hashable) -> None:
        """The asks that arrived while this thread served: one of their threads serves next."""
        with self._lock:
            queue = self._waiting[key]
            if not queue:
                del self._waiting[key]
                return
            successor = queue.popleft()  # it serves its own ask first, then the queue's
            successor.lead = True
        successor.done.set()
