"""The dashboard and the API docs pages, in a real headless Chromium against a live server.

The browser is Debian's chromium (scripts/test.sh installs it) driven by Playwright; studies are
made with the SDK and trials finished through the API, as a worker would (no training needed).
Set AUTORL_SCREENSHOTS=docs/screenshots to save a screenshot of each page there.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from pathlib import Path
from typing import Any
from urllib.parse import parse_qs, urlsplit

import httpx
import pytest
from test_checkpoint_store import checkpoint

from autorl.client import Client
from helpers import server_process

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
TOKEN = "a-dashboard-test-token-0123456789"
POLL = "?poll_ms=300"  # the page refreshes this often in the tests (5 s by default)
RL_CONFIG = {"task": "Hopper-v5", "algorithm": "sac", "objective": "task", "search": "reward"}
REWARD_PARAMS = [
    {"name": "w_forward", "type": "float", "min": 0.0, "max": 2.0},
    {"name": "w_ctrl", "type": "float", "min": 0.001, "max": 1.0, "scale": "log"},
    {"name": "w_alive", "type": "float", "min": 0.0, "max": 2.0},
]
SHOTS = os.environ.get("AUTORL_SCREENSHOTS")


def _fitness(params: dict[str, Any]) -> float:
    return round(3.0 * params["w_forward"] - math.log10(params["w_ctrl"]) + params["w_alive"], 4)


def _curve(c: Client, trial_id: int, worker: str, final: float, points: int) -> None:
    for i in range(1, points + 1):
        f = final * i / points
        metrics = {"fitness": f, "task_objective_mean": f, "standard_return_mean": 100 * f}
        c.add_measurement(trial_id, worker, 1000 * i, metrics)


def _finish(c: Client, trial: Any, worker: str) -> None:
    f = _fitness(trial.parameters)
    _curve(c, trial.id, worker, f, 4)
    c.upload_artifact(trial.id, worker, b"policy-bytes")  # before: a finished trial's is fixed
    metrics = {
        "fitness": f,
        "task_objective_mean": f,
        "task_objective_std": 0.1,
        "standard_return_mean": 100 * f,
        "episode_length_mean": 1000.0,
    }
    c.complete(trial.id, worker, metrics)


def make_reward_study(c: Client, name: str, *, completed: int, active: int) -> int:
    """A running reward study: `completed` finished trials, one infeasible, `active` running."""
    study = c.create_study(
        {
            "name": name,
            "algorithm": "random",
            "max_trials": completed + active + 4,
            "parallel_trials": 4,
            "parameters": REWARD_PARAMS,
            "config": RL_CONFIG,
        }
    )
    done = 0
    while done < completed:
        for t in c.suggest(study.id, "worker-a", min(4, completed - done)):
            _finish(c, t, "worker-a")
            done += 1
    (bad,) = c.suggest(study.id, "worker-b", 1)
    c.complete(bad.id, "worker-b", infeasible_reason="diverged: NaN in the critic loss")
    for t in c.suggest(study.id, "worker-b", active):
        _curve(c, t.id, "worker-b", _fitness(t.parameters) / 2, 2)
    return study.id


def populate(url: str, token: str | None = None) -> dict[str, int]:
    """The studies the browser tests look at; returns their ids by name."""
    ids: dict[str, int] = {}
    with Client(url, token=token) as c:
        ids["hopper-reward"] = make_reward_study(c, "hopper-reward", completed=10, active=2)
        assert c.get_study(ids["hopper-reward"]).best_trial is not None
        arms = {
            "ht": [],
            "hp": [{"name": "learning_rate", "type": "float", "min": 1e-5, "max": 1e-2}],
            "autorl": REWARD_PARAMS,
        }
        for arm, params in arms.items():
            config = {**RL_CONFIG, "experiment": {"name": "demo", "arm": arm}}
            s = c.create_study(
                {
                    "name": f"demo-{arm}",
                    "algorithm": "random",
                    "max_trials": 3,
                    "parameters": params,
                    "config": config,
                }
            )
            ids[f"demo-{arm}"] = s.id
            for t in c.suggest(s.id, "worker-c", 2):
                c.complete(t.id, "worker-c", {"fitness": 1.5 + 0.1 * t.number})
    return ids


# --- the API additions the page relies on (both backends) -----------------------------------


def test_updated_since_returns_open_and_recent_trials(server: str) -> None:
    with Client(server) as c:
        sid = make_reward_study(c, "since", completed=3, active=2)
    url = f"{server}/api/v1/studies/{sid}/trials"
    future = (datetime.now(UTC) + timedelta(hours=1)).isoformat()
    past = (datetime.now(UTC) - timedelta(hours=1)).isoformat()
    later = httpx.get(url, params={"updated_since": future}).json()
    assert {t["state"] for t in later["trials"]} == {"active"}
    assert later["total"] == 2
    everything = httpx.get(url, params={"updated_since": past}).json()
    assert everything["total"] == 6
    # A time without an offset is UTC, not a server error.
    naive = httpx.get(url, params={"updated_since": "2000-01-01T00:00:00"})
    assert naive.status_code == 200 and naive.json()["total"] == 6
    bad = httpx.get(url, params={"updated_since": "yesterday"})
    assert bad.status_code == 422 and bad.json()["code"]
    both = httpx.get(url, params={"updated_since": past, "state": "active"})
    assert both.status_code == 422 and "not both" in both.json()["detail"]


def test_measurements_page_by_id(server: str) -> None:
    with Client(server) as c:
        sid = make_reward_study(c, "points", completed=2, active=1)  # 4 + 4 + 2 points
    url = f"{server}/api/v1/studies/{sid}/measurements"
    first = httpx.get(url, params={"limit": 6}).json()
    assert len(first["measurements"]) == 6 and first["more"] is True
    rest = httpx.get(url, params={"after_id": first["last_id"], "limit": 6}).json()
    assert len(rest["measurements"]) == 4 and rest["more"] is False
    ids = [m["id"] for m in first["measurements"] + rest["measurements"]]
    assert ids == sorted(set(ids))
    empty = httpx.get(url, params={"after_id": rest["last_id"]}).json()
    assert empty == {"measurements": [], "last_id": rest["last_id"], "more": False}
    assert httpx.get(f"{server}/api/v1/studies/999/measurements").status_code == 404
    assert httpx.get(url, params={"after_id": -1}).status_code == 422


def test_workers_and_throughput(server: str) -> None:
    with Client(server) as c:
        sid = make_reward_study(c, "busy", completed=3, active=1)
    workers = httpx.get(f"{server}/api/v1/workers").json()["workers"]
    by_id = {w["id"]: w for w in workers}
    assert by_id["worker-a"]["completed_total"] == 3
    assert by_id["worker-a"]["completed_last_hour"] == 3
    assert by_id["worker-a"]["last_error"] is None
    b = by_id["worker-b"]
    assert b["study_id"] == sid and b["trial_id"] is not None  # it runs the active trial
    assert b["last_error"]["state"] == "infeasible"
    assert "diverged" in b["last_error"]["reason"]
    rates = httpx.get(f"{server}/api/v1/throughput").json()
    (mine,) = [r for r in rates["studies"] if r["study_id"] == sid]
    assert mine["finished_in_window"] == 4 and mine["per_hour"] > 0
    assert httpx.get(f"{server}/api/v1/throughput", params={"window_seconds": 0}).status_code == 422


# --- the browser ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    if not Path(CHROMIUM).exists():
        if os.environ.get("CI"):
            raise RuntimeError(f"{CHROMIUM} is missing; scripts/test.sh installs it")
        pytest.skip(f"{CHROMIUM} is not installed (apt-get install chromium)")
    from playwright.sync_api import sync_playwright

    # launch() gives the browser a fresh, throw-away profile (user-data-dir) of its own.
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture(scope="module")
def site(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, dict[str, int]]]:
    """A live server on SQLite with the studies of `populate`."""
    db = tmp_path_factory.mktemp("dashboard") / "autorl.db"
    with server_process(f"sqlite:///{db}") as url:
        yield url, populate(url)


class Page:
    """A fresh browser tab that records console errors, page errors and every request."""

    def __init__(self, browser: Any, url: str, **context: Any) -> None:
        self.context = browser.new_context(**context)
        self.page = self.context.new_page()
        self.errors: list[str] = []
        self.requests: list[str] = []

        def console(m: Any) -> None:
            if m.type == "error":
                self.errors.append(f"console: {m.text}")

        self.page.on("console", console)
        self.page.on("pageerror", lambda e: self.errors.append(f"page: {e}"))
        self.page.on("request", lambda r: self.requests.append(r.url))
        self.url = url

    def open(self, route: str) -> Any:
        self.page.goto(f"{self.url}/{POLL}{route}")
        self.page.wait_for_selector("#live.ok")
        return self.page

    def count(self, chart: str, dataset: int = 0) -> int:
        return int(
            self.page.evaluate(
                f"() => Chart.getChart('{chart}').data.datasets[{dataset}].data.length"
            )
        )

    def shot(self, name: str) -> None:
        if SHOTS:
            Path(SHOTS).mkdir(parents=True, exist_ok=True)
            self.page.screenshot(path=str(Path(SHOTS) / f"{name}.png"), full_page=True)

    def close(self) -> None:
        self.context.close()


@pytest.fixture
def tab(browser: Any, site: tuple[str, dict[str, int]]) -> Iterator[Page]:
    page = Page(browser, site[0], viewport={"width": 1280, "height": 900})
    yield page
    page.close()
    assert page.errors == []


def test_studies_page_groups_the_arms(tab: Page, site: tuple[str, dict[str, int]]) -> None:
    page = tab.open("#/")
    rows = page.locator("#studies tbody tr[data-study-id]")
    assert rows.count() == 4
    assert page.locator("#studies tr.group").all_inner_texts() == ["experiment demo"]
    arms = page.locator("#studies .arm").all_inner_texts()
    assert arms == ["HT", "HP", "AutoRL"]
    reward = page.locator(f"tr[data-study-id='{site[1]['hopper-reward']}']")
    assert " m" in reward.locator("td").nth(3).inner_text()  # the distance objective, in metres
    assert "10/16 finished" not in reward.inner_text()  # 11 finished: 10 completed + 1 infeasible
    assert "11/16 finished" in reward.inner_text()
    tab.shot("studies")
    reward.locator("a").click()  # to the study's page, and on to a trial's, without a reload
    page.wait_for_selector("#trials tbody tr")
    page.locator("#trials tbody tr a").first.click()
    page.wait_for_selector("#params tr")


def test_study_page_charts_and_table(tab: Page, site: tuple[str, dict[str, int]]) -> None:
    page = tab.open(f"#/studies/{site[1]['hopper-reward']}")
    page.wait_for_selector("#trials tbody tr")
    assert tab.count("chart-history") == 10  # one point per completed trial
    assert tab.count("chart-history", 1) == 10  # the best-so-far line
    datasets = page.evaluate("() => Chart.getChart('chart-curves').data.datasets.length")
    assert datasets == 12  # 10 completed + 2 running trials with points
    points = page.evaluate(
        "() => Chart.getChart('chart-curves').data.datasets.reduce((n, d) => n + d.data.length, 0)"
    )
    assert points == 10 * 4 + 2 * 2
    assert tab.count("chart-params") == 10
    # Every point inside the axes (a scale fitted to part of the data would hide the rest).
    outside = page.evaluate(
        """() => { const c = Chart.getChart('chart-params');
        return c.data.datasets[0].data.filter((p) => p.x < c.scales.x.min || p.x > c.scales.x.max
          || p.y < c.scales.y.min || p.y > c.scales.y.max).length; }"""
    )
    assert outside == 0
    assert page.evaluate("() => Chart.getChart('chart-importance').data.labels.length") == 3
    assert page.locator("#trials tbody tr").count() == 13
    page.select_option("#state-filter", "completed")
    assert page.locator("#trials tbody tr").count() == 10
    page.select_option("#state-filter", "")
    page.fill("#text-filter", "worker-b")
    assert page.locator("#trials tbody tr").count() == 3
    page.fill("#text-filter", "")
    page.click("#trials th[data-key='value']")  # ascending, empty values last
    values = [
        float(v.split()[0])
        for v in page.locator("#trials tbody tr td:nth-child(6)").all_inner_texts()[:10]
    ]
    assert values == sorted(values)
    page.click("#trials th[data-key='value']")
    values = [
        float(v.split()[0])
        for v in page.locator("#trials tbody tr td:nth-child(6)").all_inner_texts()[:10]
    ]
    assert values == sorted(values, reverse=True)
    tab.shot("study")


class Population:
    """A population (PBT) study whose members report through the API as workers would: real
    checkpoint containers and curve points, so the server makes its real decisions."""

    WORKER = "pbt-worker"

    def __init__(self, c: Client) -> None:
        self.c = c
        self.id = c.create_study(
            {
                "name": "pbt-hopper",
                "algorithm": "random",
                "max_trials": 5,
                "parallel_trials": 5,
                "parameters": REWARD_PARAMS,
                "config": RL_CONFIG,
                "population": {"rule": "pbt", "interval": 100},
            }
        ).id
        self.members = sorted(c.suggest(self.id, self.WORKER, 5), key=lambda t: t.number)

    def report(self, member: int, step: int, fitness: float) -> str | None:
        """Member number `member` takes a checkpoint and posts a point: the decision's action."""
        t = self.members[member]
        self.c.upload_checkpoint(t.id, self.WORKER, step, checkpoint(self.id, t.id, step))
        decision = self.c.add_measurement(t.id, self.WORKER, step, {"fitness": fitness}).decision
        return None if decision is None else decision.action


