"""The REST API against a real `autorl server` process on a free port, on each backend, through
the SDK and through raw HTTP. Every kind of bad input gets a 4xx with a message and stores
nothing."""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterator
from functools import partial
from itertools import count
from pathlib import Path

import httpx
import pytest
from pydantic import SecretStr
from threadpoolctl import threadpool_limits

from autorl.client import Client, Conflict, Invalid, NotFound, PayloadTooLarge, Unauthorized
from helpers import ROOT, InProcess, free_port, server_process

TOKEN = "test-token-0123456789abcdef"
_names = count()


@pytest.fixture(scope="module", params=["sqlite", "postgresql"])
def api_url(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[str]:
    if request.param == "sqlite":
        url = f"sqlite:///{tmp_path_factory.mktemp('api') / 'autorl.db'}"
    else:
        url = request.getfixturevalue("postgres").new_database()
    env = {"AUTORL_MAX_BODY_BYTES": "65536", "AUTORL_MAX_ARTIFACT_BYTES": "100000"}
    with server_process(url, token=TOKEN, env=env) as base:
        yield base


@pytest.fixture
def client(api_url: str) -> Iterator[Client]:
    with Client(api_url, token=TOKEN, retries=1, backoff=0.01) as c:
        yield c


@pytest.fixture
def http(api_url: str) -> Iterator[httpx.Client]:
    headers = {"Authorization": f"Bearer {TOKEN}"}
    with httpx.Client(base_url=api_url + "/api/v1", headers=headers, timeout=30) as c:
        yield c


@pytest.fixture(scope="module", params=["sqlite", "postgresql"])
def app_http(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[InProcess]:
    from autorl.server.app import create_app
    from autorl.server.config import Settings

    if request.param == "sqlite":
        url = f"sqlite:///{tmp_path_factory.mktemp('api-app') / 'autorl.db'}"
    else:
        url = request.getfixturevalue("postgres").new_database()
    settings = Settings(
        database_url=url, token=SecretStr(TOKEN), max_body_bytes=65536, suggestion_processes=0
    )
    with threadpool_limits(limits=None):  # create_app pins BLAS to one thread for good
        app = create_app(settings)
    client = InProcess(app, token=TOKEN)
    yield client
    client.close()
    app.state.suggester.close()
    app.state.store.db.dispose()


def study_body(**kw: object) -> dict[str, object]:
    body: dict[str, object] = {
        "name": f"study-{next(_names)}",
        "goal": "maximize",
        "metric": "fitness",
        "algorithm": "gp_bandit",
        "parameters": [
            {"name": "achievement", "type": "float", "min": 0.0, "max": 2.0},
            {"name": "lr", "type": "float", "min": 1e-5, "max": 1e-3, "scale": "log"},
            {"name": "batch_size", "type": "int", "min": 32, "max": 512, "scale": "log"},
            {"name": "activation", "type": "categorical", "values": ["relu", "tanh"]},
        ],
        "max_trials": 6,
        "parallel_trials": 3,
        "seed": 0,
        "config": {"task": "Walker2d-v5"},
    }
    body.update(kw)
    return body


def test_wire_format_round_trip(client: Client, http: httpx.Client) -> None:
    r = http.post("/studies", json=study_body(name="walker-reward"))
    assert r.status_code == 201, r.text
    study = r.json()
    assert study["name"] == "walker-reward" and study["state"] == "running"
    seed = http.post(
        f"/studies/{study['id']}/trials",
        json={
            "parameters": {"achievement": 1.0, "lr": 3e-4, "batch_size": 256, "activation": "relu"}
        },
    )
    assert seed.status_code == 201, seed.text
    r = http.post(f"/studies/{study['id']}/suggest", json={"worker_id": "w1", "count": 2})
    trials = r.json()["trials"]
    assert [t["number"] for t in trials] == [0, 1] and trials[0]["id"] == seed.json()["id"]
    t = trials[1]
    assert {
        "id",
        "study_id",
        "number",
        "state",
        "parameters",
        "worker_id",
        "attempt",
        "lease_expires_at",
        "metrics",
        "measurements",
    } <= set(t)
    assert 0 <= t["parameters"]["achievement"] <= 2 and t["parameters"]["activation"] in (
        "relu",
        "tanh",
    )
    hb = http.post(f"/trials/{t['id']}/heartbeat", json={"worker_id": "w1"}).json()
    assert hb["should_stop"] is False and hb["lease_expires_at"]
    m = http.post(
        f"/trials/{t['id']}/measurements",
        json={"worker_id": "w1", "step": 1000, "metrics": {"fitness": 1.0}},
    )
    assert m.status_code == 200 and m.json()["should_stop"] is False
    done = http.post(
        f"/trials/{t['id']}/complete",
        json={"worker_id": "w1", "metrics": {"fitness": 12.5, "standard_return": 830.0}},
    )
    assert done.status_code == 200 and done.json()["state"] == "completed"
    got = client.get_trial(t["id"])
    assert got.value == 12.5 and [x.step for x in got.measurements] == [1000]
    inf = client.complete(trials[0]["id"], "w1", infeasible_reason="NaN in actor loss")
    assert inf.state == "infeasible"
    s = client.get_study(study["id"])
    assert s.counts == {"completed": 1, "infeasible": 1}
    assert s.best_trial is not None and s.best_trial.id == t["id"]
    assert client.list_trials(study["id"], state="completed").total == 1


def test_work_endpoint_and_stop(client: Client, http: httpx.Client) -> None:
    study = client.create_study(study_body(executor="exec-a", max_trials=2, parallel_trials=1))
    assert http.post("/work", json={"worker_id": "w", "executors": ["nobody"]}).status_code == 204
    work = client.work("w", ["exec-a"])
    assert (
        work is not None
        and work.study.id == study.id
        and work.study.config["task"] == "Walker2d-v5"
    )
    assert client.work("w2", ["exec-a"]) is None  # parallel_trials=1
    client.stop_study(study.id)
    assert client.heartbeat(work.trial.id, "w").should_stop is True
    assert client.suggest(study.id, "w3", 1) == []


def test_work_goes_only_to_workers_that_can_run_the_study(client: Client) -> None:
    """A study's `requires` (opaque to the server) against what each worker advertises: a
    worker lacking any of it never leases, and status says what the study waits for."""
    needs = ["package:my_envs", "gpu"]
    study = client.create_study(
        study_body(executor="needs", requires=needs, max_trials=1, parallel_trials=1)
    )
    assert client.get_study(study.id).requires == needs
    assert client.work("plain", ["needs"]) is None  # advertises nothing
    assert client.work("half", ["needs"], capabilities=["package:my_envs"]) is None
    waiting = {s.id: s.waiting_for for s in client.status().studies}
    assert waiting[study.id] == ["gpu"]  # what the closest worker lacks
    work = client.work("full", ["needs"], capabilities=["gpu", "package:my_envs", "other"])
    assert work is not None and work.study.id == study.id and work.study.requires == needs
    status = client.status()
    assert {s.id: s.waiting_for for s in status.studies}[study.id] == []
    seen = {w.id: w.capabilities for w in status.workers}
    assert seen["full"] == ["gpu", "other", "package:my_envs"] and seen["plain"] == []
    client.stop_study(study.id)


@pytest.mark.parametrize(
    ("body", "match"),
    [
        ({"requires": ["gpu", "gpu"]}, "repeated requirements"),
        ({"requires": [""]}, "requires.0"),
        ({"requires": ["a\nb"]}, "requires.0"),
        ({"requires": "gpu"}, "requires"),
    ],
)
def test_bad_requirements_are_refused(http: httpx.Client, body: dict, match: str) -> None:
    resp = http.post("/studies", json=study_body(**body))
    assert resp.status_code == 422 and match in resp.text


def test_bad_capabilities_are_refused(http: httpx.Client) -> None:
    for caps in (["x\x00"], "gpu", ["a" * 101]):
        resp = http.post("/work", json={"worker_id": "w", "capabilities": caps})
        assert resp.status_code == 422 and "capabilities" in resp.text


def test_a_study_created_after_a_delete_is_handed_out(client: Client) -> None:
    """The server keeps suggestions, designers and histories per study id: deleting a study
    drops them, and ids are never reused (on SQLite the new study used to get the deleted one's
    id, and the server its old batch: it was never handed out, by /work or by /suggest)."""
    body = partial(study_body, executor="recreate", max_trials=1, algorithm="random")

    def run_one() -> tuple[int, int]:
        study = client.create_study(body())
        work = client.work("w", ["recreate"])
        assert work is not None and work.study.id == study.id
        client.complete(work.trial.id, "w", {"fitness": 1.0})
        assert client.get_study(study.id).state == "completed"
        client.delete_study(study.id)
        return study.id, work.trial.id

    old_study, old_trial = run_one()
    new_study, new_trial = run_one()
    assert new_study > old_study and new_trial > old_trial
    again = client.create_study(body())
    (trial,) = client.suggest(again.id, "w", 1)
    assert again.id > new_study and trial.id > new_trial
    client.delete_study(again.id, force=True)


def test_artifact_round_trip(client: Client) -> None:
    study = client.create_study(study_body())
    (t,) = client.suggest(study.id, "w1", 1)
    info = client.upload_artifact(t.id, "w1", b"\x00policy" * 100)
    assert info.size == 700
    assert client.download_artifact(t.id) == b"\x00policy" * 100
    with pytest.raises(PayloadTooLarge):
        client.upload_artifact(t.id, "w1", b"x" * 100_001)
    assert client.download_artifact(t.id) == b"\x00policy" * 100  # unchanged
    with pytest.raises(Conflict):
        client.upload_artifact(t.id, "intruder", b"x")


def test_lost_lease_conflicts(client: Client) -> None:
    study = client.create_study(study_body())
    (t,) = client.suggest(study.id, "w1", 1)
    with pytest.raises(Conflict, match="leased to worker 'w1'"):
        client.complete(t.id, "w2", {"fitness": 1.0})
    client.complete(t.id, "w1", {"fitness": 1.0})
    client.complete(t.id, "w1", {"fitness": 1.0})  # a repeat is harmless
    with pytest.raises(Conflict, match="completed already"):
        client.complete(t.id, "w1", {"fitness": 2.0})
    assert client.get_trial(t.id).value == 1.0


BAD_STUDIES: dict[str, tuple[dict, str]] = {
    "min >= max": (
        {"parameters": [{"name": "a", "type": "float", "min": 1, "max": 1}]},
        "min must be less",
    ),
    "log min <= 0": (
        {"parameters": [{"name": "a", "type": "float", "min": 0, "max": 1, "scale": "log"}]},
        "min > 0",
    ),
    "duplicate names": (
        {"parameters": [{"name": "a", "type": "float", "min": 0, "max": 1}] * 2},
        "duplicate",
    ),
    "empty categorical": (
        {"parameters": [{"name": "c", "type": "categorical", "values": []}]},
        "non-empty",
    ),
    "unknown algorithm": ({"algorithm": "magic"}, "algorithm"),
    "bad goal": ({"goal": "sideways"}, "goal"),
    "zero trials": ({"max_trials": 0}, "max_trials"),
    "unknown field": ({"colour": "red"}, "colour"),
}


@pytest.mark.parametrize("case", sorted(BAD_STUDIES))
def test_invalid_study_definitions(case: str, app_http: InProcess) -> None:
    patch, message = BAD_STUDIES[case]
    body = study_body(**patch)
    r = app_http.post("/studies", json=body)
    assert r.status_code == 422, r.text
    assert r.json()["code"] == "invalid" and message in r.json()["detail"]
    names = [s["name"] for s in app_http.get("/studies", params={"limit": 1000}).json()["studies"]]
    assert body["name"] not in names


def test_duplicate_name_409(client: Client) -> None:
    body = study_body()
    client.create_study(body)
    with pytest.raises(Conflict, match="exists already"):
        client.create_study(body)


def test_unknown_ids_404(client: Client, http: httpx.Client) -> None:
    with pytest.raises(NotFound, match="study 999999"):
        client.get_study(999999)
    with pytest.raises(NotFound, match="trial 999999"):
        client.get_trial(999999)
    r = http.post("/trials/999999/heartbeat", json={"worker_id": "w"})
    assert r.status_code == 404 and "not found" in r.json()["detail"]
    assert http.get("/nothing-here").status_code == 404


def test_seed_trial_outside_space(client: Client) -> None:
    study = client.create_study(study_body())
    with pytest.raises(Invalid, match="outside"):
        client.add_trial(
            study.id, {"achievement": 5.0, "lr": 3e-4, "batch_size": 64, "activation": "relu"}
        )
    with pytest.raises(Invalid, match="not one of"):
        client.add_trial(
            study.id, {"achievement": 1.0, "lr": 3e-4, "batch_size": 64, "activation": "gelu"}
        )
    assert client.list_trials(study.id).total == 0


@pytest.mark.parametrize(
    "raw", ['{"fitness": NaN}', '{"fitness": Infinity}', '{"fitness": -Infinity}']
)
def test_non_finite_metrics_are_refused(raw: str, client: Client, http: httpx.Client) -> None:
    study = client.create_study(study_body())
    (t,) = client.suggest(study.id, "w1", 1)
    for path in ("complete", "measurements"):
        body = f'{{"worker_id": "w1", "step": 1, "metrics": {raw}}}'
        if path == "complete":
            body = f'{{"worker_id": "w1", "metrics": {raw}}}'
        r = http.post(
            f"/trials/{t.id}/{path}", content=body, headers={"Content-Type": "application/json"}
        )
        assert r.status_code == 422, r.text
        assert "infeasible_reason" in r.json()["detail"]
    assert client.get_trial(t.id).state == "active" and client.get_trial(t.id).measurements == []


def test_missing_objective_and_ambiguous_outcome(client: Client, http: httpx.Client) -> None:
    study = client.create_study(study_body())
    (t,) = client.suggest(study.id, "w1", 1)
    with pytest.raises(Invalid, match="objective 'fitness'"):
        client.complete(t.id, "w1", {"return": 1.0})
    r = http.post(f"/trials/{t.id}/complete", json={"worker_id": "w1", "metrics": {"x": 1}})
    assert r.status_code == 422  # a 422 from the study's own checks lists its field too
    assert r.json()["errors"] == [
        {"loc": ["body", "metrics", "fitness"], "msg": r.json()["detail"], "type": "missing"}
    ]
    r = http.post(f"/trials/{t.id}/complete", json={"worker_id": "w1"})
    assert r.status_code == 422 and "exactly one" in r.json()["detail"]
    r = http.post(
        f"/trials/{t.id}/complete",
        json={"worker_id": "w1", "metrics": {"fitness": 1}, "infeasible_reason": "x"},
    )
    assert r.status_code == 422
    assert client.get_trial(t.id).state == "active"


def test_malformed_and_oversize_bodies(http: httpx.Client) -> None:
    r = http.post("/studies", content=b"{not json", headers={"Content-Type": "application/json"})
    assert r.status_code == 422 and r.json()["code"] == "invalid"
    r = http.post("/studies", json=study_body(config={"blob": "x" * 70_000}))
    assert r.status_code == 413 and "limit" in r.json()["detail"]
    r = http.post("/studies/1/suggest", json={"worker_id": "w", "count": 0})
    assert r.status_code == 422
    r = http.get("/studies", params={"limit": -1})
    assert r.status_code == 422


def test_auth(api_url: str) -> None:
    assert httpx.get(api_url + "/healthz").status_code == 200
    for headers in (
        {},
        {"Authorization": "Bearer wrong-token-wrong-token"},
        {"Authorization": "Basic x"},
    ):
        r = httpx.get(api_url + "/api/v1/studies", headers=headers)
        assert r.status_code == 401 and "token" in r.json()["detail"]
    with Client(api_url, token="nope-nope-nope-nope", retries=0) as c, pytest.raises(Unauthorized):
        c.list_studies()


def test_status_and_openapi(client: Client, api_url: str) -> None:
    study = client.create_study(study_body())
    (t,) = client.suggest(study.id, "status-worker", 1)
    client.complete(t.id, "status-worker", {"fitness": 3.0})
    st = client.status()
    mine = next(s for s in st.studies if s.id == study.id)
    assert mine.best_value == 3.0 and mine.counts == {"completed": 1}
    assert "status-worker" in [w.id for w in st.workers]
    assert st.database in ("sqlite", "postgresql") and st.suggestions >= 1
    assert st.suggestion_latency_ms["p50"] is not None and st.completed_last_hour >= 1
    spec = httpx.get(api_url + "/openapi.json").json()
    assert "/api/v1/studies/{study_id}/suggest" in spec["paths"] and "/api/v1/work" in spec["paths"]
    assert httpx.get(api_url + "/docs").status_code == 200


def test_refuses_public_address_without_token(tmp_path: Path) -> None:
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "autorl.cli.main",
            "server",
            "--db",
            str(tmp_path / "x.db"),
            "--host",
            "0.0.0.0",
            "--port",
            str(free_port()),  # refused before it listens
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "without a token" in r.stderr
    r = subprocess.run(
        [sys.executable, "-m", "autorl.cli.main", "server", "--token", "short"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "at least 16" in r.stderr


# --- issue 7: strict JSON, bounded integers, usable names -------------------------------------

BIG = 10**400  # a 400-digit number

NON_FINITE_STUDIES = {
    # case: (raw JSON body with {name} to fill in, field the 422 must name)
    "categorical value NaN": (
        '{{"name": "{name}", "parameters": '
        '[{{"name": "c", "type": "categorical", "values": [1, NaN]}}]}}',
        "parameters.0.values.1",
    ),
    "bound Infinity": (
        '{{"name": "{name}", "parameters": [{{"name": "a", "type": "float", "min": 0, '
        '"max": Infinity}}]}}',
        "parameters.0.max",
    ),
    "bound 1e999": (
        '{{"name": "{name}", "parameters": [{{"name": "a", "type": "float", "min": -1e999, '
        '"max": 1}}]}}',
        "parameters.0.min",
    ),
    "config -Infinity": (
        '{{"name": "{name}", "config": {{"task": "x", "deep": {{"lr": [-Infinity]}}}}}}',
        "config.deep.lr.0",
    ),
}


@pytest.mark.parametrize("case", sorted(NON_FINITE_STUDIES))
def test_non_finite_numbers_are_refused_anywhere(case: str, app_http: InProcess) -> None:
    template, field = NON_FINITE_STUDIES[case]
    name = f"nonfinite-{next(_names)}"
    r = app_http.post(
        "/studies",
        content=template.format(name=name),
        headers={"Content-Type": "application/json"},
    )
    assert r.status_code == 422, r.text
    body = r.json()
    assert body["code"] == "invalid" and field in body["detail"], body
    assert "finite" in body["detail"]
    assert [field] == [".".join(str(p) for p in e["loc"][1:]) for e in body["errors"]]
    names = [s["name"] for s in app_http.get("/studies", params={"limit": 1000}).json()["studies"]]
    assert name not in names


def test_non_finite_seed_trial_is_refused(client: Client, http: httpx.Client) -> None:
    study = client.create_study(study_body())
    raw = '{"parameters": {"achievement": NaN, "lr": 3e-4, "batch_size": 64, "activation": "relu"}}'
    r = http.post(
        f"/studies/{study.id}/trials", content=raw, headers={"Content-Type": "application/json"}
    )
    assert r.status_code == 422 and "parameters.achievement" in r.json()["detail"], r.text
    assert client.list_trials(study.id).total == 0


@pytest.mark.parametrize(
    "path",
    [
        f"/studies/{2**31}",
        f"/studies/{2**63}",
        f"/studies/{BIG}",
        "/studies/0",
        "/studies/-1",
        f"/studies/{2**31}/trials",
        f"/trials/{2**31}",
        f"/trials/{2**63}",
        f"/trials/{BIG}",
        f"/trials/{2**31}/artifact",
    ],
)
def test_ids_past_the_column_range_are_not_server_errors(path: str, app_http: InProcess) -> None:
    r = app_http.get(path)
    assert r.status_code in (404, 422), r.text
    assert r.json()["code"] in ("not_found", "invalid")


def test_integers_are_bounded(client: Client, http: httpx.Client) -> None:
    study = client.create_study(study_body())
    (t,) = client.suggest(study.id, "w1", 1)
    cases = [
        ("POST", f"/trials/{2**31}/heartbeat", {"worker_id": "w1"}, None),
        (
            "POST",
            f"/trials/{t.id}/measurements",
            {"worker_id": "w1", "step": 2**31, "metrics": {}},
            "step",
        ),
        (
            "POST",
            f"/trials/{t.id}/measurements",
            {"worker_id": "w1", "step": BIG, "metrics": {}},
            "step",
        ),
        ("POST", f"/studies/{study.id}/suggest", {"worker_id": "w1", "count": BIG}, "count"),
        ("POST", "/studies", study_body(seed=BIG), "seed"),
        ("POST", "/studies", study_body(max_trials=2**63), "max_trials"),
        (
            "POST",
            "/studies",
            study_body(parameters=[{"name": "n", "type": "int", "min": 0, "max": BIG}]),
            "max",
        ),
        (
            "POST",
            "/studies",
            study_body(parameters=[{"name": "n", "type": "int", "min": 0, "max": 2**60}]),
            "2**53",
        ),
        (
            "POST",
            "/studies",
            study_body(parameters=[{"name": "x", "type": "float", "min": -1e308, "max": 1e308}]),
            "float can hold",
        ),
        (
            "POST",
            f"/studies/{study.id}/trials",
            {
                "parameters": {
                    "achievement": 1.0,
                    "lr": 3e-4,
                    "batch_size": BIG,
                    "activation": "relu",
                }
            },
            "batch_size",
        ),
    ]
    for method, path, body, field in cases:
        r = http.request(method, path, json=body)
        assert r.status_code in (404, 422), (path, body, r.text)
        if field is not None:
            assert r.status_code == 422 and field in r.json()["detail"], r.text
    for params in ({"offset": 2**31}, {"offset": 2**63}, {"offset": BIG}, {"limit": BIG}):
        for path in ("/studies", f"/studies/{study.id}/trials"):
            r = http.get(path, params=params)
            assert r.status_code == 422 and next(iter(params)) in r.json()["detail"], r.text
    assert client.get_trial(t.id).measurements == [] and client.list_trials(study.id).total == 1


BAD_NAMES = ["", " ", "   ", "\t", "nul\x00inside", "new\nline", "\x7f"]


@pytest.mark.parametrize("bad", BAD_NAMES)
def test_unusable_names_are_refused(bad: str, client: Client, http: httpx.Client) -> None:
    before = http.get("/studies", params={"limit": 1000}).json()["total"]
    float_param = {"name": "a", "type": "float", "min": 0, "max": 1}
    for patch in (
        {"name": bad},
        {"metric": bad},
        {"executor": bad},
        {"parameters": [{**float_param, "name": bad}]},
    ):
        r = http.post("/studies", json=study_body(**patch))
        assert r.status_code == 422, (patch, r.text)
        field = next(iter(patch))
        assert r.json()["code"] == "invalid" and field in r.json()["detail"], r.text
    assert http.get("/studies", params={"limit": 1000}).json()["total"] == before
    study = client.create_study(study_body())
    (t,) = client.suggest(study.id, "w1", 1)
    refused = [
        http.post(f"/studies/{study.id}/suggest", json={"worker_id": bad}),
        http.post("/work", json={"worker_id": "w1", "executors": [bad]}),
        http.post(f"/trials/{t.id}/heartbeat", json={"worker_id": bad}),
        http.post(f"/trials/{t.id}/complete", json={"worker_id": "w1", "metrics": {bad: 1.0}}),
        http.post(
            f"/trials/{t.id}/measurements",
            json={"worker_id": "w1", "step": 1, "metrics": {bad: 1.0}},
        ),
        http.put(
            f"/trials/{t.id}/artifact",
            params={"worker_id": bad},
            content=b"x",
            headers={"Content-Type": "application/octet-stream"},
        ),
    ]
    assert [r.status_code for r in refused] == [422] * len(refused), [r.text for r in refused]
    got = client.get_trial(t.id)
    assert got.state == "active" and got.measurements == [] and not got.has_artifact


def test_nul_in_texts_and_lone_surrogates_are_refused(client: Client, http: httpx.Client) -> None:
    study = client.create_study(study_body())
    (t,) = client.suggest(study.id, "w1", 1)
    r = http.post(
        f"/trials/{t.id}/complete", json={"worker_id": "w1", "infeasible_reason": "bad\x00"}
    )
    assert r.status_code == 422 and "NUL" in r.json()["detail"], r.text
    raw = '{"worker_id": "w1", "infeasible_reason": "half \\ud800 a character"}'
    r = http.post(
        f"/trials/{t.id}/complete", content=raw, headers={"Content-Type": "application/json"}
    )
    assert r.status_code == 422 and "infeasible_reason" in r.json()["detail"], r.text
    deep = '{"name": "deep", "config": ' + '{"a": ' * 100 + "1" + "}" * 100 + "}"
    r = http.post("/studies", content=deep, headers={"Content-Type": "application/json"})
    assert r.status_code == 422 and "nested deeper" in r.json()["detail"], r.text
    assert client.get_trial(t.id).state == "active"


# --- issue 7: DELETE a study; an error answer keeps the connection -----------------------------


def _rows(db_url: str, trial_ids: list[int]) -> dict[str, int]:
    """Rows left in each child table for these trials, read straight from the database."""
    from sqlalchemy import func, select

    from autorl.server.db import Database
    from autorl.server.models import Artifact, Measurement, Trial

    db = Database(db_url)
    try:
        with db.transaction(write=False) as s:
            return {
                "trials": s.scalar(select(func.count()).where(Trial.id.in_(trial_ids))) or 0,
                "measurements": s.scalar(
                    select(func.count()).where(Measurement.trial_id.in_(trial_ids))
                )
                or 0,
                "artifacts": s.scalar(select(func.count()).where(Artifact.trial_id.in_(trial_ids)))
                or 0,
            }
    finally:
        db.dispose()


def test_delete_study(server: str, db_url: str, capsys: pytest.CaptureFixture[str]) -> None:
    from autorl.cli.main import main

    with Client(server, retries=0) as c:
        keep = c.create_study(study_body())
        (kept,) = c.suggest(keep.id, "w1", 1)
        study = c.create_study(study_body())
        done, active = c.suggest(study.id, "w1", 2)
        c.add_measurement(done.id, "w1", 10, {"fitness": 0.5})
        c.upload_artifact(done.id, "w1", b"policy")
        c.complete(done.id, "w1", {"fitness": 1.0})
        c.add_measurement(active.id, "w1", 10, {"fitness": 0.1})
        ids = [done.id, active.id]
        assert _rows(db_url, ids) == {"trials": 2, "measurements": 2, "artifacts": 1}

        with pytest.raises(Conflict, match="1 active trial"):
            c.delete_study(study.id)
        assert main(["study", "delete", study.name, "--server", server]) == 1
        err = capsys.readouterr().err
        assert "--force" in err and "force=true" not in err and err.count("\n") == 1
        assert _rows(db_url, ids) == {"trials": 2, "measurements": 2, "artifacts": 1}

        assert main(["study", "delete", study.name, "--force", "--server", server]) == 0
        assert f"study {study.id} ({study.name}) deleted" in capsys.readouterr().out
        assert _rows(db_url, ids) == {"trials": 0, "measurements": 0, "artifacts": 0}
        with pytest.raises(NotFound):
            c.get_study(study.id)
        with pytest.raises(NotFound):
            c.heartbeat(active.id, "w1")  # its worker is told, and stops
        with pytest.raises(NotFound):
            c.delete_study(study.id)
        assert c.get_trial(kept.id).state == "active"  # the other study is untouched
        c.complete(kept.id, "w1", {"fitness": 2.0})
        c.delete_study(keep.id)  # nothing active: no force needed
        assert c.list_studies().total == 0


def test_unexpected_error_keeps_the_connection(server: str, db_url: str) -> None:
    """A 500 is a JSON answer on a connection that stays usable (uvicorn dropped it before)."""
    import http.client
    import json
    from urllib.parse import urlsplit

    from sqlalchemy import update

    from autorl.client import ServerError
    from autorl.server.db import Database
    from autorl.server.models import Study

    with Client(server, retries=0) as c:
        broken = c.create_study(study_body())
    # A row no request could have written (as an old or hand-edited database might hold):
    # reading it fails inside the server, past every validation.
    db = Database(db_url)
    with db.transaction(write=True) as s:
        s.execute(update(Study).where(Study.id == broken.id).values(parameters=[{"type": "?"}]))
    db.dispose()

    netloc = urlsplit(server).netloc
    conn = http.client.HTTPConnection(netloc, timeout=30)
    try:
        conn.request("GET", f"/api/v1/studies/{broken.id}")
        first = conn.getresponse()
        body = json.loads(first.read())
        assert first.status == 500 and body["code"] == "internal", body
        assert first.getheader("content-type") == "application/json"
        sock = conn.sock
        assert sock is not None and not first.will_close
        conn.request("GET", "/healthz")
        second = conn.getresponse()
        assert second.status == 200 and json.loads(second.read()) == {"status": "ok"}
        assert conn.sock is sock  # the same connection served both
    finally:
        conn.close()
    with Client(server, retries=0) as c:
        with pytest.raises(ServerError, match="internal server error"):
            c.get_study(broken.id)
        assert c.list_trials(broken.id).total == 0  # the next call on the same client works
        c.delete_study(broken.id)


def test_sdk_survives_a_server_restart_on_idle_connections(sqlite_url: str) -> None:
    """The pooled keep-alive connections die with the server; idempotent calls carry on."""
    from helpers import free_port

    port = free_port()
    with server_process(sqlite_url, port=port) as url:
        c = Client(url, retries=3, backoff=0.05)
        study = c.create_study(study_body())
        assert c.get_study(study.id).id == study.id
    with server_process(sqlite_url, port=port), c:
        assert c.get_study(study.id).id == study.id
        assert c.list_studies().total == 1


@pytest.mark.parametrize(
    ("raw", "message"),
    [
        ('{"name": "x", "seed": ' + "9" * 5000 + "}", "invalid JSON"),
        ('{"name": "x", "config": {"\\udc80": 1}}', "surrogate"),
        ('{"name": "x", "config": ' + "[" * 20_000 + "]" * 20_000 + "}", "invalid JSON"),
        ('{"name": "x", "config": {"a": NaN, "b": [Infinity, -Infinity]}}', "config.b.1"),
        ("{not json", "line 1 col 2"),
    ],
    ids=["5000 digits", "surrogate key", "20k nesting", "three at once", "malformed"],
)
def test_strict_json_edge_cases(raw: str, message: str, app_http: InProcess) -> None:
    before = app_http.get("/studies").json()["total"]
    r = app_http.post("/studies", content=raw, headers={"Content-Type": "application/json"})
    assert r.status_code == 422 and r.json()["code"] == "invalid", r.text
    assert message in r.json()["detail"], r.text
    assert app_http.get("/studies").json()["total"] == before
