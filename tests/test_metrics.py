"""GET /metrics: Prometheus's text format from a live server, with the token when it has one."""

from __future__ import annotations

import time

import httpx
from prometheus_client.parser import text_string_to_metric_families

from autorl.client import Client
from helpers import server_process

TOKEN = "t" * 24


def _samples(text: str) -> dict[tuple[str, tuple[tuple[str, str], ...]], float]:
    return {
        (s.name, tuple(sorted(s.labels.items()))): s.value
        for family in text_string_to_metric_families(text)
        for s in family.samples
    }


def test_metrics_count_requests_trials_and_expired_leases(db_url: str) -> None:
    with server_process(db_url, token=TOKEN, lease_seconds=0.5) as url:
        assert httpx.get(f"{url}/metrics").status_code == 401
        with Client(url, token=TOKEN) as c:
            study = c.create_study(
                {
                    "name": "m",
                    "algorithm": "random",
                    "parameters": [{"name": "x", "type": "float", "min": 0, "max": 1}],
                    "max_trials": 3,
                    "parallel_trials": 1,
                }
            )
            (a,) = c.suggest(study.id, "w1")
            c.complete(a.id, "w1", {"fitness": 1.0})
            (b,) = c.suggest(study.id, "w1")
            time.sleep(0.7)  # b's lease expires; the next lease requeues and retakes it
            (again,) = c.suggest(study.id, "w2")
            assert again.id == b.id
            c.get_trial(a.id)
        r = httpx.get(f"{url}/metrics", headers={"Authorization": f"Bearer {TOKEN}"})
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/plain")
    got = _samples(r.text)
    assert got[("autorl_trials", (("state", "completed"),))] == 1
    assert got[("autorl_trials", (("state", "active"),))] == 1
    assert got[("autorl_leases_expired_total", ())] == 1
    assert got[("autorl_workers_seen", ())] == 2
    route = "/api/v1/studies/{study_id}/suggest"
    key = ("method", "POST"), ("route", route), ("status", "200")
    assert got[("autorl_http_requests_total", key)] == 3
    trial_route = (("method", "GET"), ("route", "/api/v1/trials/{trial_id}"), ("status", "200"))
    assert got[("autorl_http_requests_total", trial_route)] == 1
    count = ("autorl_http_request_duration_seconds_count", (("method", "POST"), ("route", route)))
    assert got[count] == 3
    assert got[("autorl_suggestions_total", ())] >= 1
    # One after the other, no lease waited for another: each took its own transaction.
    attempts = got[("autorl_lease_attempts_total", ())]
    assert attempts >= 3 and got[("autorl_lease_transactions_total", ())] == attempts