def theta_data(page: Any, param: int) -> dict[str, list[list[float]]]:
    """The schedule chart of parameter `param`: each member's (step, value) points by label."""
    return dict(
        page.evaluate(
            f"""() => Chart.getChart('chart-theta-{param}').data.datasets
            .map((d) => [d.label, d.data.map((p) => [p.x, p.y])])"""
        )
    )


def points(*xy: tuple[float, float]) -> list[Any]:
    return [pytest.approx(list(p)) for p in xy]


def lineage_rows(page: Any) -> list[list[int]]:
    """The lineage table's segments: [member's trial id, from step, to step], oldest first."""
    return list(
        page.eval_on_selector_all(
            "#lineage tbody tr",
            "(rows) => rows.map((r) => [r.dataset.trialId, r.dataset.from, r.dataset.to]"
            ".map(Number))",
        )
    )


def test_population_study_shows_schedules_and_lineage(
    tab: Page, site: tuple[str, dict[str, int]]
) -> None:
    with Client(site[0]) as c:
        pop = Population(c)
        m = pop.members
        # Step 100, the worst first: nobody is below the one reporting, so all continue.
        assert [pop.report(i, 100, f) for i, f in ((3, 1.0), (2, 2.0), (1, 3.0), (0, 4.0))] == [
            "continue"
        ] * 4
        # Step 200: member 3 is still the worst and copies member 0's checkpoint of step 100.
        assert pop.report(3, 200, 1.5) == "exploit"
        assert [pop.report(i, 200, f) for i, f in ((0, 4.5), (1, 3.0), (2, 2.0))] == [
            "continue"
        ] * 3
        # Step 300: member 3 leads; member 0, now the worst, copies its checkpoint of step 300.
        assert pop.report(3, 300, 9.0) == "continue"
        assert pop.report(0, 300, 1.0) == "exploit"
        # Member 4 has reported once, before its first decision is due.
        c.add_measurement(m[4].id, pop.WORKER, 50, {"fitness": 2.5})
        events = c.population_history(pop.id).events
        exploits = [
            (e.trial_id, e.step, e.source_trial_id, e.source_step)
            for e in events
            if e.action == "exploit"
        ]
        assert exploits == [(m[3].id, 200, m[0].id, 100), (m[0].id, 300, m[3].id, 300)]

        page = tab.open(f"#/studies/{pop.id}")
        page.wait_for_selector("#lineage tbody tr")
        # One schedule chart per parameter, one line per member.
        assert page.locator("#population canvas").count() == len(REWARD_PARAMS)
        first = {e.trial_id: e for e in reversed(events)}  # each member's first decision
        explored = next(e for e in events if e.trial_id == m[3].id and e.action == "exploit")
        for i, p in enumerate(REWARD_PARAMS):
            lines = theta_data(page, i)
            assert sorted(lines) == [f"trial {t.number}" for t in m]
            name = str(p["name"])
            start = first[m[3].id].parameters_before[name]
            after = explored.parameters[name]
            assert lines[f"trial {m[3].number}"] == points(
                (0, start), (100, start), (200, after), (300, after)
            )
            # Member 2 never exploited: flat at its first θ, out to its last report.
            flat = m[2].parameters[name]
            assert lines[f"trial {m[2].number}"] == points((0, flat), (100, flat), (200, flat))
            # Member 4, with no decision yet: flat at its trial's parameters up to its point's step.
            assert lines[f"trial {m[4].number}"] == points(
                (0, m[4].parameters[name]), (50, m[4].parameters[name])
            )
        # No member has completed: the best latest fitness is member 3's, whose network member 0
        # trained up to step 100 (the checkpoint member 3 copied at its step 200).
        assert lineage_rows(page) == [[m[0].id, 0, 100], [m[3].id, 200, 300]]
        member_cells = page.locator("#lineage tbody tr td:first-child").all_inner_texts()
        assert member_cells == [f"trial {m[0].number}", f"trial {m[3].number}"]
        assert page.locator("#lineage a").first.get_attribute("href") == f"#/trials/{m[0].id}"
        assert page.locator("#exploit-count").inner_text() == "2 exploits"
        assert page.locator("#exploits tbody tr").all_inner_texts()[0].split("\t")[:3] == [
            "200",
            f"trial {m[3].number} ← trial {m[0].number}",
            "100",
        ]
        tab.shot("population")

        # Live: member 0 goes on from member 3's network and finishes best; the page follows.
        page.evaluate("() => { window.notReloaded = true; }")
        assert pop.report(0, 400, 10.0) == "continue"
        for i, f in ((0, 10.0), (1, 3.0), (2, 2.0), (3, 9.0), (4, 2.5)):
            c.complete(m[i].id, pop.WORKER, {"fitness": f})
        # Member 0's report at 400 makes it the best by fitness before its completion does.
        page.wait_for_selector("#lineage-note:has-text('the best completed trial')")
        assert lineage_rows(page) == [
            [m[0].id, 0, 100],
            [m[3].id, 200, 300],
            [m[0].id, 300, 400],
        ]
        gens = page.locator("#lineage tbody tr td:last-child").all_inner_texts()
        assert gens == ["0", "1", "1"]
        assert page.evaluate("() => window.notReloaded") is True


