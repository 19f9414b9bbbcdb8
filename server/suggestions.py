"""Suggestions made ahead of demand, outside any transaction.

The store's lease path is a short write transaction that hands out suggestions made earlier
(`take`, in memory, never computing); a GP fit never runs under a lock, so heartbeats,
measurements and completions never wait for one. Per study this keeps a *batch*: the next few
suggestions, made together from one snapshot of the study (so each is spread away from the
ones before it, as GP-UCB-PE's pending points), valid for the trial numbers from the snapshot's
`num_trials` on. One background thread makes the batches: when a batch runs low, and when
results arrive (then for no more than a fifth of the time, so a large study's GP leaves the
cores to the requests). A lease that finds no ready suggestion waits for that thread's
next batch outside the transaction (`fill`) and tries again; it never computes one itself, so a
hundred workers asking at once cause one computation, not a hundred.

A batch holds enough suggestions to outlast the next one's computation several times over, at
the rate the study is being asked for them (`ahead_for`): 8 for a study one worker runs, up to
`parallel_trials` for a hundred workers on a thousand-trial GP study.

The same history gives the same suggestions: a batch is a pure function of its snapshot (the
designer's random generator is seeded with the study's seed and the snapshot's trial count).
One designer per study is kept warm between calls, so a GP designer reuses its fitted
hyperparameters and factorizations. The figures feed the status endpoint and /metrics.
"""

from __future__ import annotations

import contextlib
import logging
import math
import signal
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable
from dataclasses import dataclass, field
from itertools import islice
from typing import Any

import numpy as np

from .designers.base import USES_HISTORY, Designer
from .errors import NotFoundError
from .store import Snapshot, Store, StudyDefinition

log = logging.getLogger(__name__)

_MAX_CACHED = 256


class ServerClosing(Exception):
    """The designer process was shut down (the server is stopping) while a batch was made."""


class DesignerTooSlow(Exception):
    """A batch took the designer process longer than its time limit (the process was
    replaced, so the studies after it are not kept waiting)."""


# The longest one batch may take in the designer process (Settings.designer_timeout_s).
DESIGNER_TIMEOUT_S = 60.0


_LATENCY_WINDOW = 1000
AHEAD_MIN = 8
# A batch is made when the one before is half used, so it must last longer than a computation
# (its read of the study included) with room for bursts of requests: it holds this many times
# the suggestions asked for while one batch is made. (4 left leases waiting for a batch now and
# then at 100 workers and 1000 trials, bench/scale.py; 8 none.)
AHEAD_MARGIN = 8.0
# The demand a batch is sized for: suggestions handed out over the last minute (at most this many).
_DEMAND_WINDOW_S, _DEMAND_SAMPLES = 60.0, 256
# The largest share of its time the designer process spends on batches that results, not a
# batch running low, asked for (fresher suggestions, at the cost of CPU the server needs).
REFRESH_DUTY = 0.2
# How long a lease waits for the next batch before it tries again (it tries a few times).
WAIT_S = 10.0


def ahead_for(study: StudyDefinition, *, rate: float = 0.0, compute_s: float = 0.0) -> int:
    """How many suggestions to make at once for a study asked `rate` times a second whose last
    batch took `compute_s` to make. More costs a longer computation and staler later picks;
    fewer makes leases wait when many workers ask at once (100 workers finishing 4 s trials ask
    25 times a second)."""
    if study.num_trials < study.parallel_trials:
        # The quasi-random start: every worker asks at once, and these points cost nothing.
        return max(AHEAD_MIN, study.parallel_trials - study.num_trials)
    wanted = math.ceil(AHEAD_MARGIN * rate * compute_s)
    return min(max(AHEAD_MIN, study.parallel_trials), max(AHEAD_MIN, wanted))


