"""Walking the pages of a listing: `Client.iter_studies` / `iter_trials` against a real server,
with pages smaller than the listing, and `walk_pages` itself."""

from __future__ import annotations

from collections.abc import Iterator

import httpx
import pytest

from autorl.client import Client, walk_pages
from helpers import server_process

PARAMS = [{"name": "x", "type": "float", "min": 0.0, "max": 1.0}]


@pytest.fixture(scope="module")
def client(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Client]:
    url = f"sqlite:///{tmp_path_factory.mktemp('pages') / 'autorl.db'}"
    with server_process(url) as base, Client(base, retries=1, backoff=0.01) as c:
        yield c


def test_iter_studies_walks_every_page_in_id_order(client: Client) -> None:
    made = [
        client.create_study({"name": f"walk-{i}", "parameters": PARAMS, "max_trials": 5}).id
        for i in range(5)
    ]
    seen = [s.id for s in client.iter_studies(page_size=2)]
    assert seen == sorted(seen) and set(made) <= set(seen)
    assert len(seen) == client.list_studies().total
    found = client.find_study("walk-4")
    assert found is not None and found.id == made[-1]
    assert client.find_study("walk-none") is None


def test_iter_trials_walks_every_page_and_filters_by_state(client: Client) -> None:
    study = client.create_study({"name": "walk-trials", "parameters": PARAMS, "max_trials": 5})
    for i in range(5):
        client.add_trial(study.id, {"x": i / 10})
    (leased,) = client.suggest(study.id, "w-1")
    assert [t.number for t in client.iter_trials(study.id, page_size=2)] == list(range(5))
    assert [t.id for t in client.iter_trials(study.id, state="active", page_size=2)] == [leased.id]
    queued = client.all_trials(study.id, state="queued")
    assert len(queued) == 4 and leased.id not in {t.id for t in queued}


def test_list_studies_filters_on_the_server(client: Client) -> None:
    mine = client.create_study(
        {"name": "f-mine", "parameters": PARAMS, "executor": "autorl-worker"}
    )
    other = client.create_study({"name": "f-other", "parameters": PARAMS, "executor": "other"})
    client.stop_study(client.create_study({"name": "f-stopped", "parameters": PARAMS}).id)
    page = client.list_studies(state="running", executor="autorl-worker")
    assert [s.id for s in page.studies] == [mine.id] and page.total == 1
    assert other.id in {s.id for s in client.iter_studies(executor="other", page_size=1)}
    stopped = list(client.iter_studies(state="stopped"))
    assert [s.name for s in stopped] == ["f-stopped"]
    bad = httpx.get(f"{client.url}/api/v1/studies", params={"state": "done"})
    assert bad.status_code == 422 and "state" in bad.json()["detail"]


def test_walk_pages_is_lazy_and_stops_at_an_empty_page() -> None:
    items = list(range(7))
    asked: list[int] = []

    def fetch(offset: int) -> tuple[list[int], int]:
        asked.append(offset)
        return items[offset : offset + 3], len(items)

    assert next(x for x in walk_pages(fetch) if x == 1) == 1
    assert asked == [0]  # found on the first page: no second request
    asked.clear()
    assert list(walk_pages(fetch)) == items
    assert asked == [0, 3, 6]

    def shrinking(offset: int) -> tuple[list[int], int]:
        # The total still says 10, but the listing shrank: an empty page ends the walk.
        return ([1, 2] if offset == 0 else []), 10

    assert list(walk_pages(shrinking)) == [1, 2]