def test_other_studies_show_no_population(tab: Page, site: tuple[str, dict[str, int]]) -> None:
    sid = site[1]["hopper-reward"]
    page = tab.open(f"#/studies/{sid}")
    page.wait_for_selector("#trials tbody tr")
    assert page.locator("#population").count() == 0
    assert not [u for u in tab.requests if "/api/v1/studies/" in u and "/population" in u]


def test_study_page_follows_the_study_without_reload(
    tab: Page, site: tuple[str, dict[str, int]]
) -> None:
    url = site[0]
    with Client(url) as c:
        sid = make_reward_study(c, "live", completed=2, active=1)
        (running,) = c.list_trials(sid, state="active").trials
    page = tab.open(f"#/studies/{sid}")
    page.wait_for_selector(f"#trials tr[data-trial-id='{running.id}'][data-state='active']")
    assert tab.count("chart-history") == 2
    # Trial numbers 0 and 1: whole-number ticks only, no 0.2, 0.4, ...
    ticks = page.evaluate(
        "() => Chart.getChart('chart-history').scales.x.ticks.map((t) => t.value)"
    )
    assert ticks and all(float(t).is_integer() for t in ticks), ticks
    page.evaluate("() => { window.notReloaded = true; }")
    with Client(url) as c:
        c.add_measurement(running.id, "worker-b", 9000, {"fitness": 1.0})
    page.wait_for_function(
        "() => Chart.getChart('chart-curves').data.datasets"
        ".reduce((n, d) => n + d.data.length, 0) === 2 * 4 + 3"
    )
    with Client(url) as c:
        _finish(c, running, "worker-b")
    page.wait_for_selector(f"#trials tr[data-trial-id='{running.id}'][data-state='completed']")
    page.wait_for_function(
        "() => Chart.getChart('chart-history').data.datasets[0].data.length === 3"
    )
    assert page.evaluate("() => window.notReloaded") is True


