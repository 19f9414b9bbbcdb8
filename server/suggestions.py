"""Suggestions made ahead of demand, outside any transaction.

The store's lease path is a short write transaction that hands out suggestions made earlier
(`take`, in memory, never computing); a GP fit never runs under a lock, so heartbeats,
measurements and completions never wait for one. Per study this keeps a *batch*: the next few
suggestions, made together from one snapshot of the study (so each is spread away from the
ones before it, as GP-UCB-PE's pending points), valid for the trial numbers from the snapshot's
`num_trials` on. A lease that finds the batch used up or outdated (another server added trials)
makes a new one itself, outside the transaction (`fill`), and tries again; a background thread
refreshes batches when results arrive or a batch runs low, so that rarely happens.

The same history gives the same suggestions: a batch is a pure function of its snapshot (the
designer's random generator is seeded with the study's seed and the snapshot's trial count).
One designer per study is kept warm between calls, so a GP designer reuses its fitted
hyperparameters and factorizations. The figures feed the status endpoint and /metrics.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from .designers.base import Designer
from .errors import NotFoundError
from .store import Snapshot, Store, StudyDefinition

log = logging.getLogger(__name__)

_MAX_CACHED = 256
_LATENCY_WINDOW = 1000
# Suggestions made ahead per study: a quarter of the workers it runs at once, within these
# bounds. More costs a longer batch computation after each result; fewer makes leases wait for
# one when many workers ask at once (100 workers finishing 4 s trials ask 25 times a second).
AHEAD_MIN, AHEAD_MAX = 8, 32


def ahead_for(study: StudyDefinition) -> int:
    if study.num_trials < study.parallel_trials:
        # The quasi-random start: every worker asks at once, and these points cost nothing.
        return max(AHEAD_MIN, study.parallel_trials - study.num_trials)
    return min(AHEAD_MAX, max(AHEAD_MIN, study.parallel_trials // 4))


_Key = tuple[str, int]  # database URL, study id


@dataclass(frozen=True)
class _Batch:
    design: tuple[Any, ...]  # what the designer was built from; an edited study is a new one
    base: int  # the trial number the first suggestion is for
    completed: int  # finished trials in the snapshot it was made from
    items: list[dict[str, Any]]

    def slice(self, number: int, count: int) -> tuple[list[dict[str, Any]], int]:
        """The suggestions for trials `number`.., and how many are left after them."""
        offset = number - self.base
        if offset < 0 or offset >= len(self.items):
            return [], 0
        got = self.items[offset : offset + count]
        return got, len(self.items) - offset - len(got)


def _design(study: StudyDefinition) -> tuple[Any, ...]:
    """What a designer is built from (the creation time tells a study from one that got the
    id of a deleted one)."""
    return (
        study.created_at,
        study.algorithm,
        study.goal,
        study.parallel_trials,
        study.seed,
        study.space,
    )


class Suggester:
    """The store's SuggestionSource. Thread-safe; one per server process.

    `processes=1` (the server's default) runs the GP designers in a child process, where they
    stay warm: their numpy/scipy work then never holds this process's GIL while it answers
    heartbeats and completions. `processes=0` runs them in the calling thread.
    `background=False` makes suggestions only on demand (tests that want every call to happen
    in the calling thread)."""

    def __init__(self, *, background: bool = True, processes: int = 0) -> None:
        self._pool = _DesignerPool() if processes > 0 else None
        self._designers: OrderedDict[tuple[Any, ...], Designer] = OrderedDict()
        self._batches: OrderedDict[_Key, _Batch] = OrderedDict()
        self._computing: dict[_Key, threading.Lock] = {}
        self._lock = threading.Lock()
        self._latencies_ms: deque[float] = deque(maxlen=_LATENCY_WINDOW)
        self.calls = 0
        self.designer_errors = 0
        self.misses = 0  # leases that found no ready suggestion and waited for one
        self._refresher = _Refresher(self) if background else None
        # Told (algorithm, seconds) of every batch made: /metrics' histogram.
        self.on_suggest: Callable[[str, float], None] | None = None

    # --- the store's side ----------------------------------------------------------------------

    def take(self, store: Store, study: StudyDefinition, count: int) -> list[dict[str, Any]]:
        key = (store.db.url, study.id)
        with self._lock:
            batch = self._batches.get(key)
            got: list[dict[str, Any]] = []
            left = 0
            if batch is not None and batch.design == _design(study):
                got, left = batch.slice(study.num_trials, count)
            if len(got) < count:
                self.misses += 1
        if left < ahead_for(study) // 2:  # running low: remake it before it runs out
            self.refresh_later(store, study.id)
        return got

    def fill(self, store: Store, study_id: int) -> None:
        """Make the study's next batch now, unless one is being made (then wait for it)."""
        key = (store.db.url, study_id)
        with self._lock:
            computing = self._computing.setdefault(key, threading.Lock())
        with computing:  # the snapshot inside: whoever waited sees what the other one made
            self._compute(key, store.snapshot(study_id))

    def refresh_later(self, store: Store, study_id: int) -> None:
        """Results arrived or the batch runs low: remake it in the background."""
        if self._refresher is not None:
            self._refresher.request(store, study_id)

    def warm_up(self) -> None:
        """Pay the designers' one-time costs at start, not in a study's first lease: scipy's
        samplers and optimizers are imported here, in this thread, before the server answers
        (over a second on this machine; a fresh study's quasi-random start is made in this
        process), and the designer child starts on a thread of its own."""
        _warm_up()
        if self._pool is not None:  # its own thread: the refresher must not wait for the child
            threading.Thread(target=self._pool.warm_up, name="autorl-warm-up", daemon=True).start()

    def close(self) -> None:
        if self._refresher is not None:
            self._refresher.stop()
        if self._pool is not None:
            self._pool.close()

    # --- computing -----------------------------------------------------------------------------

    def _compute(self, key: _Key, snap: Snapshot) -> None:
        study = snap.definition
        with self._lock:
            old = self._batches.get(key)
        if (
            old is not None
            and old.design == _design(study)
            and old.base == study.num_trials
            and old.completed == len(snap.completed)
        ):
            return  # nothing happened since it was made
        count = min(ahead_for(study), study.max_trials - study.num_trials)
        items = self.suggest(snap, count) if count > 0 else []
        batch = _Batch(_design(study), study.num_trials, len(snap.completed), items)
        with self._lock:
            current = self._batches.get(key)
            if current is None or current.base <= batch.base:
                self._batches[key] = batch
                self._batches.move_to_end(key)
                if len(self._batches) > _MAX_CACHED:
                    self._batches.popitem(last=False)

    def suggest(self, snap: Snapshot, count: int) -> list[dict[str, Any]]:
        """`count` suggestions from a snapshot: the study's designer, or random points when it
        fails (a broken model must not stop a hundred workers; the status counts it)."""
        study = snap.definition
        start = time.perf_counter()
        designer = self._designer(study)
        try:
            feasible = sum(1 for o in snap.completed if o.value is not None)
            # Below two feasible results a GP designer only continues its quasi-random start:
            # cheap, so made here, and a fresh server's first leases never wait for the child.
            if self._pool is not None and study.algorithm != "random" and feasible >= 2:
                out, stats = self._pool.suggest(snap, count)
                designer.stats.fits, designer.stats.fit_failures = stats
            else:
                out = _run(designer, snap, count)
        except Exception:
            log.exception(
                "designer %s failed on study %d; suggesting at random", study.algorithm, study.id
            )
            with self._lock:
                self.designer_errors += 1
            from .designers.registry import make_designer

            fallback = make_designer(
                "random", study.space, goal="maximize", parallel_trials=1, seed=study.seed
            )
            out = _run(fallback, snap, count)
        elapsed = time.perf_counter() - start
        with self._lock:
            self._latencies_ms.append(elapsed * 1000)
            self.calls += 1
        if self.on_suggest is not None:
            self.on_suggest(study.algorithm, elapsed)
        return out

    def _designer(self, study: StudyDefinition) -> Designer:
        from .designers.registry import make_designer  # scipy's import: ~1 s; see warm_up

        key = (study.id, *_design(study))
        with self._lock:
            designer = self._designers.get(key)
            if designer is None:
                designer = make_designer(
                    study.algorithm,
                    study.space,
                    goal=study.goal,  # type: ignore[arg-type]
                    parallel_trials=study.parallel_trials,
                    seed=study.seed,
                )
                self._designers[key] = designer
                if len(self._designers) > _MAX_CACHED:
                    self._designers.popitem(last=False)
            self._designers.move_to_end(key)
            return designer

    def figures(self) -> dict[str, Any]:
        with self._lock:
            lat = np.asarray(self._latencies_ms)
            designers = list(self._designers.values())
        pct = (
            {"p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99))}
            if lat.size
            else {"p50": None, "p99": None}
        )
        return {
            "suggestion_latency_ms": pct,
            "suggestions": self.calls,
            "gp_fits": sum(d.stats.fits for d in designers),
            "gp_fit_failures": sum(d.stats.fit_failures for d in designers) + self.designer_errors,
        }


class _DesignerPool:
    """Designers in one child process, kept warm there between calls (the same key as in
    `Suggester._designer`), fed snapshots by pickle."""

    def __init__(self) -> None:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        self._executor = ProcessPoolExecutor(
            max_workers=1,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_child_init,
        )

    def suggest(self, snap: Snapshot, count: int) -> tuple[list[dict[str, Any]], tuple[int, int]]:
        return self._executor.submit(_child_suggest, snap, count).result()

    def warm_up(self) -> None:
        try:
            self._executor.submit(_warm_up).result()
        except Exception:  # shut down meanwhile: the next suggestion starts the child again
            log.debug("designer process warm-up failed", exc_info=True)

    def close(self) -> None:
        self._executor.shutdown(wait=False, cancel_futures=True)


_child: Suggester | None = None


def _child_init() -> None:
    global _child
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1)  # see app.py: small solves are fastest on one BLAS thread
    _child = Suggester(background=False)


def _child_suggest(snap: Snapshot, count: int) -> tuple[list[dict[str, Any]], tuple[int, int]]:
    assert _child is not None
    designer = _child._designer(snap.definition)
    out = _run(designer, snap, count)
    return out, (designer.stats.fits, designer.stats.fit_failures)


def _run(designer: Designer, snap: Snapshot, count: int) -> list[dict[str, Any]]:
    # The generator is a function of the study's seed and of how many trials it holds, so the
    # same history gives the same suggestions, in this process or any other.
    rng = np.random.default_rng([snap.definition.seed, snap.definition.num_trials])
    return designer.suggest(snap.completed, snap.pending, count, rng)


def _warm_up() -> None:
    from .designers.base import Observation
    from .designers.registry import make_designer
    from .designers.space import FloatParam, SearchSpace

    space = SearchSpace((FloatParam("a", 0.0, 1.0, "linear"), FloatParam("b", 0.0, 1.0, "linear")))
    designer = make_designer("gp_bandit", space, goal="maximize", parallel_trials=2, seed=0)
    rng = np.random.default_rng(0)
    seen = [Observation(p, float(p["a"]) - float(p["b"])) for p in designer.suggest([], [], 4, rng)]
    designer.suggest(seen, [], 1, rng)


class _Refresher:
    """One thread that remakes the batches of studies asked for, each once however often it
    was asked since (a hundred completions in a burst cost one computation, on fresh data)."""

    def __init__(self, suggester: Suggester) -> None:
        self._suggester = suggester
        self._wanted: OrderedDict[tuple[int, int], Store] = OrderedDict()  # (store id, study id)
        self._cond = threading.Condition()
        self._stopped = False
        self._thread: threading.Thread | None = None

    def request(self, store: Store, study_id: int) -> None:
        with self._cond:
            if self._stopped:
                return
            self._wanted[(id(store), study_id)] = store
            if self._thread is None:
                self._thread = threading.Thread(
                    target=self._run, name="autorl-suggestions", daemon=True
                )
                self._thread.start()
            self._cond.notify()

    def stop(self) -> None:
        with self._cond:
            self._stopped = True
            self._cond.notify()
        if self._thread is not None:
            self._thread.join(timeout=10)

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._wanted and not self._stopped:
                    self._cond.wait()
                if self._stopped:
                    return
                (_, study_id), store = self._wanted.popitem(last=False)
            try:
                self._suggester.fill(store, study_id)
            except NotFoundError:
                pass  # deleted meanwhile
            except Exception:  # the database is away, say: the next lease makes its own
                log.warning("background suggestions for study %d failed", study_id, exc_info=True)