@dataclass
class _Pace:
    """One study's demand and cost, which size its batches and space its refreshes."""

    taken: deque[float] = field(default_factory=lambda: deque(maxlen=_DEMAND_SAMPLES))
    compute_s: float = 0.0  # the last batch's computation
    computed_at: float = -math.inf  # when it ended (monotonic)
    made: int = 0  # batches attempted: a waiting lease wakes when this moves
    exhausted: bool = False  # the study holds max_trials trials: results need no new batch
    uses_history: bool = True  # its designer reads results (registry.USES_HISTORY)
    wanted: int = 0  # the largest lease that found too few suggestions since the last batch

    def rate(self, now: float) -> float:
        """Suggestions handed out per second over the demand window."""
        while self.taken and now - self.taken[0] > _DEMAND_WINDOW_S:
            self.taken.popleft()
        if not self.taken:
            return 0.0
        return len(self.taken) / max(now - self.taken[0], 1.0)

    def next_refresh(self) -> float:
        """When results may next cause a batch: a large study's GP then takes at most
        `REFRESH_DUTY` of the designer process, the rest of the cores answering requests."""
        return self.computed_at + self.compute_s * (1.0 / REFRESH_DUTY - 1.0)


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

    def __init__(
        self, *, background: bool = True, processes: int = 0, timeout_s: float = DESIGNER_TIMEOUT_S
    ) -> None:
        self._pool = _DesignerPool(timeout_s) if processes > 0 else None
        # Designs (see _design) whose batch passed the time limit: random from then on.
        self._too_slow: set[tuple[Any, ...]] = set()
        self._designers: OrderedDict[tuple[Any, ...], Designer] = OrderedDict()
        self._batches: OrderedDict[_Key, _Batch] = OrderedDict()
        self._paces: OrderedDict[_Key, _Pace] = OrderedDict()
        self._computing: dict[_Key, threading.Lock] = {}
        self._lock = threading.Lock()
        self._made = threading.Condition(self._lock)  # notified when a batch was attempted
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
        now = time.monotonic()
        with self._lock:
            batch = self._batches.get(key)
            pace = self._pace(key)
            got: list[dict[str, Any]] = []
            left = 0
            if batch is not None and batch.design == _design(study):
                got, left = batch.slice(study.num_trials, count)
            pace.taken.extend([now] * len(got))
            pace.uses_history = study.algorithm in USES_HISTORY
            if len(got) < count:
                self.misses += 1
                pace.wanted = max(pace.wanted, count)
            low = left < ahead_for(study, rate=pace.rate(now), compute_s=pace.compute_s) // 2
        if low:  # running low: make the next one before it runs out
            self._request(store, study.id, urgent=True)
        return got

    def fill(self, store: Store, study_id: int) -> None:
        """A lease found no ready suggestion: wait (at most `WAIT_S`) for the background thread
        to make the next batch; without one, make it here."""
        if self._refresher is None:
            self.make(store, study_id)
            return
        key = (store.db.url, study_id)
        with self._lock:
            made = self._pace(key).made
        self._request(store, study_id, urgent=True)
        with self._made:
            self._made.wait_for(lambda: self._pace(key).made != made, timeout=WAIT_S)

    def make(self, store: Store, study_id: int) -> None:
        """Make the study's next batch now, unless one is being made (then wait for it)."""
        key = (store.db.url, study_id)
        with self._lock:
            computing = self._computing.setdefault(key, threading.Lock())
        try:
            with computing:  # the snapshot inside: whoever waited sees what the other one made
                start = time.monotonic()
                with self._lock:
                    history = self._pace(key).uses_history
                snap = store.snapshot(study_id, history=history)
                if snap.definition.algorithm in USES_HISTORY and not history:
                    # The pace is of a deleted study whose id a GP study now has.
                    snap = store.snapshot(study_id)
                self._compute(key, snap, start)
        finally:
            with self._made:
                self._pace(key).made += 1
                self._made.notify_all()

    def refresh_later(self, store: Store, study_id: int) -> None:
        """Results arrived: remake the batch in the background, so the next ones use them."""
        self._request(store, study_id, urgent=False)

    def forget(self, store: Store, study_id: int) -> None:
        """The study was deleted: drop everything kept for it (its batch, pace and designer,
        here and in the designer process, and a pending refresh), so nothing outlives it. (Ids
        are never reused, migration 0006; a batch or designer is also checked against the
        study's creation time, for a server that shares its database with others.)"""
        key = (store.db.url, study_id)
        with self._lock:
            self._batches.pop(key, None)
            self._paces.pop(key, None)
            self._computing.pop(key, None)
        self.forget_designers(study_id)
        if self._refresher is not None:
            self._refresher.forget(store, study_id)
        if self._pool is not None:
            self._pool.forget(study_id)

    def _request(self, store: Store, study_id: int, *, urgent: bool) -> None:
        if self._refresher is None:
            return
        now = time.monotonic()
        with self._lock:
            pace = self._pace((store.db.url, study_id))
            if not urgent and (pace.exhausted or not pace.uses_history):
                return  # a lease that finds none (max_trials was raised) asks urgently
            due = now if urgent else pace.next_refresh()
        self._refresher.request(store, study_id, due)

    def _pace(self, key: _Key) -> _Pace:
        """The study's pace, made on first use (the caller holds the lock)."""
        pace = self._paces.get(key)
        if pace is None:
            pace = self._paces[key] = _Pace()
            if len(self._paces) > _MAX_CACHED:
                self._paces.popitem(last=False)
        self._paces.move_to_end(key)
        return pace

    def warm_up(self) -> None:
        """Pay the designers' one-time costs at start, not in a study's first lease: scipy's
        samplers and optimizers are imported here, in this thread, before the server answers
        (over a second on this machine; a fresh study's quasi-random start is made in this
        process), and the designer child starts on a thread of its own."""
        _warm_up()
        if self._pool is not None:  # its own thread: the refresher must not wait for the child
            threading.Thread(target=self._pool.warm_up, name="autorl-warm-up", daemon=True).start()

    def close(self) -> None:
        # The pool first: a batch being made then ends with ServerClosing, not a new child.
        if self._pool is not None:
            self._pool.close()
        if self._refresher is not None:
            self._refresher.stop()

    # --- computing -----------------------------------------------------------------------------

    def _compute(self, key: _Key, snap: Snapshot, start: float) -> None:
        """Make the batch from `snap` (read at `start`: a batch's cost includes its read)."""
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
        with self._lock:
            pace = self._pace(key)
            ahead = ahead_for(study, rate=pace.rate(time.monotonic()), compute_s=pace.compute_s)
            count = min(max(ahead, pace.wanted), study.max_trials - study.num_trials)
            pace.wanted = 0
            pace.exhausted = count <= 0
        items = self.suggest(snap, count) if count > 0 else []
        end = time.monotonic()
        batch = _Batch(_design(study), study.num_trials, len(snap.completed), items)
        log.debug(
            "study %d: %d suggestions from trial %d on, %d results, in %.0f ms",
            study.id,
            count,
            study.num_trials,
            len(snap.completed),
            (end - start) * 1000,
        )
        with self._lock:
            pace.compute_s, pace.computed_at = end - start, end
            current = self._batches.get(key)
            # A batch made from an older snapshot never replaces a newer one of the same study;
            # one of another study (an id a deleted study had) always goes.
            if current is None or current.design != batch.design or current.base <= batch.base:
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
            # Below two feasible results a GP designer only continues its quasi-random start:
            # cheap, so made here, and a fresh server's first leases never wait for the child.
            # (Counted up to two: a count of the whole history grew with the study.)
            feasible = len(list(islice((o for o in snap.completed if o.value is not None), 2)))
            with self._lock:
                slow = (study.id, *_design(study)) in self._too_slow
            if slow:
                raise DesignerTooSlow("it passed the time limit before")
            if self._pool is not None and study.algorithm != "random" and feasible >= 2:
                out, stats = self._pool.suggest(snap, count)
                designer.stats.fits, designer.stats.fit_failures = stats
            else:
                out = _run(designer, snap, count)
        except ServerClosing:
            raise
        except Exception as exc:
            key = (study.id, *_design(study))
            with self._lock:
                self.designer_errors += 1
                new = key not in self._too_slow
                if isinstance(exc, DesignerTooSlow):
                    self._too_slow.add(key)
            if not isinstance(exc, DesignerTooSlow):
                log.exception(
                    "designer %s failed on study %d; suggesting at random",
                    study.algorithm,
                    study.id,
                )
            elif new:
                log.warning(
                    "designer %s on study %d: %s; its suggestions are random from now on",
                    study.algorithm,
                    study.id,
                    exc,
                )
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

    def forget_designers(self, study_id: int) -> None:
        with self._lock:
            for key in [k for k in self._designers if k[0] == study_id]:
                del self._designers[key]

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
    `Suggester._designer`), fed snapshots by pickle. A child that died (killed for memory,
    say) is replaced on the next call: the study keeps its GP, not random points from then on."""

    def __init__(self, timeout_s: float = DESIGNER_TIMEOUT_S) -> None:
        self._lock = threading.Lock()
        self._closed = False
        self.timeout_s = timeout_s
        self._executor = self._start()

    @staticmethod
    def _start() -> Any:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        return ProcessPoolExecutor(
            max_workers=1,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=_child_init,
        )

    def suggest(self, snap: Snapshot, count: int) -> tuple[list[dict[str, Any]], tuple[int, int]]:
        from concurrent.futures.process import BrokenProcessPool

        executor = self._executor
        try:
            return self._call(executor, snap, count)
        except BrokenProcessPool as exc:
            with self._lock:
                if self._closed:
                    raise ServerClosing from exc
                if self._executor is executor:  # nobody replaced it yet
                    log.warning("the designer process died; starting a new one")
                    self._executor = self._start()
                executor = self._executor
            return self._call(executor, snap, count)

    def _call(
        self, executor: Any, snap: Snapshot, count: int
    ) -> tuple[list[dict[str, Any]], tuple[int, int]]:
        """One batch in the child. Errors of the designer itself pass through as they are."""
        from concurrent.futures import BrokenExecutor, CancelledError

        try:
            future = executor.submit(_child_suggest, snap, count)
        except BrokenExecutor:  # a RuntimeError too: the child died, see suggest
            raise
        except RuntimeError as exc:  # "cannot schedule new futures after shutdown"
            raise ServerClosing from exc
        try:
            return future.result(timeout=self.timeout_s)
        except CancelledError as exc:  # cancelled by close()
            raise ServerClosing from exc
        except TimeoutError as exc:
            self._replace(executor)
            raise DesignerTooSlow(f"one batch took over {self.timeout_s:g} s") from exc

    def _replace(self, executor: Any) -> None:
        """End the child that is stuck on a batch and start another for the studies after it
        (the stuck one would otherwise run to its end, with everyone's batches queued)."""
        with self._lock:
            if self._closed or self._executor is not executor:
                return
            self._executor = self._start()
        # The executor keeps its processes in a private dict; terminating them is the only way
        # to end a call under way (shutdown waits for it).
        for proc in list(getattr(executor, "_processes", {}).values()):
            proc.terminate()
        executor.shutdown(wait=False, cancel_futures=True)

    def forget(self, study_id: int) -> None:
        """Drop the study's designer in the child (not waited for: it only frees memory)."""
        with contextlib.suppress(RuntimeError):  # shut down, or broken: nothing is kept there
            self._executor.submit(_child_forget, study_id)

    def warm_up(self) -> None:
        try:
            self._executor.submit(_warm_up).result()
        except Exception:  # shut down meanwhile: the next suggestion starts the child again
            log.debug("designer process warm-up failed", exc_info=True)

    def close(self) -> None:
        with self._lock:
            self._closed = True
            executor = self._executor
        # Waits for the batch being made, if any (a second or two): a child left running would
        # leave its queue's semaphores behind (a warning at exit) and work for nobody.
        executor.shutdown(wait=True, cancel_futures=True)


_child: Suggester | None = None


def one_blas_thread() -> None:
    """Pin every BLAS this process uses to one thread. The GP's small linear algebra is fastest
    on one (p50 8.5 ms against 66 ms with two at 100 trials, bench/suggest.py), and requests
    run in parallel threads anyway. scipy brings an OpenBLAS of its own, loaded on the first
    import of scipy.linalg: it is imported first, or a limit set before would miss it and its
    two threads spin on one thread's work (twice the CPU for the same wall time, measured on a
    batch of 100 suggestions at 1000 trials)."""
    import scipy.linalg
    import scipy.optimize  # noqa: F401
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=1)