def test_refreshes_read_only_what_changed(tab: Page, site: tuple[str, dict[str, int]]) -> None:
    """After the first load, no refresh reads the whole study again."""
    sid = site[1]["hopper-reward"]
    page = tab.open(f"#/studies/{sid}")
    points = f"/api/v1/studies/{sid}/measurements"
    trials = f"/api/v1/studies/{sid}/trials"
    page.wait_for_function(
        f"() => performance.getEntriesByType('resource')"
        f".filter((e) => e.name.includes('{points}')).length >= 5"
    )
    reads = [parse_qs(urlsplit(u).query) for u in tab.requests if points in u]
    assert reads[0]["after_id"] == ["0"]
    assert all(int(q["after_id"][0]) > 0 for q in reads[1:]), reads
    lists = [parse_qs(urlsplit(u).query) for u in tab.requests if trials in u]
    assert "updated_since" not in lists[0]
    assert all("updated_since" in q for q in lists[1:]), lists


def test_a_new_attempt_replaces_the_curve(browser: Any, tmp_path: Path) -> None:
    """A lease that expires hands the trial to another worker, whose attempt starts the curve
    afresh (the server drops the old points); the page must drop them too."""
    with server_process(f"sqlite:///{tmp_path / 'autorl.db'}", lease_seconds=1) as url:
        with Client(url) as c:
            sid = c.create_study(
                {
                    "name": "retry",
                    "algorithm": "random",
                    "max_trials": 2,
                    "parallel_trials": 1,
                    "parameters": REWARD_PARAMS,
                }
            ).id
            (t,) = c.suggest(sid, "worker-a", 1)
            _curve(c, t.id, "worker-a", 3.0, 3)
        tab = Page(browser, url, viewport={"width": 1280, "height": 900})
        try:
            page = tab.open(f"#/studies/{sid}")
            page.wait_for_function(
                "() => Chart.getChart('chart-curves').data.datasets.length === 1"
            )
            assert tab.count("chart-curves") == 3
            with Client(url) as c:
                while (expiry := c.get_trial(t.id).lease_expires_at) and expiry > datetime.now(UTC):
                    time.sleep(0.2)  # worker-a stopped beating: wait out its lease
                (again,) = c.suggest(sid, "worker-b", 1)
                assert again.id == t.id and again.attempt == 2
                c.add_measurement(t.id, "worker-b", 500, {"fitness": 0.5})
            page.wait_for_selector(f"#trials tr[data-trial-id='{t.id}'] td:has-text('worker-b')")
            page.wait_for_function(
                "() => Chart.getChart('chart-curves').data.datasets[0].data.length === 1"
            )
        finally:
            tab.close()
    assert tab.errors == []


