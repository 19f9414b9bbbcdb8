"""Prometheus metrics at GET /metrics (prometheus-client, its text exposition format).

Per server process: requests and their latencies by route template and status, suggestion
(batch) computation times, leases that found no suggestion ready, lease attempts and the
transactions they took. From the database, at scrape
time, so they are the same whichever process is scraped: trials by state, leases expired,
workers seen recently. With `--workers N` each process keeps its own request figures; scrape
each, or read the database figures from any one.

Every metric has its own registry per app (never the library's global one), so several apps in
one process (the tests) do not mix their figures.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from typing import TYPE_CHECKING

from prometheus_client import CollectorRegistry, Counter, Histogram, generate_latest
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily
from prometheus_client.registry import Collector
from starlette.routing import compile_path
from starlette.types import ASGIApp, Message, Receive, Scope, Send

if TYPE_CHECKING:
    from .store import Store
    from .suggestions import Suggester

CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"
# Request latencies: a lease or a write is a few milliseconds; a long tail means queueing.
_REQUEST_BUCKETS = (0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0)
_SUGGEST_BUCKETS = (0.001, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0)


class Metrics:
    def __init__(self) -> None:
        self.registry = CollectorRegistry(auto_describe=True)
        self.requests = Counter(
            "autorl_http_requests",
            "HTTP requests answered, by method, route template and status",
            ["method", "route", "status"],
            registry=self.registry,
        )
        self.latency = Histogram(
            "autorl_http_request_duration_seconds",
            "Time to answer an HTTP request, by method and route template",
            ["method", "route"],
            buckets=_REQUEST_BUCKETS,
            registry=self.registry,
        )
        self.suggestion = Histogram(
            "autorl_suggestion_duration_seconds",
            "Time to make one batch of suggestions (designer and GP fit included), outside any "
            "transaction",
            ["algorithm"],
            buckets=_SUGGEST_BUCKETS,
            registry=self.registry,
        )

    def attach(self, store: Store, suggester: Suggester, *, worker_seen_seconds: float) -> None:
        self.registry.register(_ServiceCollector(store, suggester, worker_seen_seconds))
        suggester.on_suggest = lambda algorithm, s: self.suggestion.labels(algorithm).observe(s)

    def render(self) -> bytes:
        return generate_latest(self.registry)


class _ServiceCollector(Collector):
    """Read at scrape time: a few aggregate queries, never per request."""

    def __init__(self, store: Store, suggester: Suggester, worker_seen_seconds: float) -> None:
        self.store = store
        self.suggester = suggester
        self.worker_seen_seconds = worker_seen_seconds

    def collect(self) -> Iterator[GaugeMetricFamily | CounterMetricFamily]:
        figures = self.store.metrics_figures(worker_seen_seconds=self.worker_seen_seconds)
        trials = GaugeMetricFamily(
            "autorl_trials", "Trials by state, all studies", labels=["state"]
        )
        for state, n in sorted(figures.trials_by_state.items()):
            trials.add_metric([state], n)
        yield trials
        yield CounterMetricFamily(
            "autorl_leases_expired",
            "Leases that expired before their worker finished (all trials, all time)",
            value=figures.expired_leases,
        )
        yield GaugeMetricFamily(
            "autorl_workers_seen",
            "Workers that called in within the server's worker_seen_seconds",
            value=figures.workers_seen,
        )
        yield GaugeMetricFamily(
            "autorl_studies_running", "Studies in the running state", value=figures.running
        )
        s = self.suggester
        yield CounterMetricFamily(
            "autorl_suggestions", "Suggestion batches made by this process", value=s.calls
        )
        yield CounterMetricFamily(
            "autorl_suggestion_misses",
            "Leases that found no suggestion ready and waited for one to be made",
            value=s.misses,
        )
        transactions, asks = self.store.lease_combining()
        yield CounterMetricFamily(
            "autorl_lease_attempts",
            "Leases tried at one study by this process (a request may try several studies)",
            value=asks,
        )
        yield CounterMetricFamily(
            "autorl_lease_transactions",
            "Transactions those attempts took: attempts that waited for the same study's lock "
            "share one (server/combiner.py)",
            value=transactions,
        )
        yield CounterMetricFamily(
            "autorl_gp_fits",
            "GP hyperparameter fits of this process's designers",
            value=s.figures()["gp_fits"],
        )
        yield CounterMetricFamily(
            "autorl_gp_fit_failures",
            "GP fits that failed (and designers that raised; random points were used)",
            value=s.figures()["gp_fit_failures"],
        )


class MetricsMiddleware:
    """Counts and times every HTTP request by its route template (`/api/v1/trials/{trial_id}`,
    never the raw path, so ids do not blow up the label set)."""

    def __init__(self, app: ASGIApp, *, metrics: Metrics) -> None:
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        status = 500
        start = time.perf_counter()

        async def tracking_send(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, tracking_send)
        finally:
            label = _template(scope)
            method = scope["method"]
            self.metrics.latency.labels(method, label).observe(time.perf_counter() - start)
            self.metrics.requests.labels(method, label, str(status)).inc()


def _template(scope: Scope) -> str:
    """The path template the request matched (`/api/v1/trials/{trial_id}`), from the app's
    OpenAPI paths; "unmatched" for anything else, so a scan of random URLs adds no labels."""
    app = scope.get("app")
    if app is None:
        return "unmatched"
    patterns = getattr(app.state, "metric_routes", None)
    if patterns is None:
        paths = [*app.openapi()["paths"], "/metrics", "/docs", "/redoc", "/"]
        patterns = app.state.metric_routes = [(compile_path(p)[0], p) for p in paths]
    path = scope["path"]
    for regex, template in patterns:
        if regex.match(path):
            return str(template)
    return "/static/*" if path.startswith("/static/") else "unmatched"