def _child_init() -> None:
    global _child
    # Ctrl-C at a terminal, or SIGTERM to the server's process group, reaches this process too:
    # the server decides when it ends (it shuts the pool down), so that a batch being made then
    # is not cut off with a traceback in the server's log.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    one_blas_thread()
    _child = Suggester(background=False)


def _child_suggest(snap: Snapshot, count: int) -> tuple[list[dict[str, Any]], tuple[int, int]]:
    assert _child is not None
    designer = _child._designer(snap.definition)
    out = _run(designer, snap, count)
    return out, (designer.stats.fits, designer.stats.fit_failures)


def _child_forget(study_id: int) -> None:
    if _child is not None:
        _child.forget_designers(study_id)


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
    """A few threads that remake the batches of studies asked for, each once however often it
    was asked since (a hundred completions in a burst cost one computation, on fresh data),
    the one due first first: a study whose batch runs low at once, one whose results arrived
    when its last computation has been paid for (`_Pace.next_refresh`). More than one thread,
    never two on one study: a study whose batch takes long (a GP in the designer process)
    holds one thread, and the others go on making other studies' batches."""

    THREADS = 3

    def __init__(self, suggester: Suggester) -> None:
        self._suggester = suggester
        # (store id, study id) -> the store, and when the batch is due (monotonic)
        self._wanted: dict[tuple[int, int], tuple[Store, float]] = {}
        self._busy: set[tuple[int, int]] = set()  # studies a thread is making a batch for
        self._cond = threading.Condition()
        self._stopped = False
        self._threads: list[threading.Thread] = []

    def request(self, store: Store, study_id: int, due: float) -> None:
        with self._cond:
            if self._stopped:
                return
            key = (id(store), study_id)
            if key in self._wanted:
                due = min(due, self._wanted[key][1])
            self._wanted[key] = (store, due)
            if len(self._threads) < min(self.THREADS, len(self._wanted) + len(self._busy)):
                thread = threading.Thread(target=self._run, name="autorl-suggestions", daemon=True)
                self._threads.append(thread)
                thread.start()
            self._cond.notify()

    def forget(self, store: Store, study_id: int) -> None:
        with self._cond:
            self._wanted.pop((id(store), study_id), None)

    def stop(self) -> None:
        with self._cond:
            self._stopped = True
            self._cond.notify_all()
        for thread in self._threads:
            thread.join(timeout=10)

    def _next(self) -> tuple[Store, int, tuple[int, int]] | None:
        """The study due first that no other thread is on, once it is due; None when stopped."""
        with self._cond:
            while not self._stopped:
                free = [k for k in self._wanted if k not in self._busy]
                if free:
                    key = min(free, key=lambda k: self._wanted[k][1])
                    store, due = self._wanted[key]
                    wait = due - time.monotonic()
                    if wait <= 0:
                        del self._wanted[key]
                        self._busy.add(key)
                        return store, key[1], key
                    self._cond.wait(wait)
                else:
                    self._cond.wait()
            return None

    def _run(self) -> None:
        while (job := self._next()) is not None:
            store, study_id, key = job
            try:
                self._suggester.make(store, study_id)
            except (NotFoundError, ServerClosing):
                pass  # deleted meanwhile, or the server is shutting down
            except Exception:  # the database is away, say: waiting leases try again
                log.warning("background suggestions for study %d failed", study_id, exc_info=True)
            finally:
                with self._cond:
                    self._busy.discard(key)
                    self._cond.notify_all()  # a request for it may have come meanwhile