def test_a_study_no_worker_can_serve_says_what_it_waits_for(browser: Any, tmp_path: Path) -> None:
    with server_process(f"sqlite:///{tmp_path / 'autorl.db'}") as url:
        with Client(url) as c:
            sid = c.create_study(
                {
                    "name": "needs-my-envs",
                    "algorithm": "random",
                    "parameters": REWARD_PARAMS,
                    "executor": "autorl-worker",
                    "requires": ["package:my_envs"],
                }
            ).id
            assert c.work("worker-without", ["autorl-worker"], capabilities=[]) is None
        tab = Page(browser, url, viewport={"width": 1280, "height": 900})
        try:
            page = tab.open("#/")
            row = page.locator(f"tr[data-study-id='{sid}']")
            note = row.locator(".waiting")
            note.wait_for()
            assert note.inner_text() == "waiting for a worker with package:my_envs"
        finally:
            tab.close()
    assert tab.errors == []


def test_trial_page(tab: Page, site: tuple[str, dict[str, int]]) -> None:
    with Client(site[0]) as c:
        best = c.get_study(site[1]["hopper-reward"]).best_trial
    assert best is not None
    page = tab.open(f"#/trials/{best.id}")
    page.wait_for_selector("#params tr")
    assert page.locator("#params tr").count() == 3
    assert page.locator("#metrics tr").count() == 5
    assert "m" in page.locator("#metrics tr", has_text="task_objective_mean").inner_text()
    assert tab.count("chart-trial-curve") == 4
    assert "worker-a" in page.locator("#lease").inner_text()
    command = page.locator("#video-command").inner_text()
    assert command == f"autorl video {best.id} --server {site[0]} --out trial-{best.id}.mp4"
    with page.expect_download() as download:
        page.click("#download-policy")
    assert Path(download.value.path()).read_bytes() == b"policy-bytes"
    assert download.value.suggested_filename == f"trial-{best.id}.zip"
    tab.shot("trial")


