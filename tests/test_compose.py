"""docker-compose.yml without Docker: its server and worker services' own commands and
environment, read from the file, run as processes against a real PostgreSQL (the database host
swapped for the test's), and a study must complete. Also checks that the image would hold the
package and that the Kubernetes example is a valid work-queue Job."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

import pytest
import yaml
from sqlalchemy.engine import make_url

from autorl.client import Client
from autorl.rl.studies import build_study_spec
from helpers import ROOT, free_port, stop_process, wait_http

TOKEN = "compose-test-token-0123456789"
_VAR = re.compile(r"\$\{(\w+)(?::([?-])([^}]*))?\}")


def interpolate(value: Any, env: dict[str, str]) -> Any:
    """Compose's `${VAR}`, `${VAR:-default}` and `${VAR:?error}`."""
    if isinstance(value, dict):
        return {k: interpolate(v, env) for k, v in value.items()}
    if isinstance(value, list):
        return [interpolate(v, env) for v in value]
    if not isinstance(value, str):
        return value

    def sub(m: re.Match[str]) -> str:
        name, op, arg = m.groups()
        if env.get(name):
            return env[name]
        if op == "?":
            raise KeyError(f"{name}: {arg}")
        return arg if op == "-" else ""

    return _VAR.sub(sub, value)


def load_compose(env: dict[str, str]) -> dict[str, Any]:
    return interpolate(yaml.safe_load((ROOT / "docker-compose.yml").read_text()), env)


def test_compose_needs_a_token() -> None:
    with pytest.raises(KeyError, match="AUTORL_TOKEN"):
        load_compose({})


def test_the_image_holds_the_package() -> None:
    """Every folder that pyproject.toml maps into `autorl` reaches the build context."""
    ignored = (ROOT / ".dockerignore").read_text().split()
    text = (ROOT / "pyproject.toml").read_text()
    folders = set(re.findall(r'"autorl\.\w+" = "(\w+)"', text))
    assert {"server", "client", "worker", "cli", "migrations", "experiments"} <= folders
    assert not folders & set(ignored)
    dockerfile = (ROOT / "Dockerfile").read_text()
    assert "COPY . ." in dockerfile and ".[server,worker,report]" in dockerfile


def test_the_kubernetes_example_is_a_work_queue_job() -> None:
    (job,) = yaml.safe_load_all((ROOT / "docs" / "kubernetes-workers.yaml").read_text())
    assert (job["apiVersion"], job["kind"]) == ("batch/v1", "Job")
    assert "completions" not in job["spec"] and job["spec"]["parallelism"] >= 1
    (container,) = job["spec"]["template"]["spec"]["containers"]
    assert container["command"][:2] == ["autorl-worker", "--exit-when-idle"]
    assert {e["name"] for e in container["env"]} >= {"AUTORL_SERVER", "AUTORL_TOKEN"}


@pytest.mark.postgres
@pytest.mark.slow
def test_compose_services_run_a_study_on_postgres(postgres: Any, tmp_path: Path) -> None:
    compose = load_compose({"AUTORL_TOKEN": TOKEN})
    services = compose["services"]
    pg, server, worker = services["postgres"], services["server"], services["worker"]

    # The server's database is the compose file's postgres service; swap in the test's cluster.
    url = make_url(server["environment"]["AUTORL_DATABASE_URL"])
    pg_env = pg["environment"]
    assert (url.drivername, url.host, url.port) == ("postgresql+psycopg", "postgres", 5432)
    assert (url.username, url.password, url.database) == (
        pg_env["POSTGRES_USER"],
        pg_env["POSTGRES_PASSWORD"],
        pg_env["POSTGRES_DB"],
    )
    port = free_port()
    assert server["ports"] == ["127.0.0.1:8765:8765"]  # published on loopback by default
    assert server["environment"]["AUTORL_PORT"] == "8765"
    base = {**os.environ, "PATH": f"{Path(sys.executable).parent}:{os.environ['PATH']}"}
    base["XDG_STATE_HOME"] = str(tmp_path / "state")
    server_env = {
        **base,
        **server["environment"],
        "AUTORL_DATABASE_URL": postgres.new_database(),
        "AUTORL_HOST": "127.0.0.1",  # the container's 0.0.0.0, kept to loopback here
        "AUTORL_PORT": str(port),
    }
    server_url = f"http://127.0.0.1:{port}"
    # The workers reach the server by its service name and port.
    target = urlsplit(worker["environment"]["AUTORL_SERVER"])
    assert (target.hostname, target.port) == ("server", 8765)
    worker_env = {**base, **worker["environment"], "AUTORL_SERVER": server_url}
    assert worker_env["AUTORL_TOKEN"] == server_env["AUTORL_TOKEN"] == TOKEN

    procs: list[subprocess.Popen[bytes]] = []
    try:
        procs.append(
            subprocess.Popen(
                server["command"], env=server_env, start_new_session=True, cwd=tmp_path
            )
        )
        wait_http(server_url + "/healthz", proc=procs[0], timeout=90)
        for _ in range(2):  # `docker compose up --scale worker=2`
            procs.append(
                subprocess.Popen(
                    worker["command"],
                    env=worker_env,
                    start_new_session=True,
                    cwd=tmp_path,
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                )
            )
        spec, seeds = build_study_spec(
            task="Walker2d-v5",
            algorithm="ppo",
            search="reward",
            objective="task",
            train_steps=256,
            eval_episodes=1,
            eval_interval=128,
            trials=3,
            parallel=2,
            name="compose",
            hyperparameters={"n_steps": 16, "batch_size": 64},
        )
        with Client(server_url, token=TOKEN) as c:
            study = c.create_study(spec)
            for body in seeds:
                c.add_trial(study.id, body["parameters"])
            deadline = time.monotonic() + 240
            while c.get_study(study.id).state != "completed":
                assert time.monotonic() < deadline, "the study did not complete"
                assert all(p.poll() is None for p in procs), "a service exited"
                time.sleep(0.5)
            trials = c.all_trials(study.id)
            assert [t.state for t in trials] == ["completed"] * 3
            assert all(t.has_artifact for t in trials)
            assert len({t.worker_id for t in trials}) >= 1
            assert c.status().database == "postgresql"
        with Client(server_url) as anonymous:  # the token is enforced
            assert not _can_list(anonymous)
    finally:
        for p in reversed(procs):  # workers first, as `docker compose down` stops dependents
            stop_process(p)


def _can_list(client: Client) -> bool:
    from autorl.client import Unauthorized

    try:
        client.list_studies()
    except Unauthorized:
        return False
    return True
