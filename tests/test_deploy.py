"""The deployment files against their schemas: docs/kubernetes-workers.yaml against the
Kubernetes API's (kubernetes-validate ships them, strict: an unknown field is an error too) and
docker-compose.yml against the Compose specification's JSON schema (vendored, with its licence,
in tests/data/compose-spec/). A broken copy of each must be refused, so the checks can fail."""

from __future__ import annotations

import json
from functools import cache
from typing import Any

import jsonschema
import kubernetes_validate
import pytest
import yaml

from helpers import ROOT

KUBERNETES = ROOT / "docs" / "kubernetes-workers.yaml"
COMPOSE = ROOT / "docker-compose.yml"
COMPOSE_SCHEMA = ROOT / "tests" / "data" / "compose-spec" / "compose-spec.json"


def kubernetes_errors(text: str) -> list[str]:
    """One line per resource of the YAML stream that the Kubernetes schemas refuse."""
    errors = []
    resources = [r for r in yaml.safe_load_all(text) if r is not None]
    if not resources:
        return ["no resource in the file"]
    version = kubernetes_validate.latest_version()
    for resource in resources:
        try:
            kubernetes_validate.validate(resource, version, strict=True)
        except kubernetes_validate.ValidationError as exc:
            # A jsonschema.ValidationError: the place in the resource and what is wrong there.
            where = "/".join(str(p) for p in exc.absolute_path)
            errors.append(f"{resource.get('kind')} at {where or '/'}: {exc.message}")
        except kubernetes_validate.SchemaNotFoundError as exc:
            errors.append(str(exc))
    return errors


@cache
def _compose_validator() -> Any:
    schema = json.loads(COMPOSE_SCHEMA.read_text())
    cls = jsonschema.validators.validator_for(schema)
    cls.check_schema(schema)
    return cls(schema)


def compose_errors(text: str) -> list[str]:
    """One line per place where the Compose specification's schema refuses the file."""
    errors = _compose_validator().iter_errors(yaml.safe_load(text))
    return [
        f"{'/'.join(str(p) for p in e.absolute_path) or '/'}: {e.message}"
        for e in sorted(errors, key=lambda e: list(map(str, e.absolute_path)))
    ]


def test_the_kubernetes_example_matches_the_schemas() -> None:
    assert kubernetes_errors(KUBERNETES.read_text()) == []


def test_docker_compose_matches_the_compose_specification() -> None:
    assert compose_errors(COMPOSE.read_text()) == []


@pytest.mark.parametrize(
    ("original", "broken", "expected"),
    [
        ("parallelism: 100", "parallelism: many", "spec/parallelism: 'many' is not of type"),
        # strict: a misspelt field is an error, not a field that Kubernetes silently drops
        (
            "restartPolicy: OnFailure",
            "restartPolicyy: OnFailure",
            "'restartPolicyy' was unexpected",
        ),
    ],
)
def test_a_broken_kubernetes_file_is_refused(original: str, broken: str, expected: str) -> None:
    text = KUBERNETES.read_text()
    assert original in text
    errors = kubernetes_errors(text.replace(original, broken, 1))
    assert len(errors) == 1 and expected in errors[0], errors


@pytest.mark.parametrize(
    ("original", "broken", "expected"),
    [
        (
            "stop_grace_period: 60s",
            "stop_grace_periodd: 60s",
            "'stop_grace_periodd' does not match",
        ),
        ("condition: service_healthy", "condition: service_happy", "'service_happy'"),
    ],
)
def test_a_broken_compose_file_is_refused(original: str, broken: str, expected: str) -> None:
    text = COMPOSE.read_text()
    assert original in text
    errors = compose_errors(text.replace(original, broken, 1))
    assert errors and expected in errors[0], errors