def test_workers_page(tab: Page, site: tuple[str, dict[str, int]]) -> None:
    with Client(site[0]) as c:
        (running,) = c.suggest(site[1]["demo-ht"], "worker-d", 1)
    page = tab.open("#/workers")
    page.wait_for_selector("tr[data-worker-id='worker-d']")
    workers = httpx.get(f"{site[0]}/api/v1/workers").json()["workers"]
    assert page.locator("#workers tbody tr").count() == len(workers) >= 4
    for w in workers:
        cells = page.locator(f"tr[data-worker-id='{w['id']}'] td").all_inner_texts()
        assert cells[3:5] == [str(w["completed_last_hour"]), str(w["completed_total"])]
    d = page.locator("tr[data-worker-id='worker-d'] td").nth(2).inner_text()
    assert d == f"trial {running.id} of demo-ht"
    assert "diverged" in page.locator("tr[data-worker-id='worker-b']").inner_text()
    tab.shot("workers")


def test_stop_a_study_with_confirmation(tab: Page, site: tuple[str, dict[str, int]]) -> None:
    with Client(site[0]) as c:
        sid = make_reward_study(c, "to-stop", completed=1, active=1)
    page = tab.open(f"#/studies/{sid}")
    page.click("#stop-study")
    page.click("#stop-cancel")
    with Client(site[0]) as c:
        assert c.get_study(sid).state == "running"
    page.click("#stop-study")
    page.click("#stop-confirm")
    page.wait_for_selector(".title-row .badge.state-stopped")
    assert page.locator("#stop-study").count() == 0
    with Client(site[0]) as c:
        assert c.get_study(sid).state == "stopped"


