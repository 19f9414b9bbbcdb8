"""Glue between the store and the pure designers: one designer per study, kept warm between calls
so a GP designer can reuse its fitted hyperparameters and factorizations, plus the figures the
status endpoint reports (latency percentiles, GP fits and their failures)."""

from __future__ import annotations

import logging
import threading
import time
from collections import OrderedDict, deque
from typing import Any

import numpy as np

from .designers.base import Designer, Observation, make_designer
from .store import StudyDefinition

log = logging.getLogger(__name__)

_MAX_CACHED_DESIGNERS = 256
_LATENCY_WINDOW = 1000


class Suggester:
    """Callable as the store's SuggestFn. Thread-safe; one per server process."""

    def __init__(self) -> None:
        self._designers: OrderedDict[tuple[Any, ...], Designer] = OrderedDict()
        self._lock = threading.Lock()
        self._latencies_ms: deque[float] = deque(maxlen=_LATENCY_WINDOW)
        self.calls = 0
        self.designer_errors = 0

    def __call__(
        self,
        study: StudyDefinition,
        completed: list[Observation],
        pending: list[dict[str, Any]],
        count: int,
    ) -> list[dict[str, Any]]:
        start = time.perf_counter()
        designer = self._designer(study)
        # The generator is a function of the study's seed and of how many trials it holds, so the
        # same history gives the same suggestions, in this process or any other.
        rng = np.random.default_rng([study.seed, study.num_trials])
        try:
            out = designer.suggest(completed, pending, count, rng)
        except Exception:
            # A broken model must not stop a hundred workers: hand out random points, count it
            # (the status endpoint shows it) and log the traceback for whoever fixes it.
            log.exception(
                "designer %s failed on study %d; suggesting at random", study.algorithm, study.id
            )
            with self._lock:
                self.designer_errors += 1
            fallback = make_designer(
                "random", study.space, goal="maximize", parallel_trials=1, seed=study.seed
            )
            out = fallback.suggest(completed, pending, count, rng)
        with self._lock:
            self._latencies_ms.append((time.perf_counter() - start) * 1000)
            self.calls += 1
        return out

    def _designer(self, study: StudyDefinition) -> Designer:
        # The key holds everything the designer is built from, so an edited study gets a new one.
        key = (
            study.id,
            study.algorithm,
            study.goal,
            study.parallel_trials,
            study.seed,
            study.space,
        )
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
                if len(self._designers) > _MAX_CACHED_DESIGNERS:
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
