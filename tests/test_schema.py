"""The OpenAPI schema is the truth: schemathesis generates requests for every operation from the
schema and sends them to a live `autorl server` process (with its token) on each backend. Every
answer must be documented, with the body the schema gives for its status, and none may be a
server error. Bounded (a fixed number of examples per operation, derandomized) to stay quick.
"""

from __future__ import annotations

import os
import tempfile
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    response_headers_conformance,
    response_schema_conformance,
    status_code_conformance,
)
from threadpoolctl import threadpool_limits

from helpers import server_process

TOKEN = "schema-token-0123456789abcdef"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
# Examples per operation; AUTORL_SCHEMA_EXAMPLES=200 for a deeper run by hand.
EXAMPLES = int(os.environ.get("AUTORL_SCHEMA_EXAMPLES", "30"))
CHECKS = [
    not_a_server_error,
    status_code_conformance,
    content_type_conformance,
    response_schema_conformance,
    response_headers_conformance,
]
# Figures per backend: calls and failures by operation, printed when the module ends.
FIGURES: dict[str, Counter[str]] = {}


@pytest.fixture(scope="module", params=["sqlite", "postgresql"])
def live(
    request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[tuple[str, str]]:
    if request.param == "sqlite":
        url = f"sqlite:///{tmp_path_factory.mktemp('schema') / 'autorl.db'}"
    else:
        url = request.getfixturevalue("postgres").new_database()
    env = {"AUTORL_MAX_BODY_BYTES": "65536", "AUTORL_MAX_ARTIFACT_BYTES": "100000"}
    with server_process(url, token=TOKEN, env=env) as base:
        yield request.param, base
    tally = FIGURES.get(request.param, Counter())
    ops = len({k.split(" ", 1)[1] for k in tally if k.startswith("calls ")})
    print(
        f"\nschemathesis on {request.param}: {ops} operations, {tally['calls']} calls, "
        f"{tally['server_errors']} server errors, {tally['violations']} failed checks; "
        + ", ".join(f"{k}: {v}" for k, v in sorted(tally.items()) if k.startswith("status "))
    )


def _spec() -> dict[str, Any]:
    """The schema the server publishes, built in-process so that pytest can collect one test
    per operation (schemathesis's lazy fixture loader does not work with pytest 9)."""
    from autorl.server.app import create_app
    from autorl.server.config import Settings

    # create_app pins BLAS to one thread for good; keep that out of the test process.
    with tempfile.TemporaryDirectory() as tmp, threadpool_limits(limits=None):
        app = create_app(Settings(database_url=f"sqlite:///{tmp}/schema.db"))
        spec = app.openapi()
        app.state.store.db.dispose()
    return spec


# A study file (POST /studies/import) is JSON Lines: text, sent as the string generated for it.
schemathesis.serializer.alias("application/x-ndjson", "text/plain")
schema = schemathesis.openapi.from_dict(_spec())


@schema.parametrize()
@settings(
    max_examples=EXAMPLES,
    derandomize=True,
    database=None,
    deadline=None,
    suppress_health_check=list(HealthCheck),
)
def test_every_answer_is_documented(case: schemathesis.Case, live: tuple[str, str]) -> None:
    backend, base = live
    tally = FIGURES.setdefault(backend, Counter())
    label = case.operation.label
    tally["calls"] += 1
    tally[f"calls {label}"] += 1
    response = case.call(base_url=base, headers=AUTH)
    tally["server_errors"] += response.status_code >= 500
    tally[f"status {response.status_code}"] += 1
    try:
        case.validate_response(response, checks=CHECKS, headers=AUTH)
    except BaseException:  # schemathesis's FailureGroup is a BaseExceptionGroup
        tally["violations"] += 1
        raise


def test_schema_documents_every_error_status(tmp_path: Path) -> None:
    """Static half of the promise: each operation lists the statuses it can answer, with the
    {detail, code} body (and the 422's field list), and none keeps FastAPI's default 422."""
    from autorl.server.app import create_app
    from autorl.server.config import Settings

    spec = create_app(Settings(database_url=f"sqlite:///{tmp_path / 'x.db'}")).openapi()
    for path, operations in spec["paths"].items():
        for method, op in operations.items():
            statuses = set(op["responses"])
            if path.startswith("/api/v1/"):
                assert {"401", "413", "503"} <= statuses, (method, path)
            if "{" in path:
                assert {"404", "422"} <= statuses, (method, path)
            for status, answer in op["responses"].items():
                if status.startswith(("4", "5")):
                    ref = answer["content"]["application/json"]["schema"]["$ref"]
                    want = "ValidationErrorBody" if status == "422" else "ErrorBody"
                    assert ref.endswith(f"/{want}"), (method, path, status, ref)
    schemas = spec["components"]["schemas"]
    assert "HTTPValidationError" not in schemas
    assert schemas["ValidationErrorBody"]["properties"]["detail"]["type"] == "string"
    for op, status in [
        (spec["paths"]["/api/v1/studies/{study_id}"]["delete"], "409"),
        (spec["paths"]["/api/v1/trials/{trial_id}/complete"]["post"], "409"),
        (spec["paths"]["/api/v1/studies"]["post"], "409"),
    ]:
        assert status in op["responses"]


def test_a_real_422_matches_its_schema(live: tuple[str, str]) -> None:
    _backend, base = live
    r = httpx.post(f"{base}/api/v1/studies", json={"name": " "}, headers=AUTH)
    assert r.status_code == 422
    from autorl.client.models import ValidationErrorBody

    body = ValidationErrorBody.model_validate(r.json())
    assert body.code == "invalid" and body.errors[0].loc == ["body", "name"]