def test_phone_layout(browser: Any, site: tuple[str, dict[str, int]]) -> None:
    tab = Page(browser, site[0], viewport={"width": 390, "height": 844}, is_mobile=True)
    try:
        page = tab.open(f"#/studies/{site[1]['hopper-reward']}")
        page.wait_for_selector("#trials tbody tr")
        # Nothing wider than the screen but the tables, which scroll in their own box.
        width = page.evaluate("() => document.documentElement.scrollWidth")
        assert width <= 390
        tab.shot("study-phone")
    finally:
        tab.close()
    assert tab.errors == []


def test_docs_pages_load_only_local_assets(tab: Page) -> None:
    page = tab.page
    page.goto(f"{tab.url}/docs")
    page.wait_for_selector(".swagger-ui .info .title")
    assert "autorl" in page.locator(".swagger-ui .info .title").inner_text()
    page.goto(f"{tab.url}/redoc")
    page.wait_for_selector("redoc h1, [role='main'] h1")
    outside = [r for r in tab.requests if not r.startswith((tab.url, "data:", "blob:"))]
    assert outside == []


def test_token_form(browser: Any, tmp_path: Path) -> None:
    with server_process(f"sqlite:///{tmp_path / 'autorl.db'}", token=TOKEN) as url:
        populate(url, token=TOKEN)
        tab = Page(browser, url, viewport={"width": 1280, "height": 900})
        try:
            page = tab.page
            page.goto(f"{url}/{POLL}#/")
            page.wait_for_selector("#token-form")
            page.fill("#token", "not-the-token-but-long-enough")
            page.click("#token-form button[type='submit']")
            page.wait_for_selector("#token-error:has-text('Wrong token')")
            assert page.evaluate("() => sessionStorage.length") == 0
            tab.shot("token")
            page.fill("#token", TOKEN)
            page.click("#token-form button[type='submit']")
            page.wait_for_selector("#studies tbody tr[data-study-id]")
            assert page.locator("#studies tbody tr[data-study-id]").count() == 4
            assert page.evaluate("() => document.cookie") == ""
            assert page.locator("#forget").is_visible()
            assert all(TOKEN not in r for r in tab.requests)
            assert TOKEN not in page.url
            # The token stays for the tab: a reload does not ask again.
            page.reload()
            page.wait_for_selector("#studies tbody tr[data-study-id]")
        finally:
            tab.close()
    # The refused token's 401 is the only error the browser may log.
    assert all("401" in e for e in tab.errors), tab.errors
